"""The teacher node's clock: a sim clock that shows up after the teacher gave up waiting
(a simulator slow to start) is taken over before any demonstration, so the skeleton frames
end up stamped like the detections the sequencer pairs them with."""

from __future__ import annotations

import asyncio
import time

from protocol.messages import Clock, Header, SkeletonFrame
from services.runtime import Node
from sim_bridge.teacher_node import TeacherNode, TeacherNodeConfig
from tests.helpers import running, until

SIM_START_NS = 5_000_000_000  # the late simulator's clock reads 5 s when it starts


class LateSim(Node):
    """Publishes a 100 Hz sim clock once ``start`` is set; records the skeleton stamps."""

    kind = "late_sim"
    inputs = ("skeleton_raw",)
    outputs = ("clock",)

    async def setup(self) -> None:
        self.clock = self.publisher(self.keys.clock)
        self.start = asyncio.Event()
        self.frames: list[tuple[float, int]] = []  # (wall s at arrival, stamp ns)
        self.subscribe(self.keys.skeleton_raw, self.on_frame, delivery="fifo")

    def on_frame(self, key: str, msg: SkeletonFrame) -> None:
        self.frames.append((time.monotonic(), msg.header.stamp_ns))

    async def main(self) -> None:
        await self.start.wait()
        self.started_at = time.monotonic()
        k = 0
        while True:
            self.clock.put(Clock(header=Header(stamp_ns=SIM_START_NS + k * 10_000_000)))
            k += 1
            await asyncio.sleep(0.01)


async def test_a_late_sim_clock_is_taken_over_before_the_first_demonstration(bus) -> None:
    sim = LateSim(bus=bus)
    teacher = TeacherNode(TeacherNodeConfig(demos=0, clock_wait_s=0.3), bus)
    async with running(sim, teacher):
        assert await until(lambda: len(sim.frames) >= 10)
        assert not teacher.sim_clock  # gave up waiting: wall-stamped frames
        wall_ns = time.time_ns()
        # speed-independent: a wall stamp is within a minute of now, a sim stamp 55 years off
        assert all(abs(stamp - wall_ns) < 60e9 for _, stamp in sim.frames[-5:])
        sim.start.set()
        assert await until(lambda: teacher.sim_clock)
        n = len(sim.frames)
        assert await until(lambda: len(sim.frames) >= n + 15)
    after = [stamp for _, stamp in sim.frames[n + 2:]]
    # On the sim clock now: stamps near the 5 s the clock started from, 30 Hz apart.
    assert all(SIM_START_NS - 1e9 < s < SIM_START_NS + 10e9 for s in after), after[:3]
    gaps = [(b - a) * 1e-9 for a, b in zip(after, after[1:], strict=False)]
    assert all(0.02 < g < 0.1 for g in gaps), gaps
