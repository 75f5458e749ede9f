"""Reproduction end to end in simulation: the real SimBridgeNode (scene "assembly", as fast as
possible), the ExecutorNode and the PerceptionNode over Zenoh; this test plays the
sequencer. A must end seated on B (A's height over B from sim/truth within 2 mm of the
seated height the scene geometry gives) and the wrist force must stay <= threshold + 5 N.

The simulator runs in its own process (``lfd run sim_bridge``), as deployed: free-running
in-process, its thread and the executor's loop fight over one interpreter lock, and on a
loaded 2-core machine that starves the executor of joint states for a second at a time.
The detections come from perception, always: a missing perception node is an import error,
not a quiet switch to ground truth.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest

from protocol.messages import ExecutorGoal, SimTruth
from services.executor.node import ExecutorConfig, ExecutorNode
from services.perception.node import PerceptionNode
from services.runtime import BusConfig, Node
from sim_bridge.scene import MODELS_DIR
from tests.helpers import REPO, running, until

STEPS = ["locate", "approach", "descend", "grasp", "lift", "transport", "align", "insert",
         "release", "retreat"]


def seated_height() -> float:
    """A's centre over B's when seated, from bricks.xml (the assembly scene's bricks): A's
    wall bottoms rest on B's top face (the studs are shorter than the cavity is deep)."""
    root = ET.parse(MODELS_DIR / "bricks.xml").getroot()

    def geom(name: str) -> tuple[float, float]:
        g = root.find(f".//geom[@name='{name}']")
        assert g is not None, name
        return float(g.get("pos").split()[2]), float(g.get("size").split()[2])

    b_top = sum(geom("block_b_slab"))  # slab centre z + half height
    pos, half = geom("block_a_wall_xp")
    a_bottom = pos - half
    return b_top - a_bottom


class Sequencer(Node):
    """Sends the goals one by one and records the wrist force and the truth."""

    kind = "test_sequencer"
    inputs = ("executor_result", "endpoint", "truth")
    outputs = ("executor_goal",)

    async def setup(self) -> None:
        self.goals = self.publisher(self.keys.executor_goal)
        self.results = self.subscribe(self.keys.executor_result, delivery="fifo")
        self.forces: list[tuple[int, float]] = []
        self.truth: SimTruth | None = None
        self.subscribe(self.keys.endpoint("right"),
                       lambda k, m: self.forces.append((m.header.stamp_ns, m.force[2])),
                       delivery="fifo")
        self.subscribe(self.keys.truth, self.on_truth)

    def on_truth(self, key: str, msg: SimTruth) -> None:
        self.truth = msg

    def pose(self, name: str) -> np.ndarray:
        assert self.truth is not None
        return np.array(next(o.position for o in self.truth.objects if o.name == name))


@contextlib.asynccontextmanager
async def sim_bridge(bus: BusConfig, seed: int, head_rate_hz: float) -> AsyncIterator[None]:
    """``lfd run sim_bridge`` in a subprocess on the test's bus; stopped (by its pid) after."""
    log_path = Path(tempfile.mkdtemp(prefix="sim_bridge_")) / "sim_bridge.log"
    log = log_path.open("w")  # closed in the finally below
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "lfd.cli", "run", "sim_bridge", "--port", str(bus.port),
        "--scene", "assembly", "--seed", str(seed), "--fast", "true",
        "--head-rate-hz", str(head_rate_hz), "--wrist-rate-hz", "0", "--truth-rate-hz", "20",
        cwd=REPO, stdout=log, stderr=log)
    try:
        yield
    finally:
        if proc.returncode is None:
            proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 15)
            except TimeoutError:
                proc.kill()
                await proc.wait()
        log.close()
        if proc.returncode not in (0, -15):
            print(log_path.read_text()[-3000:])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 3])
async def test_reproduction_seats_a_on_b_under_the_force_guard(bus, seed: int) -> None:
    wall0 = time.monotonic()
    config = ExecutorConfig()
    executor = ExecutorNode(config, bus)
    seq = Sequencer(bus=bus)
    results = {}
    async with running(executor, seq, PerceptionNode(bus=bus)), sim_bridge(bus, seed, 15.0):
        for _ in range(600):  # the simulator is up: first truth, joint states and detections
            if (seq.truth is not None and executor.robot.has_state
                    and executor.robot.objects is not None):
                break
            await asyncio.sleep(0.05)
        assert seq.truth is not None and executor.robot.has_state, "no simulator on the bus"
        wall_start = time.monotonic()
        for i, action in enumerate(STEPS):
            t0 = time.monotonic()
            # The sequencer's limits: 90 s for the press (with up to four search presses).
            limit = 90.0 if action == "insert" else 30.0
            seq.goals.put(ExecutorGoal(goal_id=f"{seed}-{i}", action=action, timeout_s=limit))
            _, res = await asyncio.wait_for(seq.results.get(), 3 * limit)
            assert res.goal_id == f"{seed}-{i}"
            results[action] = (res, time.monotonic() - t0)
            if action == "insert":
                insert_forces = [f for _, f in seq.forces]
            if not res.success:
                break
        # The released block settles for 0.5 s of sim time (the stamps); truth arrives.
        settled_ns = seq.forces[-1][0] + 500_000_000
        assert await until(lambda: seq.forces[-1][0] >= settled_ns, 30)
        dz = seq.pose("block_a")[2] - seq.pose("block_b")[2]
        dxy = np.linalg.norm(seq.pose("block_a")[:2] - seq.pose("block_b")[:2])
        sim_s = (seq.forces[-1][0] - seq.forces[0][0]) * 1e-9
        rtf = sim_s / (time.monotonic() - wall_start)
    print(f"\nseed {seed} (perception detections, sim fast: {sim_s:.1f} s simulated, "
          f"{rtf:.1f}x real time):")
    for action, (res, wall) in results.items():
        d = res.detail
        print(f"  {action:9s} {'ok' if res.success else res.cause:28s} sim {d.get('duration_s', 0):5.2f} s "
              f"wall {wall:5.2f} s  " + ", ".join(f"{k}={v:g}" for k, v in d.items()
                                                  if k not in ("duration_s", "wall_s")))
    failed = {a: r.cause for a, (r, _) in results.items() if not r.success}
    assert not failed, failed
    seated = seated_height()
    peak_insert = max(insert_forces)
    peak_all = max(f for _, f in seq.forces)
    align = results["align"][0].detail
    print(f"  seated height {seated * 1e3:.2f} mm; A over B {dz * 1e3:.2f} mm (error "
          f"{(dz - seated) * 1e3:+.2f} mm), A-B xy {dxy * 1e3:.2f} mm; peak wrist force "
          f"{peak_insert:.2f} N up to the end of insert, {peak_all:.2f} N over the run; "
          f"alignment error {align['alignment_error_mm']:.2f} mm "
          f"({int(align['a_detections'])} detections of A in the hand); "
          f"wall {time.monotonic() - wall0:.1f} s")
    assert dz == pytest.approx(seated, abs=0.002)
    # The guarded insert stops at the threshold: the wrist force never exceeds it by 5 N.
    assert peak_insert <= config.insert.seat_force_n + 5.0
    assert peak_all <= config.insert.seat_force_n + 5.0
    assert results["insert"][0].detail["peak_force_n"] >= config.insert.seat_force_n
    assert results["transport"][0].detail["used_learned_trajectory"] == 0.0
    assert (results["transport"][0].path, results["transport"][0].path_reason) == \
        ("min_jerk", "no learned trajectory received")
