"""A demonstration the robot cannot reproduce, over real Zenoh: the real learner and the real
sequencer, fed skeletons, detections and mapped joints as the smoother, perception and the
mapper would. The learner refuses the first demonstration (a joint held at its limit) and
keeps it on its rejected/ shelf; the sequencer does not count it, says why on task/status and
waits for another; the next, feasible one is stored and counted, and learning starts."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from protocol.arrays import NDArray
from protocol.baxter import UPPER, arm_joint_names
from protocol.messages import DemoVerdict, Header, MappedJoints, TaskCommand
from services.executor import ik
from services.learner.node import LearnerConfig, LearnerNode
from services.learner.store import DemoStore
from statemachine.node import SequencerNode
from tests.helpers import running
from tests.integration.test_sequencer_node import Probe, cfg, detections, skeleton, teach_frames

NAMES = list(arm_joint_names("right"))
DT_NS = 33_333_333


class Feeder(Probe):
    """The sequencer test's probe, plus the mapper's stream and the learner's verdicts."""

    outputs = (*Probe.outputs, "mapped")
    inputs = (*Probe.inputs, "demo_verdict", "task_cmd")

    async def setup(self) -> None:
        await super().setup()
        self.mapped = self.publisher(self.keys.mapped("right"))
        self.verdicts: list[DemoVerdict] = []
        self.subscribe(self.keys.demo_verdict, lambda key, v: self.verdicts.append(v))
        self.commands: list[TaskCommand] = []
        self.subscribe(self.keys.task_cmd, lambda key, c: self.commands.append(c))

    async def demonstrate(self, stamp: int, joints: np.ndarray) -> int:
        """One demonstration (teach_frames) with the mapped joints ``joints`` (T, 7)."""
        hand, block = teach_frames()
        for h, b, q in zip(hand, block, joints, strict=True):
            stamp += DT_NS
            self.mapped.put(MappedJoints(header=Header(stamp_ns=stamp), arm="right", names=NAMES,
                                         positions=NDArray.of(q)))
            self.objects.put(detections(stamp, b))
            self.skeleton.put(skeleton(stamp, h))
            await asyncio.sleep(0.01)
        return stamp


def joints(n: int, s0: float | None = None) -> np.ndarray:
    """A slow, feasible S0/E1 motion from the working posture; ``s0`` pins S0 there instead."""
    u = np.linspace(0.0, 1.0, n)
    q = np.tile(ik.neutral_down("right"), (n, 1))
    q[:, 0] += 0.3 * np.sin(np.pi * u)
    q[:, 3] += 0.2 * u
    if s0 is not None:
        q[:, 0] = s0
    return q


async def test_a_refused_demo_is_reported_and_not_counted_and_the_next_is(bus,
                                                                          tmp_path: Path) -> None:
    learner = LearnerNode(LearnerConfig(data_dir=str(tmp_path)), bus)
    seq = SequencerNode(cfg(machine={"demos_to_learn": 1}), bus)
    feeder = Feeder(bus, ("executor",))
    n = len(teach_frames()[0])
    async with running(learner, feeder, seq):
        feeder.send("teach")
        await feeder.wait_state("teach/waiting")
        # 1: the person's arm asked for more S0 than Baxter has: the mapper clamped it.
        stamp = await feeder.demonstrate(1_000_000_000, joints(n, s0=float(UPPER[0])))
        refused = await feeder.wait_state("teach/waiting", timeout=10, after=1)
        # 2: a feasible one.
        after = len(feeder.statuses)
        await feeder.demonstrate(stamp, joints(n))
        learn = await feeder.wait_state("learn", timeout=10, after=after)

    bad, good = feeder.verdicts
    assert not bad.accepted and good.accepted
    assert bad.reasons == ["right_s0 at its limit +1.70 rad in 100% of the samples (at most 10%)"]
    assert refused.trigger == "demo_refused" and refused.previous == "teach/placed"
    assert refused.cause == bad.reasons[0] and refused.detail["refused_demo"] == bad.demo_id
    assert refused.detail["demos"] == "0/1"  # not counted
    # Kept for inspection, never learned from; the good one is what learning starts with.
    store = DemoStore(tmp_path)
    assert bad.stored_as == f"rejected/{bad.demo_id}" and store.list_rejected() == [bad.demo_id]
    assert good.stored_as == f"demos/{good.demo_id}" and store.list_demos() == [good.demo_id]
    assert learn.trigger == "demo_stored" and learn.cause == good.demo_id
    assert learn.detail["demos"] == "1/1"
    (cmd,) = [c for c in feeder.commands if c.command == "learn"]
    assert cmd.args["demo_ids"] == good.demo_id
    # The figures say what was measured: the good demo is far from every threshold.
    assert good.figures["at_limit_fraction"] == 0.0 and good.figures["fingertip_height_m"] > 0.1
    assert good.figures["speed_ratio"] < 0.5
