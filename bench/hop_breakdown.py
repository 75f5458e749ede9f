"""Where one node hop's time goes: the smoother node's receive-to-publish path, stage by
stage, against a bare Zenoh relay and an asyncio hand-off relay in the same run.

This process plays the Kinect: it publishes raw skeleton frames at 30 Hz (+-10 ms, so the
CPUs idle between frames as in use) and times each round trip to the smoothed frame. The
smoother runs in a subprocess (this file with ``--node``) whose runtime is instrumented:
every stage is stamped with ``time.perf_counter_ns`` (CLOCK_MONOTONIC, one clock for both
processes) and written out when it stops. Stages, per frame:

- ``transfer in``: put here -> the node's Zenoh callback has the payload;
- ``decode``: msgpack -> validated SkeletonFrame (on the Zenoh thread);
- ``hand-off``: decoded -> the handler starts. The smoother subscribes ``inline``: with its
  loop idle the Zenoh thread runs the handler itself (a few µs); with the loop busy the
  message goes to the loop (``call_soon_threadsafe``: a thread wake-up);
- ``compute``: Holt update and building the output message;
- ``publish``: stamping, encoding, ``put``;
- ``transfer out``: put returned -> this process's callback has the frame.

Peers, interleaved frame by frame with the node: ``bare`` (a relay that puts the same bytes
back from its Zenoh callback) and ``loop`` (the same, but it hands each sample to an asyncio
loop first, as a node's subscription does). Prints a table and writes
bench/results/hop_breakdown.json.

    .venv/bin/python bench/hop_breakdown.py [--n 300]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(BENCH))

STAGES = ("transfer in", "decode", "hand-off", "compute", "publish", "transfer out")


def node_main(port: int, out: Path) -> int:
    """The smoother node with stamps around each stage of its receive-to-publish path."""
    from protocol import codec
    from services.runtime import BusConfig, run_node
    from services.runtime import node as runtime_node
    from services.runtime import streams as runtime_streams
    from services.smoother.node import SmootherNode

    stamps: dict[int, dict[str, int]] = {}
    decoder = codec.decoder

    class StampedCodec:  # what services/runtime/node.py calls on the Zenoh thread
        DecodeError = codec.DecodeError
        encoder = staticmethod(codec.encoder)
        decode = staticmethod(codec.decode)

        @staticmethod
        def decoder(cls: type, key: str = "") -> Any:
            decode_bytes = decoder(cls, key)

            def stamped(payload: bytes) -> Any:
                t0 = time.perf_counter_ns()
                msg = decode_bytes(payload)
                stamps[msg.header.seq] = {"cb": t0, "decoded": time.perf_counter_ns()}
                return msg

            return stamped

    runtime_node.codec = StampedCodec  # type: ignore[assignment]
    on_frame, put = SmootherNode.on_frame, runtime_streams.Publisher.put
    current: list[dict[str, int]] = []

    def stamped_on_frame(self: SmootherNode, key: str, frame: Any) -> None:
        rec = stamps.setdefault(frame.header.seq, {})
        rec["handler"] = time.perf_counter_ns()
        current[:] = [rec]
        on_frame(self, key, frame)
        rec["published"] = time.perf_counter_ns()

    def stamped_put(self: runtime_streams.Publisher, msg: Any, **kw: Any) -> None:
        if current:
            current[0]["put"] = time.perf_counter_ns()
        put(self, msg, **kw)

    SmootherNode.on_frame = stamped_on_frame  # type: ignore[method-assign]
    runtime_streams.Publisher.put = stamped_put  # type: ignore[method-assign]
    node = SmootherNode(bus=BusConfig(port=port))
    try:
        return run_node(node.run())
    finally:
        out.write_text(json.dumps({str(k): v for k, v in stamps.items() if len(v) == 5}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=300, help="frames (and peer round trips of each kind)")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "hop_breakdown.json"))
    ap.add_argument("--node", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--stamps", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.node:
        return node_main(args.node, Path(args.stamps))

    import teach_latency as tl

    from protocol.keys import Keys
    from services.runtime import BusConfig, free_port, open_session

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stamps_file = out.with_suffix(".stamps.json")
    port = free_port()
    bus = BusConfig(port=port)
    session = open_session(bus)
    keys = Keys(bus.robot)
    motion = tl.Motion()
    size = len(motion.frame(time.time_ns()))
    procs = [subprocess.Popen([sys.executable, __file__, "--node", str(port), "--stamps",
                               str(stamps_file)])]
    for variant, handoff in (("a", False), ("c", True)):
        procs.append(subprocess.Popen(
            [sys.executable, str(BENCH / "teach_latency.py"), "--relay", "1", "--port", str(port),
             "--relay-size", str(size), "--relay-variants", variant]
            + (["--relay-handoff"] if handoff else [])))
    got = threading.Event()
    arrived: list[int] = [0]

    def on_reply(_sample: Any) -> None:
        arrived[0] = time.perf_counter_ns()
        got.set()

    held: list[Any] = []
    rtt: dict[str, list[float]] = {"node": [], "bare": [], "loop": []}
    sent: dict[int, tuple[int, int]] = {}
    try:
        tl.wait_alive(session, keys, ["smoother"], 60)
        held += [session.declare_subscriber(k, on_reply)
                 for k in (keys.skeleton_smoothed, "bench/a/h1", "bench/c/h1")]
        pubs = {"node": session.declare_publisher(keys.skeleton_raw, express=True),
                "bare": session.declare_publisher("bench/a/h0", express=True),
                "loop": session.declare_publisher("bench/c/h0", express=True)}
        held += list(pubs.values())
        time.sleep(1.0)  # routes up
        payload = motion.frame(time.time_ns())
        print(f"hop breakdown: {args.n} frames at 30 Hz, {size} B each", flush=True)
        for i in range(args.n + 20):
            for name, pub in pubs.items():
                if name == "node":
                    payload = motion.frame(time.time_ns())
                got.clear()
                t0 = time.perf_counter_ns()
                pub.put(payload)
                if got.wait(1.0) and i >= 20:
                    rtt[name].append((arrived[0] - t0) * 1e-6)
                    if name == "node":
                        sent[motion.k] = (t0, arrived[0])
                time.sleep(tl.FRAME_S / 3 + random.uniform(-0.003, 0.003))
    finally:
        for entity in held:
            entity.undeclare()
        tl.stop_relays(procs)  # SIGTERM: the node writes its stamps as it stops
        session.close()
    node_stamps = json.loads(stamps_file.read_text())
    stamps_file.unlink()
    rows = []
    for seq, (t0, t1) in sent.items():
        s = node_stamps.get(str(seq))
        if s:
            rows.append([s["cb"] - t0, s["decoded"] - s["cb"], s["handler"] - s["decoded"],
                         s["put"] - s["handler"], s["published"] - s["put"], t1 - s["published"]])
    if not rows:
        raise SystemExit("no frame was stamped by the node: see its output above")
    a = np.asarray(rows) * 1e-3  # us
    result: dict[str, Any] = {"n": len(rows), "payload_bytes": size, "cpu_count": os.cpu_count(),
                              "loadavg": os.getloadavg(), "stages_us": {}, "round_trip_ms": {}}
    print(f"\n{'stage':14s} {'p50 us':>8s} {'p90 us':>8s}")
    for name, col in zip(STAGES, a.T, strict=True):
        p50, p90 = float(np.median(col)), float(np.percentile(col, 90))
        result["stages_us"][name] = {"p50": p50, "p90": p90}
        print(f"{name:14s} {p50:8.1f} {p90:8.1f}")
    print(f"\n{'round trip':14s} {'p50 ms':>8s} {'p90 ms':>8s}")
    for name, v in rtt.items():
        p50, p90 = float(np.median(v)), float(np.percentile(v, 90))
        result["round_trip_ms"][name] = {"p50": p50, "p90": p90, "n": len(v)}
        print(f"{name:14s} {p50:8.3f} {p90:8.3f}")
    node, bare, loop = (result["round_trip_ms"][k]["p50"] for k in ("node", "bare", "loop"))
    result["ratio_node_vs_bare"] = node / bare
    result["ratio_node_vs_loop"] = node / loop
    print(f"\nnode round trip x{node / bare:.2f} of the bare relay's, x{node / loop:.2f} of the "
          "asyncio hand-off relay's")
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
