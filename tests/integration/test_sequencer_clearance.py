"""The sequencer over real Zenoh measures each demonstration's clearance over the obstacles
perception reports and puts it on the end SegmentEvent (statemachine/clearance.py)."""

from __future__ import annotations

import asyncio

import pytest

from protocol.messages import ObjectDetection, ObjectDetections
from protocol.workcell import OBSTACLE
from statemachine.clearance import StandingBox, least_clearance
from statemachine.node import SequencerNode
from tests.helpers import running, until
from tests.integration.test_sequencer_node import (
    FakeExecutor,
    FakeLearner,
    Probe,
    cfg,
    detections,
    skeleton,
    teach_frames,
)

# Midway between A (y -0.2) and B (y 0.15), long side along x: the carry crosses it.
WALL_XY = (0.7, -0.025)
AWAY_XY = (1.1, -0.025)  # moved off the carry before the second demonstration


def with_obstacle(det: ObjectDetections, xy: tuple[float, float]) -> ObjectDetections:
    det.objects.append(ObjectDetection(label=OBSTACLE, position=[*xy, -0.0525], yaw=0.0))
    return det


async def test_each_end_event_carries_its_demos_clearance_over_the_obstacle(bus) -> None:
    seq = SequencerNode(cfg(machine={"demos_to_learn": 2}), bus)
    probe, executor, learner = Probe(bus, ("executor",)), FakeExecutor(bus), FakeLearner(bus)
    async with running(probe, executor, learner, seq):
        probe.send("teach")
        await probe.wait_state("teach/waiting")
        hand, block = teach_frames()
        stamp = 1_000_000_000
        for wall in (WALL_XY, AWAY_XY):
            for h, b in zip(hand, block, strict=True):
                stamp += 33_333_333
                probe.objects.put(with_obstacle(detections(stamp, b), wall))
                probe.skeleton.put(skeleton(stamp, h))
                await asyncio.sleep(0.01)
        assert await until(lambda: sum(e.event == "end" for e in probe.segments) == 2)
    ends = [e for e in probe.segments if e.event == "end"]
    starts = [e for e in probe.segments if e.event == "start"]
    # Expected: the carry's block positions over the wall (the detections are the frames').
    expected = least_clearance(block, [StandingBox(WALL_XY, 0.0)])
    assert expected is not None and 0.15 < expected < 0.25  # the sine lift's top
    assert ends[0].obstacle_clearance_m == pytest.approx(expected, abs=1e-9)
    assert ends[1].obstacle_clearance_m is None  # the wall stood off the second carry
    assert all(e.obstacle_clearance_m is None for e in starts)
