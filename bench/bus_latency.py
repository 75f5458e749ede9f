"""Round-trip latency of a typed message between two nodes against bare Zenoh, same run.

Typed: node A publishes a message (msgpack encode, header stamp), node B decodes it on a
Zenoh thread, hands it to its asyncio loop, and its handler publishes a reply that A
receives the same way. Bare: two Zenoh sessions, put bytes of the same size, the
subscriber callback puts them straight back. Copy: bare, but every receiver reads the
payload out (``to_bytes``) and the echo puts those bytes as a new payload: the least any
Python code that looks at the data can do with this zenoh build (its ZBytes has no buffer
protocol, and above 3 KB a forwarded sample travels as a shared-memory handle while new
bytes are copied into shared memory). All run idle and with one core kept busy (an idle
CPU's wake-up latency dominates small messages). Prints a table and writes
bench/results/bus_latency.json.

    python bench/bus_latency.py [--n 400]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol import codec  # noqa: E402
from protocol.messages import CameraFrame, Message, TaskCommand, TaskStatus  # noqa: E402
from services.runtime import BusConfig, Node, free_port, open_session, zenoh_config  # noqa: E402

SIZES = {"64 B": 64, "8 KB": 8 * 1024, "300 KB": 300 * 1024}
ROUNDS = 4  # each variant runs in this many interleaved slices of n / ROUNDS round trips


def ping_message(size: int) -> tuple[Message, str, str]:
    """A message of about ``size`` encoded bytes and its ping/pong key names."""
    if size <= 128:
        return TaskCommand(command="teach", skill="x" * max(0, size - 70)), "task_cmd", "task_status"
    frame = CameraFrame(camera="ping", width=size - 190, height=1, encoding="mono8",
                        step=size - 190, data=bytes(size - 190), fx=1, fy=1, cx=0, cy=0)
    return frame, "ping", "pong"


class Echo(Node):
    """Replies to every ping with a message of the same size."""

    kind = "echo"
    inputs = ("task_cmd", "camera_rgb")
    outputs = ("task_status", "camera_rgb")

    def __init__(self, bus: BusConfig, small: bool) -> None:
        super().__init__(bus=bus)
        self.small = small

    async def setup(self) -> None:
        if self.small:
            self.out = self.publisher(self.keys.task_status, express=True)
            self.subscribe(self.keys.task_cmd, self.reply_small, delivery="fifo")
        else:
            self.out = self.publisher(self.keys.camera("pong", "rgb"), express=True)
            self.subscribe(self.keys.camera("ping", "rgb"), self.reply_frame, delivery="fifo")

    def reply_small(self, key: str, msg: TaskCommand) -> None:
        self.out.put(TaskStatus(state=msg.skill))

    def reply_frame(self, key: str, msg: CameraFrame) -> None:
        self.out.put(msg)


class Pinger(Node):
    kind = "pinger"
    inputs = ("task_status", "camera_rgb")
    outputs = ("task_cmd", "camera_rgb")

    def __init__(self, bus: BusConfig, size: int, n: int) -> None:
        super().__init__(bus=bus)
        self.size, self.n, self.rtts = size, n, []

    async def setup(self) -> None:
        self.msg, ping, _ = ping_message(self.size)
        small = ping == "task_cmd"
        self.out = self.publisher(self.keys.task_cmd if small else self.keys.camera("ping", "rgb"),
                                  express=True)
        self.inbox = self.subscribe(self.keys.task_status if small
                                    else self.keys.camera("pong", "rgb"), delivery="fifo")

    async def main(self) -> None:
        await asyncio.sleep(0.5)
        for i in range(self.n + 20):
            t0 = time.perf_counter()
            self.out.put(self.msg)
            try:
                # asyncio.timeout, not wait_for: wait_for (3.11) wraps the get in a new task,
                # an extra loop turn per reply that is the benchmark's, not the bus's.
                async with asyncio.timeout(2):
                    await self.inbox.get()
            except TimeoutError:
                continue  # lost under load: not a round trip
            if i >= 20:  # warm-up
                self.rtts.append(time.perf_counter() - t0)


async def typed_rtts(size: int, n: int) -> tuple[list[float], int]:
    bus = BusConfig(port=free_port())
    msg, ping, _ = ping_message(size)
    echo = Echo(bus, small=ping == "task_cmd")
    pinger = Pinger(bus, size, n)
    echo_task = asyncio.create_task(echo.run(install_signals=False))
    await asyncio.sleep(0.3)
    await pinger.run(install_signals=False)
    echo.stop()
    await echo_task
    return pinger.rtts, len(codec.encode(msg))


def _undeclare(*entities) -> None:
    """Undeclare, retrying while a late reply's callback still uses the entity (zenoh then
    raises 'Already borrowed')."""
    for e in entities:
        for _ in range(100):
            try:
                e.undeclare()
                break
            except RuntimeError:
                time.sleep(0.01)


def bare_rtts(size: int, n: int, copy: bool = False) -> list[float]:
    """Round trips of raw bytes; ``copy``: receivers read the payload, the echo re-puts it."""
    port = free_port()
    bus = BusConfig(port=port)
    a = open_session(bus)
    import zenoh

    b = zenoh.open(zenoh_config(bus, ["tcp/127.0.0.1:0"], [f"tcp/127.0.0.1:{port}"]))
    pub_back = b.declare_publisher("bench/pong", express=True)
    got = threading.Event()
    if copy:
        sub_b = b.declare_subscriber("bench/ping", lambda s: pub_back.put(s.payload.to_bytes()))
        sub_a = a.declare_subscriber("bench/pong", lambda s: (s.payload.to_bytes(), got.set()))
    else:
        sub_b = b.declare_subscriber("bench/ping", lambda s: pub_back.put(s.payload))
        sub_a = a.declare_subscriber("bench/pong", lambda s: got.set())
    pub = a.declare_publisher("bench/ping", express=True)
    payload = bytes(size)
    time.sleep(0.5)
    rtts = []
    for i in range(n + 20):
        got.clear()
        t0 = time.perf_counter()
        pub.put(payload)
        if not got.wait(2):
            continue  # lost (best-effort put under load): not a round trip
        if i >= 20:
            rtts.append(time.perf_counter() - t0)
    _undeclare(sub_a, sub_b, pub, pub_back)
    a.close()
    b.close()
    return rtts


def _spin(stop) -> None:
    while not stop.is_set():
        pass


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e3, q))


def measure(n: int, loaded: bool) -> list[dict]:
    stop = mp.Event()
    spinner = mp.Process(target=_spin, args=(stop,), daemon=True) if loaded else None
    if spinner:
        spinner.start()
    rows = []
    try:
        for label, size in SIZES.items():
            # Interleave the three in rounds so drifting machine load hits all alike.
            typed, bare, copied = [], [], []
            for _ in range(ROUNDS):
                bare += bare_rtts(size, n // ROUNDS)
                t, encoded = asyncio.run(typed_rtts(size, n // ROUNDS))
                typed += t
                copied += bare_rtts(size, n // ROUNDS, copy=True)
            row = {"payload": label, "encoded_bytes": encoded, "condition": "loaded" if loaded else "idle",
                   "bare_p50_ms": pct(bare, 50), "bare_p99_ms": pct(bare, 99),
                   "copy_p50_ms": pct(copied, 50), "copy_p99_ms": pct(copied, 99),
                   "typed_p50_ms": pct(typed, 50), "typed_p99_ms": pct(typed, 99)}
            row["added_p50_us"] = (row["typed_p50_ms"] - row["bare_p50_ms"]) * 1e3
            row["ratio_p50"] = row["typed_p50_ms"] / row["bare_p50_ms"]
            rows.append(row)
    finally:
        if spinner:
            stop.set()
            spinner.join(2)
            if spinner.is_alive():
                spinner.terminate()
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=400, help="round trips per size and condition")
    parser.add_argument("--out", default="bench/results/bus_latency.json")
    args = parser.parse_args()
    rows = measure(args.n, loaded=False) + measure(args.n, loaded=True)
    header = (f"{'payload':>8} {'cond':>6} {'bare p50':>9} {'bare p99':>9} {'copy p50':>9} "
              f"{'typed p50':>10} {'typed p99':>10} {'added p50':>10} {'ratio':>6}  target")
    print(header)
    print("-" * len(header))
    for r in rows:
        if r["payload"] == "64 B":
            target = f"added <= 100 us: {'ok' if r['added_p50_us'] <= 100 else 'MISSED'}"
        elif r["payload"] == "300 KB":
            target = f"ratio <= 1.20: {'ok' if r['ratio_p50'] <= 1.2 else 'MISSED'}"
        else:
            target = ""
        print(f"{r['payload']:>8} {r['condition']:>6} {r['bare_p50_ms']:8.3f}ms {r['bare_p99_ms']:8.3f}ms "
              f"{r['copy_p50_ms']:8.3f}ms {r['typed_p50_ms']:9.3f}ms {r['typed_p99_ms']:9.3f}ms {r['added_p50_us']:8.1f}us "
              f"{r['ratio_p50']:6.2f}  {target}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "n": args.n, "cpu_count": os.cpu_count(),
                               "loadavg": os.getloadavg(),
                               "median_note": "round trip = two hops"}, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
