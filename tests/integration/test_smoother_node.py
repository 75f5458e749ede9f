"""The smoother node over real Zenoh: raw frames in, smoothed frames out, garbage survived."""

from __future__ import annotations

import asyncio
import json

import numpy as np

from protocol.arrays import NDArray
from protocol.kinect import JOINT_INDEX
from protocol.messages import Header, SkeletonFrame
from services.runtime import Node
from services.smoother.holt import holt_series
from services.smoother.node import SmootherConfig, SmootherNode
from tests.helpers import running


class Probe(Node):
    kind = "probe"
    inputs = ("skeleton_smoothed",)
    outputs = ("skeleton_raw",)

    async def setup(self) -> None:
        self.raw = self.publisher(self.keys.skeleton_raw)
        self.smoothed = self.subscribe(self.keys.skeleton_smoothed, delivery="fifo")


async def test_smoother_node_matches_batch_holt(bus) -> None:
    rng = np.random.default_rng(0)
    frames = np.cumsum(rng.normal(0, 0.01, (30, 25, 3)), axis=0) + 1.0
    smoother = SmootherNode(SmootherConfig(alpha=0.3, gamma=0.85), bus)
    probe = Probe(bus=bus)
    async with running(smoother, probe):
        probe.session.put(probe.keys.skeleton_raw, b"\x00garbage")
        for i, pos in enumerate(frames):
            probe.raw.put(SkeletonFrame(header=Header(stamp_ns=(i + 1) * 33_333_333),
                                        positions=NDArray.of(pos),
                                        states=NDArray.of(np.full(25, 2, np.uint8))))
            # Paced like a Kinect (faster, still): skeleton keys are best-effort sensor
            # streams, so a burst on a loaded machine may legitimately drop frames.
            await asyncio.sleep(0.01)
        got = []
        for _ in frames:
            _, msg = await asyncio.wait_for(probe.smoothed.get(), 3)
            got.append(msg.positions.numpy())
        assert smoother.counters.decode_errors[probe.keys.skeleton_raw] == 1
    expected, _ = holt_series(frames, 0.3, 0.85)
    np.testing.assert_allclose(np.stack(got), expected, atol=1e-12)


async def test_smoother_node_runs_per_joint_factors_from_a_params_file(bus, tmp_path) -> None:
    """`params` = an `lfd tune-smoother --json` file: the joints in it are smoothed with
    their tuned factors, the rest with the global ones, and info/smoother shows them."""
    hand, elbow = JOINT_INDEX["HandRight"], JOINT_INDEX["ElbowRight"]
    tuned = tmp_path / "tuned.json"
    tuned.write_text(json.dumps({
        "HandRight": {"balanced": {"alpha": 0.9, "gamma": 0.4, "objective": 1e-4}},
        "_meta": {"frames": 30}}))
    config = SmootherConfig(alpha=0.2, gamma=0.8, params=str(tuned),
                            joints={"ElbowRight": {"gamma": 0.5}})
    rng = np.random.default_rng(1)
    frames = np.cumsum(rng.normal(0, 0.01, (30, 25, 3)), axis=0) + 1.0
    smoother = SmootherNode(config, bus)
    probe = Probe(bus=bus)
    async with running(smoother, probe):
        for i, pos in enumerate(frames):
            probe.raw.put(SkeletonFrame(header=Header(stamp_ns=(i + 1) * 33_333_333),
                                        positions=NDArray.of(pos),
                                        states=NDArray.of(np.full(25, 2, np.uint8))))
            await asyncio.sleep(0.01)  # paced like a Kinect (best-effort sensor stream)
        got = []
        for _ in frames:
            _, msg = await asyncio.wait_for(probe.smoothed.get(), 3)
            got.append(msg.positions.numpy())
        replies = await probe.query(probe.keys.info("smoother"))
    alpha = np.full(25, 0.2)
    gamma = np.full(25, 0.8)
    alpha[hand], gamma[hand], gamma[elbow] = 0.9, 0.4, 0.5
    expected, _ = holt_series(frames, alpha[:, None], gamma[:, None])
    np.testing.assert_allclose(np.stack(got), expected, atol=1e-12)
    # The factors matter here: the global pair smooths the hand visibly differently.
    uniform, _ = holt_series(frames, 0.2, 0.8)
    assert np.abs(uniform[:, hand] - expected[:, hand]).max() > 1e-3
    [(_, info)] = replies
    shown = json.loads(info.config_json)
    assert shown["params"] == str(tuned) and shown["alpha"] == 0.2 and shown["gamma"] == 0.8
    assert shown["joints"] == {"HandRight": {"alpha": 0.9, "gamma": 0.4},
                               "ElbowRight": {"gamma": 0.5}}
