"""Skeleton replay source: plays a recorded Kinect CSV file onto ``sensors/skeleton/raw``.

It stands in for the live Kinect (or the synthetic teacher): one SkeletonFrame per recorded
frame, with the recorded tracking states, in the Kinect camera frame (``frame_id`` "kinect").
Frames go out at a fixed rate (30 Hz, the Kinect's) or with the recording's own timestamps
(its dropped-frame gaps included), optionally faster and in a loop.

Stamps carry stream time, not publication time: the wall clock when playback started plus
the frame's offset in the stream (so a replay at ``speed`` 10 still looks like 30 Hz data to
the smoother, and wall-clock jitter never reaches the filters).
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass

import numpy as np

from protocol.arrays import NDArray
from protocol.kinect import NOT_TRACKED
from protocol.messages import Header, SkeletonFrame
from services.runtime import Node, NodeConfig
from sim_bridge.kinect_csv import KinectRecording, read_kinect_csv

FRAME_ID = "kinect"
SETTLE_S = 0.3  # after a subscriber appears, before the first frame


@dataclass
class SkeletonReplayConfig(NodeConfig):
    file: str = ""  # the Kinect CSV recording to play (format of data/kinect-gestures)
    rate_hz: float = 30.0  # frames per second; 0 = the recording's own timestamps
    speed: float = 1.0  # playback speed factor (2 = twice as fast); stamps keep stream time
    loop: bool = False  # start again after the last frame, until stopped
    wait_subscriber_s: float = 2.0  # wait up to this long for a subscriber before frame 1
    strict: bool = False  # refuse a file with a malformed line (default: skip such lines)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.file:
            raise ValueError("file: give the Kinect CSV recording to play")
        if not (self.rate_hz >= 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"rate_hz must be >= 0 (0 = recorded timestamps), got {self.rate_hz}")
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed must be positive, got {self.speed}")
        if self.wait_subscriber_s < 0:
            raise ValueError("wait_subscriber_s must be >= 0")


def frame_offsets(rec: KinectRecording, rate_hz: float) -> tuple[np.ndarray, float]:
    """Stream time (s) of each frame and the length of one pass (to the frame after the
    last, so a loop keeps the cadence): ``i / rate`` at a fixed rate, else the recording's
    timestamps with one median frame interval appended."""
    n = rec.n_frames
    if rate_hz > 0:
        return np.arange(n) / rate_hz, n / rate_hz
    dt = float(np.median(np.diff(rec.t))) if n > 1 else 1 / 30
    return rec.t.copy(), float(rec.t[-1]) + dt


def to_frame(rec: KinectRecording, i: int, stamp_ns: int) -> SkeletonFrame:
    """Frame ``i`` as a message. A joint reported seen but without a finite position (a
    corrupt line) is sent as not tracked: a SkeletonFrame may not carry such a point."""
    pos = rec.positions[i]
    states = rec.states[i].astype(np.uint8)
    states[~np.all(np.isfinite(pos), axis=1)] = NOT_TRACKED
    return SkeletonFrame(header=Header(stamp_ns=stamp_ns, frame_id=FRAME_ID),
                         positions=NDArray.of(pos), states=NDArray.of(states))


class SkeletonReplayNode(Node):
    """Plays a Kinect v2 CSV recording on sensors/skeleton/raw (frame "kinect", recorded
    tracking states), at a fixed rate or with the recorded timing, optionally looping."""

    kind = "skeleton_replay"
    Config = SkeletonReplayConfig
    inputs = ()
    outputs = ("skeleton_raw",)
    config: SkeletonReplayConfig

    async def setup(self) -> None:
        c = self.config
        self.recording = await asyncio.to_thread(read_kinect_csv, c.file, strict=c.strict)
        for s in self.recording.skipped:
            self.log.warning("%s:%d skipped: %s", c.file, s.line, s.reason)
        if self.recording.n_frames == 0:
            raise ValueError(f"{c.file}: no valid frames")
        self.out = self.publisher(self.keys.skeleton_raw, express=True)
        self.frames_sent = 0

    async def _wait_for_subscriber(self) -> None:
        """A replay that starts before anyone listens loses its first frames; so can one that
        starts the moment a route appears (peers are still settling their links)."""
        probe = self.session.declare_publisher(self.keys.skeleton_raw)
        try:
            deadline = time.monotonic() + self.config.wait_subscriber_s
            while time.monotonic() < deadline and not probe.matching_status.matching:
                await asyncio.sleep(0.02)
        finally:
            probe.undeclare()
        await asyncio.sleep(SETTLE_S)

    async def main(self) -> int:
        c, rec = self.config, self.recording
        await self._wait_for_subscriber()
        offsets, period = frame_offsets(rec, c.rate_hz)
        stamp0 = time.time_ns()
        start = time.monotonic()
        passes = 0
        self.log.info("playing %s: %d frames, %s, speed %g%s", c.file, rec.n_frames,
                      f"{c.rate_hz:g} Hz" if c.rate_hz else "recorded timing", c.speed,
                      ", looping" if c.loop else "")
        while True:
            for i, t in enumerate(offsets):
                stream_t = passes * period + float(t)
                delay = start + stream_t / c.speed - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
                self.out.put(to_frame(rec, i, stamp0 + int(round(stream_t * 1e9))))
                self.frames_sent += 1
            passes += 1
            if not c.loop:
                break
        self.log.info("replay done: %d frames sent", self.frames_sent)
        return 0
