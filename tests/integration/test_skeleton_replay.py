"""Skeleton replay over real Zenoh reproduces the recorded Kinect frames, states and timing."""

from __future__ import annotations

import asyncio
import time

import numpy as np

from protocol.kinect import NOT_TRACKED
from protocol.kinect_csv import read_kinect_csv
from services.runtime import Node
from sim_bridge.skeleton_replay import SkeletonReplayConfig, SkeletonReplayNode
from tests.helpers import running, until


class Probe(Node):
    kind = "probe"
    inputs = ("skeleton_raw",)

    async def setup(self) -> None:
        self.frames = self.subscribe(self.keys.skeleton_raw, delivery="fifo")

    async def take(self, n: int) -> dict[int, object]:
        """Up to ``n`` frames by sequence number (1-based), until 3 s pass without one. The
        skeleton key is a sensor key (congestion control DROP), so on a loaded machine a
        frame may be lost; none may be wrong."""
        got = {}
        while len(got) < n:
            try:
                _, f = await asyncio.wait_for(self.frames.get(), 3)
            except TimeoutError:
                break
            got[f.header.seq] = f
        assert len(got) >= n - 2, f"only {len(got)} of {n} frames arrived"
        return got


def _expected(rec, i: int) -> tuple[np.ndarray, np.ndarray]:
    states = rec.states[i].astype(np.uint8)
    states[~np.all(np.isfinite(rec.positions[i]), axis=1)] = NOT_TRACKED
    return rec.positions[i], states


async def test_replay_reproduces_csv_frames_at_a_fixed_rate(bus, kinect_dir) -> None:
    path = kinect_dir / "Ges01_wavehand.csv"
    rec = read_kinect_csv(path)
    probe = Probe(bus=bus)
    replay = SkeletonReplayNode(SkeletonReplayConfig(file=str(path), rate_hz=150.0), bus)
    async with running(probe, replay):
        frames = await probe.take(rec.n_frames)
        assert replay.frames_sent == rec.n_frames
    assert (rec.states == 1).any(), "the recording has inferred joints: states must carry them"
    seqs = np.array(sorted(frames))
    for seq in seqs:
        f = frames[seq]
        pos, states = _expected(rec, seq - 1)
        np.testing.assert_array_equal(f.positions.numpy(), pos)
        np.testing.assert_array_equal(f.states.numpy(), states)
        assert f.header.frame_id == "kinect"
    stamps = np.array([frames[s].header.stamp_ns for s in seqs])
    # Stream time: exactly one frame period apart, no wall-clock jitter.
    np.testing.assert_allclose(np.diff(stamps), np.diff(seqs) * 1e9 / 150.0, atol=1)


async def test_replay_original_timestamps_faster_and_looping(bus, kinect_dir) -> None:
    path = kinect_dir / "Ges04_comehere.csv"
    rec = read_kinect_csv(path)
    probe = Probe(bus=bus)
    replay = SkeletonReplayNode(SkeletonReplayConfig(file=str(path), rate_hz=0.0, speed=8.0,
                                                     loop=True), bus)
    async with running(probe, replay):
        frames = await probe.take(rec.n_frames + 5)
    assert np.any(np.diff(rec.ticks) > 500_000), "the recording has a dropped frame"
    seqs = np.array(sorted(frames))
    stamps = np.array([frames[s].header.stamp_ns for s in seqs])
    first = seqs <= rec.n_frames
    # The recorded intervals (dropped-frame gaps included), though played 8x faster.
    ticks = rec.ticks[seqs[first] - 1]
    np.testing.assert_allclose(stamps[first] - stamps[0], (ticks - ticks[0]) * 100, atol=1)
    assert np.all(np.diff(stamps) > 0), "stamps keep increasing across the loop"
    for seq in seqs[~first]:  # the second pass starts again at frame 0
        np.testing.assert_array_equal(frames[seq].positions.numpy(),
                                      rec.positions[seq - rec.n_frames - 1])


async def test_lfd_skeleton_replay_command(bus, kinect_dir) -> None:
    from lfd.cli import main

    path = kinect_dir / "Ges02_balancinghands.csv"
    rec = read_kinect_csv(path)
    probe = Probe(bus=bus)
    async with running(probe):
        code = await asyncio.to_thread(main, ["skeleton-replay", str(path), "--rate", "300",
                                              "--port", str(bus.port)])
        assert code == 0
        frames = await probe.take(rec.n_frames)
    for seq, f in frames.items():
        np.testing.assert_array_equal(f.positions.numpy(), _expected(rec, seq - 1)[0])


class PuppetProbe(Node):
    kind = "puppet_probe"
    inputs = ("puppet",)

    async def setup(self) -> None:
        self.poses: list[object] = []
        self.subscribe(self.keys.puppet, lambda key, msg: self.poses.append(msg), delivery="fifo")


async def test_replay_holds_the_first_frame_until_released_and_poses_the_puppet(
        bus, kinect_dir) -> None:
    """``hold_first_s`` repeats frame 0 (stamps running on at the frame interval) until
    ``release_hold``; then the recording plays, and each frame also poses the puppet."""
    path = kinect_dir / "Ges01_wavehand.csv"
    rec = read_kinect_csv(path)
    probe, puppets = Probe(bus=bus), PuppetProbe(bus=bus)
    replay = SkeletonReplayNode(SkeletonReplayConfig(file=str(path), rate_hz=60.0,
                                                     hold_first_s=30.0, puppet=True), bus)
    async with running(probe, puppets, replay):
        assert await until(lambda: replay.frames_sent >= 30, 15)  # 0.5 s of hold at 60 Hz
        assert replay.play_started is None, "the hold ended by itself"
        sent_at_release = replay.frames_sent
        replay.release_hold()
        t_release = time.monotonic()
        await asyncio.wait_for(replay.finished.wait(), 10.0)
        # The release ends the hold at once: not one held frame more, the play after it.
        assert replay.frames_held == sent_at_release
        assert replay.play_started is not None and replay.play_started >= t_release
        n_held = replay.frames_held
        frames = await probe.take(n_held + rec.n_frames)
        # Each pose goes out right after its frame: let the last ones arrive.
        for _ in range(100):
            if len(puppets.poses) >= replay.frames_sent:
                break
            await asyncio.sleep(0.02)
    seqs = np.array(sorted(frames))
    held = seqs[seqs <= n_held]
    assert held.size >= 20  # 0.5 s of hold at 60 Hz, the probe's losses aside
    for seq in held:
        np.testing.assert_array_equal(frames[seq].positions.numpy(), _expected(rec, 0)[0])
    played = seqs[seqs > n_held]
    assert played.size >= rec.n_frames - 2
    for seq in played[::10]:
        i = seq - n_held - 1
        np.testing.assert_array_equal(frames[seq].positions.numpy(), _expected(rec, i)[0])
    stamps = np.array([frames[s].header.stamp_ns for s in seqs])
    assert np.all(np.diff(stamps) > 0), "stamps run on through the hold"
    assert np.diff(stamps).max() < 0.5e9, "no jump in stream time at the release"
    # sim/puppet is a sensor key (dropped rather than queued under congestion): allow the
    # few losses a loaded machine makes, as the frames' probe does.
    n_poses = len(puppets.poses)
    assert n_poses >= 0.95 * replay.frames_sent, f"{n_poses} puppet poses for {replay.frames_sent} frames"
