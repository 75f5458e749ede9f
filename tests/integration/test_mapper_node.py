"""The mapper node over real Zenoh: constructed skeleton poses in, Baxter joint targets out,
"cannot map" with the reason and no angles for degenerate frames, garbage survived."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from protocol.arrays import NDArray
from protocol.baxter import arm_joint_names
from protocol.kinect import JOINT_INDEX, N_JOINTS, NOT_TRACKED, TRACKED
from protocol.messages import Header, MappedJoints, SkeletonFrame
from services.mapper.node import MapperNode, MapperNodeConfig
from services.mapper.skeleton_map import DEFAULT_W1
from services.runtime import Node
from tests.helpers import running

PI = math.pi
J = JOINT_INDEX
BEND = math.radians(15)
ORIGIN = np.array([0.0, 0.0, 2.2])  # teacher 2.2 m in front of the sensor, facing it


def body(f: float, left: float, up: float) -> np.ndarray:
    """A body-frame direction (forward, left, up) in Kinect camera coordinates (x = the
    teacher's right, y up, z towards the teacher: forward is -z)."""
    return np.array([-left, up, -f], dtype=float)


def skeleton(right_upper, right_fore, left_upper, left_fore) -> np.ndarray:
    """Upright teacher; arm segments (0.3 m) along the given body-frame directions."""
    p = np.tile(ORIGIN + body(0, 0, 0.9), (N_JOINTS, 1))
    hips = ORIGIN + body(0, 0, 0.9)
    p[J["SpineMid"]] = hips + body(0, 0, 0.2)
    p[J["Head"]] = hips + body(0, 0, 0.7)
    for side, sign, upper, fore in (("Right", -1, right_upper, right_fore),
                                    ("Left", 1, left_upper, left_fore)):
        s = hips + body(0, sign * 0.18, 0.5)
        u, f = body(*upper), body(*fore)
        p[J[f"Shoulder{side}"]] = s
        p[J[f"Elbow{side}"]] = s + 0.3 * u / np.linalg.norm(u)
        p[J[f"Hand{side}"]] = p[J[f"Elbow{side}"]] + 0.3 * f / np.linalg.norm(f)
    return p


LATERAL = skeleton((0, -1, 0), (math.sin(BEND), -math.cos(BEND), 0),
                   (0, 1, 0), (math.sin(BEND), math.cos(BEND), 0))
REACH = skeleton((1, 0, 0), (math.cos(BEND), 0, -math.sin(BEND)),
                 (1, 0, 0), (math.cos(BEND), 0, -math.sin(BEND)))
# Right arm hanging straight down along the body: n1 = V_se x V_het is undefined.
HANGING = skeleton((0, 0, -1), (math.sin(BEND), 0, -math.cos(BEND)),
                   (1, 0, 0), (math.cos(BEND), 0, -math.sin(BEND)))


class Probe(Node):
    kind = "probe"
    inputs = ("mapped",)
    outputs = ("skeleton_smoothed",)

    async def setup(self) -> None:
        self.pub = self.publisher(self.keys.skeleton_smoothed)
        self.inbox = {arm: self.subscribe(self.keys.mapped(arm), delivery="fifo")
                      for arm in ("right", "left")}

    async def send(self, positions: np.ndarray, stamp: int, states: np.ndarray | None = None
                   ) -> dict[str, MappedJoints]:
        st = np.full(N_JOINTS, TRACKED, np.uint8) if states is None else states
        self.pub.put(SkeletonFrame(header=Header(stamp_ns=stamp, frame_id="head_camera"),
                                   positions=NDArray.of(positions), states=NDArray.of(st)))
        out = {}
        for arm, inbox in self.inbox.items():
            _, msg = await asyncio.wait_for(inbox.get(), 3)
            out[arm] = msg
        return out


async def test_mapper_node_maps_poses_and_flags_degenerate_frames(bus) -> None:
    mapper = MapperNode(MapperNodeConfig(), bus)
    probe = Probe(bus=bus)
    async with running(mapper, probe):
        probe.session.put(probe.keys.skeleton_smoothed, b"\x00garbage")

        got = await probe.send(LATERAL, 1_000)
        r, lf = got["right"], got["left"]
        assert r.ok and lf.ok, (r.reason, lf.reason)
        assert r.names == list(arm_joint_names("right")) and lf.names == list(arm_joint_names("left"))
        np.testing.assert_allclose(r.positions.numpy(), [-PI / 4, 0, PI / 2, BEND, 0, DEFAULT_W1, 0],
                                   atol=1e-9)
        np.testing.assert_allclose(lf.positions.numpy(), [PI / 4, 0, -PI / 2, BEND, 0, DEFAULT_W1, 0],
                                   atol=1e-9)
        assert r.header.stamp_ns == 1_000 and r.header.frame_id == "head_camera"
        np.testing.assert_allclose(r.hand_position, LATERAL[J["HandRight"]])
        np.testing.assert_allclose(lf.hand_position, LATERAL[J["HandLeft"]])

        got = await probe.send(REACH, 2_000)
        np.testing.assert_allclose(got["right"].positions.numpy()[:4], [PI / 4, 0, 0, BEND], atol=1e-9)
        np.testing.assert_allclose(got["left"].positions.numpy()[:4], [-PI / 4, 0, 0, BEND], atol=1e-9)

        got = await probe.send(HANGING, 3_000)
        r = got["right"]
        assert not r.ok and "parallel" in r.reason
        # No angles at all (not zeros, not NaN): nothing a consumer could take for a target.
        assert r.names == [] and r.positions.numpy().shape == (0,)
        assert got["left"].ok  # the other arm still maps
        assert r.header.stamp_ns == 3_000

        # The right hand lost: not mapped, and no hand position reported.
        states = np.full(N_JOINTS, TRACKED, np.uint8)
        states[J["HandRight"]] = NOT_TRACKED
        lost = REACH.copy()
        lost[J["HandRight"]] = np.nan
        got = await probe.send(lost, 4_000, states)
        assert not got["right"].ok and "missing" in got["right"].reason
        assert got["right"].hand_position is None and got["right"].positions.numpy().size == 0
        assert got["left"].ok

        assert mapper.counters.decode_errors[probe.keys.skeleton_smoothed] == 1


async def test_mapper_node_mirror_and_one_arm(bus) -> None:
    cfg = MapperNodeConfig(arms=["left"], mirror=True, w1=-1.0, w_e1=0.5)
    mapper = MapperNode(cfg, bus)
    probe = Probe(bus=bus)
    async with running(mapper, probe):
        probe.pub.put(SkeletonFrame(header=Header(stamp_ns=5), positions=NDArray.of(HANGING),
                                    states=NDArray.of(np.full(N_JOINTS, TRACKED, np.uint8))))
        _, msg = await asyncio.wait_for(probe.inbox["left"].get(), 3)
        # Mirror: the robot's left arm follows the teacher's right arm, hanging here.
        assert not msg.ok and "teacher's right" in msg.reason and msg.names == []
        np.testing.assert_allclose(msg.hand_position, HANGING[J["HandRight"]])
        probe.pub.put(SkeletonFrame(header=Header(stamp_ns=6), positions=NDArray.of(LATERAL),
                                    states=NDArray.of(np.full(N_JOINTS, TRACKED, np.uint8))))
        _, msg = await asyncio.wait_for(probe.inbox["left"].get(), 3)
        assert msg.ok
        np.testing.assert_allclose(msg.positions.numpy(), [PI / 4, 0, -PI / 2, 0.5 * BEND, 0, -1.0, 0],
                                   atol=1e-9)
        await asyncio.sleep(0.2)  # waits on purpose: a right-arm message would arrive meanwhile
        assert probe.inbox["right"]._queue.empty()  # right arm not configured: not published


def test_mapper_config_validation() -> None:
    with pytest.raises(ValueError, match="arms"):
        MapperNodeConfig(arms=["middle"])
    with pytest.raises(ValueError, match="w_s0"):
        MapperNodeConfig(w_s0=-1.0)
    with pytest.raises(ValueError, match="wrist w1"):
        MapperNodeConfig(w1=3.0)
