"""Skeleton replay source: plays a recorded Kinect CSV file onto ``sensors/skeleton/raw``.

It stands in for the live Kinect (or the synthetic teacher): one SkeletonFrame per recorded
frame, with the recorded tracking states, in the Kinect camera frame (``frame_id`` "kinect").
Frames go out at a fixed rate (30 Hz, the Kinect's) or with the recording's own timestamps
(its dropped-frame gaps included), optionally faster and in a loop.

Stamps carry stream time, not publication time: the wall clock when playback started plus
the frame's offset in the stream (so a replay at ``speed`` 10 still looks like 30 Hz data to
the smoother, and wall-clock jitter never reaches the filters).

With ``puppet`` on it also poses the simulator's teaching puppet (``sim/puppet``, as the
synthetic teacher does), so a film of the scene shows the recorded person beside the robot.
The recordings come from a level Kinect; the person is placed with their median SpineBase at
``puppet_stand`` in the robot's base frame, facing the robot. That placement is a rotation
and a translation, which leave every vector between joints (and so the mapping) unchanged.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass, field

import numpy as np

from protocol.arrays import NDArray
from protocol.kinect import JOINT_INDEX, NOT_TRACKED, PUPPET_JOINTS
from protocol.kinect_csv import KinectRecording, read_kinect_csv
from protocol.messages import Header, PuppetState, SkeletonFrame
from services.runtime import Node, NodeConfig

FRAME_ID = "kinect"
SETTLE_S = 0.3  # after a subscriber appears, before the first frame
# A level Kinect facing the person, who faces the robot across the table: the sensor's x (its
# left, the person's right) is the base frame's +y, its y (up) is +z, its z (towards the
# person) is +x. Rows: base axes in Kinect coordinates.
LEVEL_KINECT_TO_BASE = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass
class SkeletonReplayConfig(NodeConfig):
    file: str = ""  # the Kinect CSV recording to play (format of data/kinect-gestures)
    rate_hz: float = 30.0  # frames per second; 0 = the recording's own timestamps
    speed: float = 1.0  # playback speed factor (2 = twice as fast); stamps keep stream time
    loop: bool = False  # start again after the last frame, until stopped
    wait_subscriber_s: float = 2.0  # wait up to this long for a subscriber before frame 1
    strict: bool = False  # refuse a file with a malformed line (default: skip such lines)
    hold_first_s: float = 0.0  # repeat the first frame up to this long before playing (a followed robot catches up)
    puppet: bool = False  # also pose the simulator's teaching puppet (sim/puppet) from the frames
    # Where the recorded person's median SpineBase stands, robot base frame (m); the default
    # is where the synthetic teacher stands in scene_teach, across the table.
    puppet_stand: list[float] = field(default_factory=lambda: [1.8, 0.0, -0.03])

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.file:
            raise ValueError("file: give the Kinect CSV recording to play")
        if not (self.rate_hz >= 0 and math.isfinite(self.rate_hz)):
            raise ValueError(f"rate_hz must be >= 0 (0 = recorded timestamps), got {self.rate_hz}")
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed must be positive, got {self.speed}")
        if not (0.0 <= self.hold_first_s <= 600.0):
            raise ValueError(f"hold_first_s must be in [0, 600] s, got {self.hold_first_s}")
        if self.wait_subscriber_s < 0:
            raise ValueError("wait_subscriber_s must be >= 0")
        if len(self.puppet_stand) != 3 or not all(math.isfinite(v) for v in self.puppet_stand):
            raise ValueError(f"puppet_stand must be three finite coordinates (m), got "
                             f"{self.puppet_stand!r}")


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


def puppet_positions(rec: KinectRecording, stand: np.ndarray | list[float]) -> np.ndarray:
    """Every frame's joints (T, 25, 3) in the robot base frame, for the puppet: rotated from
    a level Kinect (:data:`LEVEL_KINECT_TO_BASE`) and moved so that the median SpineBase of
    the frames where it was seen lands on ``stand``. Joints not seen stay NaN."""
    stand = np.asarray(stand, dtype=np.float64)
    if stand.shape != (3,) or not np.all(np.isfinite(stand)):
        raise ValueError(f"stand must be a finite 3-vector, got {stand!r}")
    seen = rec.states > NOT_TRACKED
    pos = np.where(seen[:, :, None], rec.positions, np.nan)
    base = pos @ LEVEL_KINECT_TO_BASE.T
    spine = base[:, JOINT_INDEX["SpineBase"]]
    spine = spine[np.all(np.isfinite(spine), axis=1)]
    if spine.shape[0] == 0:
        raise ValueError("the recording never sees SpineBase: nowhere to stand the puppet")
    return base + (stand - np.median(spine, axis=0))


def puppet_state(base: np.ndarray, stamp_ns: int) -> PuppetState | None:
    """The puppet points of one frame (``base`` (25, 3)) that are known; None if none is."""
    names, points = [], []
    for name, joint in PUPPET_JOINTS.items():
        p = base[JOINT_INDEX[joint]]
        if np.all(np.isfinite(p)):
            names.append(name)
            points.append(p)
    if not names:
        return None
    return PuppetState(header=Header(stamp_ns=stamp_ns, frame_id="base"), names=names,
                       points=NDArray.of(np.stack(points)))


class SkeletonReplayNode(Node):
    """Plays a Kinect v2 CSV recording on sensors/skeleton/raw (frame "kinect", recorded
    tracking states), at a fixed rate or with the recorded timing, optionally looping."""

    kind = "skeleton_replay"
    Config = SkeletonReplayConfig
    inputs = ()
    outputs = ("skeleton_raw", "puppet")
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
        self.puppet_base: np.ndarray | None = None
        if c.puppet:
            self.puppet_base = puppet_positions(self.recording, c.puppet_stand)
            self.puppet_out = self.publisher(self.keys.puppet)
        self.finished = asyncio.Event()  # set once the last frame of the last pass is out
        self.play_started: float | None = None  # monotonic time of the first played frame
        self.frames_held = 0  # frames sent while holding the first one
        self._release = asyncio.Event()

    def _send(self, i: int, stamp: int) -> None:
        self.out.put(to_frame(self.recording, i, stamp))
        self.frames_sent += 1
        if self.puppet_base is not None:
            pose = puppet_state(self.puppet_base[i], stamp)
            if pose is not None:
                self.puppet_out.put(pose)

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

    def release_hold(self) -> None:
        """End the first frame's hold now (a followed robot has caught up)."""
        self._release.set()

    async def main(self) -> int:
        c, rec = self.config, self.recording
        await self._wait_for_subscriber()
        offsets, period = frame_offsets(rec, c.rate_hz)
        stamp0 = time.time_ns()
        start = time.monotonic()
        self.log.info("playing %s: %d frames, %s, speed %g%s%s", c.file, rec.n_frames,
                      f"{c.rate_hz:g} Hz" if c.rate_hz else "recorded timing", c.speed,
                      ", looping" if c.loop else "",
                      f", first frame held up to {c.hold_first_s:g} s" if c.hold_first_s else "")
        # The hold: the first frame at the frame interval until hold_first_s has passed or
        # release_hold is called. Stream time runs on through it.
        dt = period / rec.n_frames
        lead = 0.0
        while lead < c.hold_first_s and not self._release.is_set():
            self._send(0, stamp0 + int(round(lead * 1e9)))
            lead += dt
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._release.wait(),
                                       max(0.0, start + lead / c.speed - time.monotonic()))
        self.frames_held = self.frames_sent
        if lead:
            lead = max(lead, (time.monotonic() - start) * c.speed)
            self.log.info("first frame held %.2f s (%d frames)", lead, self.frames_held)
        self.play_started = time.monotonic()
        start = self.play_started - lead / c.speed
        passes = 0
        while True:
            for i, t in enumerate(offsets):
                stream_t = lead + passes * period + float(t)
                delay = start + stream_t / c.speed - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
                self._send(i, stamp0 + int(round(stream_t * 1e9)))
            passes += 1
            if not c.loop:
                break
        self.finished.set()
        self.log.info("replay done: %d frames sent", self.frames_sent)
        return 0
