"""The sim bridge sets the person's target and wall from sim/puppet (varied teaching layouts,
issue #20) and leaves them where they are when a PuppetState does not name them."""

from __future__ import annotations

import asyncio
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from protocol.arrays import NDArray  # noqa: E402
from protocol.messages import PuppetState  # noqa: E402
from services.runtime import Node  # noqa: E402
from sim_bridge.node import SimBridgeConfig, SimBridgeNode  # noqa: E402
from sim_bridge.teach_scene import OBSTACLE_TEACH, TEACHER_TARGET  # noqa: E402
from tests.helpers import running  # noqa: E402


class Probe(Node):
    """Plays the teacher node: puts PuppetStates, reads the truth."""

    kind = "probe"
    inputs = ("*",)
    outputs = ("*",)

    async def setup(self) -> None:
        self.puppet = self.publisher(self.keys.puppet)
        self.truth = self.subscribe(self.keys.truth, delivery="latest")

    async def poses_when(self, done, tries: int = 200) -> dict:  # noqa: ANN001
        """Truth poses by name once ``done(poses)`` holds (or the last ones seen)."""
        poses: dict = {}
        for _ in range(tries):
            _, truth = await asyncio.wait_for(self.truth.get(), 2)
            poses = {o.name: o for o in truth.objects}
            if done(poses):
                break
        return poses


def _yaw(q: list[float]) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


async def test_the_person_s_target_and_wall_follow_sim_puppet(bus) -> None:
    bridge = SimBridgeNode(SimBridgeConfig(scene="obstacle_teach", fast=True, head_rate_hz=0,
                                           wrist_rate_hz=0, truth_rate_hz=50), bus)
    probe = Probe(bus=bus)
    body = dict(names=["HandRight"], points=NDArray.of(np.array([[1.6, 0.1, 0.1]])))
    target = [1.33, 0.21, -0.1675]
    wall = [1.35, 0.12, OBSTACLE_TEACH.teacher_wall.center[2], 0.6]
    async with running(bridge, probe):
        before = await probe.poses_when(lambda p: "teacher_target" in p)
        np.testing.assert_allclose(before["teacher_target"].position, TEACHER_TARGET, atol=1e-6)
        probe.puppet.put(PuppetState(**body, target_position=target, wall_pose=wall))
        poses = await probe.poses_when(
            lambda p: np.allclose(p["teacher_target"].position, target, atol=1e-9))
        np.testing.assert_allclose(poses["teacher_target"].position, target, atol=1e-9)
        np.testing.assert_allclose(poses["teacher_obstacle"].position, wall[:3], atol=1e-9)
        assert abs(_yaw(poses["teacher_obstacle"].orientation) - 0.6) < 1e-6
        # A PuppetState without them (a fixed layout) leaves both where they are.
        probe.puppet.put(PuppetState(**body, block_position=[1.40, 0.03, -0.1675]))
        later = await probe.poses_when(
            lambda p: np.allclose(p["teacher_block"].position, [1.40, 0.03, -0.1675]))
        np.testing.assert_allclose(later["teacher_block"].position, [1.40, 0.03, -0.1675])
        np.testing.assert_allclose(later["teacher_target"].position, target, atol=1e-9)
        np.testing.assert_allclose(later["teacher_obstacle"].position, wall[:3], atol=1e-9)
