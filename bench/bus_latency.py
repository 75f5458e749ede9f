"""Round-trip latency of a typed message between two nodes against bare Zenoh, same run.

Two processes, as deployed nodes are: this one drives, an echo process answers. Each has
both a typed node and a bare Zenoh session (on separate loopback networks), so every
variant crosses the same process boundary and runs under the same conditions:

- ``typed``: the pinger node publishes a message (header stamp, msgpack encode); the echo
  node decodes it and its handler publishes a reply, which the pinger decodes. Both
  handlers are plain functions subscribed ``inline``, so each runs on Zenoh's thread when
  its node's loop is idle (services/runtime/node.py).
- ``bare``: put bytes of the same size; the echo's subscriber callback puts the sample
  straight back.
- ``copy``: bare, but every receiver reads the payload out (``to_bytes``) and the echo puts
  those bytes as a new payload: the least any Python code that looks at the data can do
  with this zenoh build (its ZBytes has no buffer protocol, and above 3 KB a forwarded
  sample travels as a shared-memory handle while new bytes are copied into shared memory).

A round trip ends where the pinger's receiving code holds the reply: the bare subscriber
callback, the typed handler (the reply decoded and validated). Also recorded, for each
round trip, when the driver woke up with it: the bare driver thread blocked on a
``threading.Event``, the typed pinger's coroutine awaiting a future (the node's hand-off to
asyncio; "woken" columns). Everything runs idle and with one core kept busy (an idle CPU's
wake-up latency dominates small messages). Prints a table and writes
bench/results/bus_latency.json.

    python bench/bus_latency.py [--n 2000]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing as mp
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from protocol import codec  # noqa: E402
from protocol.messages import CameraFrame, Message, TaskCommand, TaskStatus  # noqa: E402
from services.runtime import (  # noqa: E402
    BusConfig,
    GatedEventLoop,
    Node,
    free_port,
    open_session,
    run_node,
    zenoh_config,
)

SIZES = {"64 B": 64, "8 KB": 8 * 1024, "300 KB": 300 * 1024}
ROUNDS = 10  # each variant runs in this many interleaved slices of n / ROUNDS round trips
WARMUP = 20  # round trips dropped at the start of each slice
BARE_KEYS = {False: ("bench/ping", "bench/pong"), True: ("bench/pingc", "bench/pongc")}


def ping_message(size: int) -> Message:
    """A message of about ``size`` encoded bytes: a task command, or a camera frame."""
    if size <= 128:
        return TaskCommand(command="teach", skill="x" * max(0, size - 70))
    return CameraFrame(camera="ping", width=size - 190, height=1, encoding="mono8",
                       step=size - 190, data=bytes(size - 190), fx=1, fy=1, cx=0, cy=0)


# --------------------------------------------------------------------------- the echo process

class Echo(Node):
    """Replies to every ping with a message of the same size."""

    kind = "echo"
    inputs = ("task_cmd", "camera_rgb")
    outputs = ("task_status", "camera_rgb")

    async def setup(self) -> None:
        self.status = self.publisher(self.keys.task_status, express=True)
        self.pong = self.publisher(self.keys.camera("pong", "rgb"), express=True)
        self.subscribe(self.keys.task_cmd, self.reply_small, delivery="fifo", inline=True)
        self.subscribe(self.keys.camera("ping", "rgb"), self.reply_frame, delivery="fifo",
                       inline=True)

    def reply_small(self, key: str, msg: TaskCommand) -> None:
        self.status.put(TaskStatus(state=msg.skill))

    def reply_frame(self, key: str, msg: CameraFrame) -> None:
        self.pong.put(msg)


def echo_main(bare_port: int, typed_port: int) -> None:
    """The echo process: a bare echo session and the echo node, until terminated."""
    bus = BusConfig(port=bare_port)
    session = zenoh.open(zenoh_config(bus, ["tcp/127.0.0.1:0"], [f"tcp/127.0.0.1:{bare_port}"]))
    keep = []
    for copy, (ping, pong) in BARE_KEYS.items():
        back = session.declare_publisher(pong, express=True)
        if copy:
            keep.append(session.declare_subscriber(
                ping, lambda s, p=back: p.put(s.payload.to_bytes())))
        else:
            keep.append(session.declare_subscriber(ping, lambda s, p=back: p.put(s.payload)))
        keep.append(back)
    run_node(Echo(bus=BusConfig(port=typed_port)).run())


# --------------------------------------------------------------------------- the driver

class Pinger(Node):
    """Sends pings; its handler stamps each reply as it arrives (inline, on Zenoh's thread
    when the loop is idle), and the coroutine that sent it stamps when it resumes."""

    kind = "pinger"
    inputs = ("task_status", "camera_rgb")
    outputs = ("task_cmd", "camera_rgb")

    async def setup(self) -> None:
        self.cmd = self.publisher(self.keys.task_cmd, express=True)
        self.ping = self.publisher(self.keys.camera("ping", "rgb"), express=True)
        self._waiting: asyncio.Future[float] | None = None
        self.subscribe(self.keys.task_status, self.on_reply, delivery="fifo", inline=True)
        self.subscribe(self.keys.camera("pong", "rgb"), self.on_reply, delivery="fifo",
                       inline=True)

    def on_reply(self, key: str, msg: Message) -> None:
        t = time.perf_counter()
        fut = self._waiting
        if fut is not None and not fut.done():
            fut.set_result(t)

    async def burst(self, size: int, n: int) -> list[tuple[float, float]]:
        """``n`` round trips: (to the handler, to the coroutine) in seconds each."""
        msg = ping_message(size)
        pub = self.cmd if isinstance(msg, TaskCommand) else self.ping
        deadline = time.monotonic() + 10
        while not pub.matched and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        out = []
        for i in range(n + WARMUP):
            self._waiting = fut = self.loop.create_future()
            try:
                # asyncio.timeout, not wait_for: wait_for (3.11) wraps the wait in a task.
                # Armed before the put, as the bare driver clears its event before: driver
                # work after the put would compete with the echo for a loaded machine's CPU.
                async with asyncio.timeout(2):
                    t0 = time.perf_counter()
                    pub.put(msg)
                    arrived = await fut
            except TimeoutError:
                continue  # lost under load: not a round trip
            woke = time.perf_counter()
            if i >= WARMUP:
                out.append((arrived - t0, woke - t0))
        self._waiting = None
        return out


class TypedDriver:
    """The pinger node on a gated loop in a thread of its own, driven from this thread."""

    def __init__(self, port: int) -> None:
        self.node = Pinger(bus=BusConfig(port=port))
        self.loop = GatedEventLoop()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 30
        while self.node._state != "running":
            if time.monotonic() > deadline:
                raise RuntimeError("the pinger node did not start")
            time.sleep(0.01)

    def _serve(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.loop.run_until_complete(self.node.run(install_signals=False))

    def rtts(self, size: int, n: int) -> list[tuple[float, float]]:
        return asyncio.run_coroutine_threadsafe(self.node.burst(size, n), self.loop).result(120)

    def close(self) -> None:
        self.node.stop()
        self._thread.join(10)


class BareDriver:
    """A bare Zenoh session: puts bytes, its callbacks stamp replies and wake this thread."""

    def __init__(self, port: int) -> None:
        self.session = open_session(BusConfig(port=port))
        self._got = threading.Event()
        self._arrived = 0.0
        self._subs = []
        self.pubs = {}
        for copy, (ping, pong) in BARE_KEYS.items():
            self._subs.append(self.session.declare_subscriber(pong, self._on_reply(copy)))
            self.pubs[copy] = self.session.declare_publisher(ping, express=True)

    def _on_reply(self, copy: bool) -> Callable[[zenoh.Sample], None]:
        def on_reply(sample: zenoh.Sample) -> None:
            if copy:
                sample.payload.to_bytes()
            self._arrived = time.perf_counter()
            self._got.set()
        return on_reply

    def rtts(self, size: int, n: int, copy: bool) -> list[tuple[float, float]]:
        pub = self.pubs[copy]
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        payload = bytes(size)
        out = []
        for i in range(n + WARMUP):
            self._got.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            if not self._got.wait(2):
                continue  # lost (best-effort put under load): not a round trip
            woke = time.perf_counter()
            if i >= WARMUP:
                out.append((self._arrived - t0, woke - t0))
        return out

    def close(self) -> None:
        for entity in [*self._subs, *self.pubs.values()]:
            # A late reply's callback may still hold the entity ("Already borrowed").
            for _ in range(100):
                try:
                    entity.undeclare()
                    break
                except RuntimeError:
                    time.sleep(0.01)
        self.session.close()


# --------------------------------------------------------------------------- measuring

def _spin(stop: Any) -> None:
    while not stop.is_set():
        pass


@contextlib.contextmanager
def one_core_busy(loaded: bool):
    """Idle, or a spinning process keeping one core busy."""
    ctx = mp.get_context("spawn")  # not fork: this process runs Zenoh's threads
    stop = ctx.Event()
    spinner = ctx.Process(target=_spin, args=(stop,), daemon=True) if loaded else None
    if spinner:
        spinner.start()
    try:
        yield
    finally:
        if spinner:
            stop.set()
            spinner.join(2)
            if spinner.is_alive():
                spinner.terminate()


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e3, q))


def measure(n: int, loaded: bool, typed: TypedDriver, bare: BareDriver) -> list[dict]:
    rows = []
    with one_core_busy(loaded):
        for label, size in SIZES.items():
            # Interleave the three in rounds so drifting machine load hits all alike.
            got: dict[str, list[tuple[float, float]]] = {"bare": [], "typed": [], "copy": []}
            for _ in range(ROUNDS):
                got["bare"] += bare.rtts(size, n // ROUNDS, copy=False)
                got["typed"] += typed.rtts(size, n // ROUNDS)
                got["copy"] += bare.rtts(size, n // ROUNDS, copy=True)
            row: dict[str, Any] = {"payload": label, "condition": "loaded" if loaded else "idle",
                                   "encoded_bytes": len(codec.encode(ping_message(size)))}
            for name, pairs in got.items():
                arrived = [a for a, _ in pairs]
                woke = [w for _, w in pairs]
                row[f"{name}_p50_ms"] = pct(arrived, 50)
                row[f"{name}_p99_ms"] = pct(arrived, 99)
                row[f"{name}_woken_p50_ms"] = pct(woke, 50)
                row[f"{name}_count"] = len(pairs)
            row["added_p50_us"] = (row["typed_p50_ms"] - row["bare_p50_ms"]) * 1e3
            row["added_per_hop_p50_us"] = row["added_p50_us"] / 2  # a round trip is two hops
            row["ratio_p50"] = row["typed_p50_ms"] / row["bare_p50_ms"]
            row["woken_ratio_p50"] = row["typed_woken_p50_ms"] / row["bare_woken_p50_ms"]
            rows.append(row)
    return rows


def verdict(row: dict) -> str:
    if row["payload"] == "64 B":
        # The issue says "the typed hop adds at most 100 us"; a round trip is two hops, so
        # both readings are shown.
        per_trip = "ok" if row["added_p50_us"] <= 100 else "MISSED"
        per_hop = "ok" if row["added_per_hop_p50_us"] <= 100 else "MISSED"
        return f"added <= 100 us: per round trip {per_trip}, per hop {per_hop}"
    if row["payload"] == "300 KB":
        return f"ratio <= 1.20: {'ok' if row['ratio_p50'] <= 1.2 else 'MISSED'}"
    return ""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=2000, help="round trips per size and condition")
    parser.add_argument("--out", default="bench/results/bus_latency.json")
    args = parser.parse_args()
    bare_port, typed_port = free_port(), free_port()
    bare = BareDriver(bare_port)  # the drivers listen, the echo process connects
    typed = TypedDriver(typed_port)
    echo = mp.get_context("spawn").Process(target=echo_main, args=(bare_port, typed_port),
                                           daemon=True)
    echo.start()
    try:
        rows = measure(args.n, False, typed, bare) + measure(args.n, True, typed, bare)
    finally:
        echo.terminate()
        echo.join(10)
        typed.close()
        bare.close()
    header = (f"{'payload':>8} {'cond':>6} {'bare p50':>9} {'bare p99':>9} {'copy p50':>9} "
              f"{'typed p50':>10} {'typed p99':>10} {'added p50':>10} {'per hop':>9} {'ratio':>6} "
              f"{'woken: bare':>12} {'typed':>8} {'ratio':>6}  target")
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['payload']:>8} {r['condition']:>6} {r['bare_p50_ms']:8.3f}ms "
              f"{r['bare_p99_ms']:8.3f}ms {r['copy_p50_ms']:8.3f}ms {r['typed_p50_ms']:9.3f}ms "
              f"{r['typed_p99_ms']:9.3f}ms {r['added_p50_us']:8.1f}us {r['added_per_hop_p50_us']:7.1f}us "
              f"{r['ratio_p50']:6.2f} "
              f"{r['bare_woken_p50_ms']:10.3f}ms {r['typed_woken_p50_ms']:6.3f}ms "
              f"{r['woken_ratio_p50']:6.2f}  {verdict(r)}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "n": args.n, "cpu_count": os.cpu_count(),
                               "loadavg": os.getloadavg(),
                               "median_note": "round trip = two hops, two processes"}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
