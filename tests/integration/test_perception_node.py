"""The perception node over real Zenoh: a rendered head-camera RGB-D pair in, both blocks
out near ground truth in the base frame; unusable depth, unpaired frames and garbage
survived."""

from __future__ import annotations

import asyncio
import contextlib

import numpy as np
import pytest

from protocol.messages import CameraFrame, Header, ObjectDetections
from services.perception.node import PerceptionConfig, PerceptionNode
from services.runtime import Node
from sim_bridge.sensors import CameraInfo
from sim_bridge.sim import Simulator
from tests.helpers import running

W, H = 320, 240
CAM = "head_camera"
DT = 33_333_333  # ns between frames at 30 Hz


def camera_frames(rgb: np.ndarray, depth: np.ndarray, info: CameraInfo, stamp: int
                  ) -> tuple[CameraFrame, CameraFrame]:
    """The rgb8 and 32FC1 frames a bridge would publish for one render."""
    common = dict(camera=CAM, width=W, height=H, fx=info.fx, fy=info.fy, cx=info.cx, cy=info.cy,
                  position=[float(v) for v in info.position],
                  orientation=[float(v) for v in info.quaternion])
    header = Header(stamp_ns=stamp, frame_id=CAM)
    rgb_msg = CameraFrame(header=header, encoding="rgb8", step=W * 3,
                          data=np.ascontiguousarray(rgb, np.uint8).tobytes(), **common)
    depth_msg = CameraFrame(header=Header(stamp_ns=stamp, frame_id=CAM), encoding="32FC1",
                            step=W * 4, data=np.ascontiguousarray(depth, "<f4").tobytes(), **common)
    return rgb_msg, depth_msg


class Probe(Node):
    kind = "probe"
    inputs = ("objects",)
    outputs = ("camera_rgb", "camera_depth")

    async def setup(self) -> None:
        self.rgb = self.publisher(self.keys.camera(CAM, "rgb"))
        self.depth = self.publisher(self.keys.camera(CAM, "depth"))
        self.objects = self.subscribe(self.keys.objects, delivery="fifo")

    async def send(self, frames: tuple[CameraFrame, CameraFrame]) -> ObjectDetections:
        """Put the pair and wait for the detections. Camera keys are best-effort (Zenoh drops
        a sensor sample rather than block), so the same pair is put again each second until
        they come: perception uses a stamp once, so a pair that did arrive is not redone."""
        deadline = asyncio.get_running_loop().time() + 10
        while True:
            self.rgb.put(frames[0])
            self.depth.put(frames[1])
            try:
                _, msg = await asyncio.wait_for(self.objects.get(), 1.0)
                return msg
            except TimeoutError:
                if asyncio.get_running_loop().time() > deadline:
                    raise


@pytest.fixture(scope="module")
def scene() -> tuple[np.ndarray, np.ndarray, CameraInfo, dict[str, np.ndarray]]:
    with Simulator("assembly", seed=7) as sim:
        rgb, depth = sim.render(CAM, W, H, depth=True)
        info = sim.camera_info(CAM, W, H)
        truth = {k: p.position for k, p in sim.object_poses().items()}
    return rgb, depth, info, truth


async def test_perception_node_finds_both_blocks(bus, scene) -> None:
    rgb, depth, info, truth = scene
    node = PerceptionNode(PerceptionConfig(), bus)
    probe = Probe(bus=bus)
    async with running(node, probe):
        probe.session.put(probe.keys.camera(CAM, "rgb"), b"\x00garbage")

        msg = await probe.send(camera_frames(rgb, depth, info, 1 * DT))
        found = {o.label: o for o in msg.objects}
        assert set(found) == {"block_a", "block_b"}
        for label, obj in found.items():
            err = np.linalg.norm(np.array(obj.position) - truth[label])
            assert err < 0.010, f"{label} off by {err * 1e3:.1f} mm"
            assert obj.area_px > 20 and 0.5 <= obj.confidence <= 1.0
        assert msg.header.stamp_ns == 1 * DT and msg.camera == CAM
        np.testing.assert_allclose(msg.camera_position, info.position)
        np.testing.assert_allclose(msg.camera_orientation, info.quaternion)

        # Depth all NaN: a frame is processed, nothing is reported. Its stamp is within the
        # pairing tolerance of the first pair's, which must not be paired with it again.
        msg = await probe.send(camera_frames(rgb, np.full_like(depth, np.nan), info, DT + 10**6))
        assert msg.objects == [] and msg.header.stamp_ns == DT + 10**6

        # An rgb frame without its depth partner yields nothing; the pair then does. The
        # detections come in order, so the next one out is the pair's, not the lone frame's.
        rgb_only, _ = camera_frames(rgb, depth, info, 3 * DT)
        probe.rgb.put(rgb_only)
        msg = await probe.send(camera_frames(rgb, depth, info, 4 * DT))
        assert msg.header.stamp_ns == 4 * DT and len(msg.objects) == 2

        # A depth image sent on the rgb key is refused and counted.
        _, wrong = camera_frames(rgb, depth, info, 5 * DT)
        probe.rgb.put(wrong)
        rgb_key = probe.keys.camera(CAM, "rgb")
        for _ in range(300):  # poll: a loaded machine may take a while to deliver
            if node.counters.decode_errors.get(rgb_key) == 2:
                break
            await asyncio.sleep(0.01)
        assert node.counters.decode_errors[rgb_key] == 2
        assert node.frames_processed == 3


async def test_perception_node_rate_limit_skips_to_the_newest_pair(bus, scene) -> None:
    rgb, depth, info, _ = scene
    node = PerceptionNode(PerceptionConfig(max_rate_hz=2.0), bus)
    probe = Probe(bus=bus)
    async with running(node, probe):
        for i in range(1, 7):  # six pairs in 0.3 s; at most one pair per 0.5 s is processed
            probe.rgb.put(camera_frames(rgb, depth, info, i * DT)[0])
            probe.depth.put(camera_frames(rgb, depth, info, i * DT)[1])
            await asyncio.sleep(0.05)
        got = []
        with contextlib.suppress(TimeoutError):
            while len(got) < 6:
                got.append((await asyncio.wait_for(probe.objects.get(), 1.0))[1])
    assert 1 <= len(got) <= 2
    assert got[-1].header.stamp_ns == 6 * DT  # the newest frame, not a queued old one


def test_perception_config_validation() -> None:
    cfg = PerceptionConfig(objects=["a:red", "p:pink"], colors={"pink": [[140, 50, 100, 160, 255, 255]]})
    assert [s.label for s in cfg.specs()] == ["a", "p"]
    assert cfg.specs()[1].ranges == ((140, 50, 100, 160, 255, 255),)
    with pytest.raises(ValueError, match="label:colour"):
        PerceptionConfig(objects=["block_a"])
    with pytest.raises(ValueError, match="label:colour"):
        PerceptionConfig(objects=["block_a:mauve"])
    with pytest.raises(ValueError, match="twice"):
        PerceptionConfig(objects=["a:red", "a:blue"])
    with pytest.raises(ValueError, match="6 values"):
        PerceptionConfig(objects=["a:x"], colors={"x": [[1, 2, 3]]})
