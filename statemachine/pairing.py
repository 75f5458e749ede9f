"""Pair skeleton frames with object detections by their stamps, for the segmenter.

Pure: stamps and positions in, paired frames out; no I/O, no clock, no asyncio. The
sequencer node gives every skeleton frame and every detection of its camera to a
:class:`StampPairer` and feeds each :class:`PairedFrame` it returns to the
:class:`statemachine.segmenter.Segmenter`.

Why by stamp: skeleton frames come at 30 Hz, detections at the camera's rate (15 Hz in
the simulator) and a camera period plus the tracker's latency after their stamp. Pairing
a frame with the latest detection to *arrive* hands it a block that old, which makes the
block coming to rest (the end of a demonstration) look a couple of frames late. So:

* a frame waits for the first detection stamped at or after it, at most ``max_wait_s``
  (counted in frame stamps: when frames that much newer are in, it goes without);
* the block's position at the frame's stamp is interpolated between the detections
  around it; the target is the nearest detection's; when the nearest detection is more
  than ``max_object_age_s`` from the frame there is neither;
* a hand given in the Kinect frame is moved to the base frame with the nearest
  detection's camera pose;
* the teacher's block is picked among same-coloured blobs as each detection arrives
  (:meth:`StampPairer.pick_block`: parts of Baxter are red too);
* the target is re-measured only while the block is clear of it (``target_clear_m``):
  the block sitting on it hides part of it and shifts its detection, and the target does
  not move during a demonstration.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocol.cameras import from_camera

_KINECT_TO_OPTICAL = np.array([-1.0, -1.0, 1.0])  # Kinect frame = optical frame turned pi about z
# Detections kept for pairing: frames wait at most max_wait_s, so 32 covers a 30 Hz camera
# with a second of slack; the oldest fall out first.
_KEPT_DETECTIONS = 32


def kinect_to_base(points_k: np.ndarray, cam_position: Sequence[float],
                   cam_orientation: Sequence[float]) -> np.ndarray:
    """Kinect-frame points (N, 3) into the base frame, given the camera's optical-frame pose."""
    return from_camera(np.atleast_2d(points_k) * _KINECT_TO_OPTICAL, np.asarray(cam_position),
                       np.asarray(cam_orientation))


@dataclass(frozen=True)
class PairingConfig:
    """How frames and detections are paired; defaults suit a 30 Hz skeleton, 15 Hz camera."""

    # A detection farther than this (s) from a frame's stamp says nothing about the block
    # at that frame; 0 = never too far.
    max_object_age_s: float = 0.5
    # A frame waits at most this long (s, in frame stamps) for the detection stamped after
    # it; a camera period plus the tracker's latency fit well within 0.3 s.
    max_wait_s: float = 0.3
    # A blob this close (m) to the last block position is the same block.
    track_gate_m: float = 0.15
    # The target is re-measured only while the block is this far (m, x-y) from it.
    target_clear_m: float = 0.10

    def __post_init__(self) -> None:
        for name in ("max_object_age_s", "max_wait_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("track_gate_m", "target_clear_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")


@dataclass(frozen=True)
class PairedFrame:
    """One skeleton frame with the block and target at its stamp, all in the base frame;
    the arguments of :meth:`Segmenter.update` (None = not known at this frame)."""

    stamp_ns: int
    hand: np.ndarray | None
    obj: np.ndarray | None
    target: np.ndarray | None


_Pose = tuple[tuple[float, ...], tuple[float, ...]]


@dataclass(frozen=True)
class _Seen:
    """One detection, reduced to what pairing needs."""

    stamp_ns: int
    obj: np.ndarray | None  # the picked block
    target: np.ndarray | None  # the target as last measured
    pose: _Pose  # the camera's optical-frame pose (position, orientation w x y z)


@dataclass(frozen=True)
class _Frame:
    stamp_ns: int
    hand: np.ndarray | None
    in_base: bool


class StampPairer:
    """Buffers frames until their detections are in; see the module docstring."""

    def __init__(self, config: PairingConfig | None = None) -> None:
        self.config = config or PairingConfig()
        self.reset()

    def reset(self) -> None:
        """Forget every frame and detection (a new teach session)."""
        self._seen: deque[_Seen] = deque(maxlen=_KEPT_DETECTIONS)
        self._frames: deque[_Frame] = deque()
        self._newest_frame_ns: int | None = None
        self._last_hand: _Frame | None = None  # the newest frame with a hand (picks the block)
        self._block: np.ndarray | None = None  # the last block picked
        self._target: np.ndarray | None = None

    @property
    def waiting(self) -> int:
        """Frames buffered until their detection is in."""
        return len(self._frames)

    # ------------------------------------------------------------------ inputs

    def add_detection(self, stamp_ns: int, blocks: Sequence[np.ndarray],
                      targets: Sequence[np.ndarray], cam_position: Sequence[float],
                      cam_orientation: Sequence[float]) -> list[PairedFrame]:
        """One detection message: block candidates (largest first), target candidates (the
        first is used), camera pose; returns the frames it completes, oldest first.

        A detection stamped no later than the previous one is dropped (a reordered message).
        """
        stamp_ns = int(stamp_ns)
        if self._seen and stamp_ns <= self._seen[-1].stamp_ns:
            return []
        pose = (tuple(map(float, cam_position)), tuple(map(float, cam_orientation)))
        hand = None if self._last_hand is None else self._hand_in_base(self._last_hand, pose)
        obj = self.pick_block([np.asarray(p, dtype=float) for p in blocks], hand)
        target = np.asarray(targets[0], dtype=float) if len(targets) else None
        if target is not None and (obj is None or self._target is None or float(
                np.linalg.norm(obj[:2] - target[:2])) > self.config.target_clear_m):
            self._target = target
        self._seen.append(_Seen(stamp_ns, obj, self._target, pose))
        return self._drain()

    def add_frame(self, stamp_ns: int, hand: np.ndarray | None,
                  in_base: bool = False) -> list[PairedFrame]:
        """One skeleton frame: the followed hand joint (None when not tracked well enough),
        in the Kinect frame unless ``in_base``; returns the frames now complete, oldest first."""
        frame = _Frame(int(stamp_ns), None if hand is None else np.asarray(hand, dtype=float),
                       in_base)
        newest = self._newest_frame_ns
        if newest is not None and frame.stamp_ns < newest - self.config.max_wait_s * 1e9:
            # The frames' clock went back (a restarted or looping source, a teacher moving
            # to the sim clock): frames still buffered belong to the old clock and the wait
            # is counted from the new one. Detections are on their own clock: kept.
            self._frames.clear()
            self._newest_frame_ns = self._last_hand = None
        self._frames.append(frame)
        if self._newest_frame_ns is None or frame.stamp_ns > self._newest_frame_ns:
            self._newest_frame_ns = frame.stamp_ns
        if frame.hand is not None:
            self._last_hand = frame
        return self._drain()

    def pick_block(self, candidates: list[np.ndarray], hand: np.ndarray | None
                   ) -> np.ndarray | None:
        """The teacher's block among same-coloured blobs: the one nearest the last pick while
        within ``track_gate_m``, else the one nearest the hand (the block the person
        handles), else the first (perception lists blobs largest first). Remembers the pick."""
        if not candidates:
            return None
        pick = None
        if self._block is not None:
            d = [float(np.linalg.norm(p - self._block)) for p in candidates]
            if min(d) < self.config.track_gate_m:
                pick = candidates[int(np.argmin(d))]
        if pick is None and hand is not None:
            pick = min(candidates, key=lambda p: float(np.linalg.norm(p - hand)))
        self._block = pick if pick is not None else candidates[0]
        return self._block

    # ------------------------------------------------------------------ pairing

    def _drain(self) -> list[PairedFrame]:
        """Every buffered frame whose detection is in (or that waited long enough)."""
        out: list[PairedFrame] = []
        wait_ns = self.config.max_wait_s * 1e9
        newest_frame = self._newest_frame_ns
        while self._frames:
            stamp = self._frames[0].stamp_ns
            newest = self._seen[-1].stamp_ns if self._seen else None
            assert newest_frame is not None
            if (newest is None or newest < stamp) and newest_frame - stamp < wait_ns:
                break  # the detection after this frame is still on its way
            out.append(self._pair(self._frames.popleft()))
        return out

    def _pair(self, frame: _Frame) -> PairedFrame:
        stamp = frame.stamp_ns
        before = next((s for s in reversed(self._seen) if s.stamp_ns <= stamp), None)
        after = next((s for s in self._seen if s.stamp_ns > stamp), None)
        near = min((s for s in (before, after) if s is not None),
                   key=lambda s: abs(s.stamp_ns - stamp), default=None)
        hand = self._hand_in_base(frame, None if near is None else near.pose)
        max_age = self.config.max_object_age_s * 1e9
        if near is None or (max_age and abs(near.stamp_ns - stamp) > max_age):
            return PairedFrame(stamp, hand, None, None)
        obj = near.obj
        if before is not None and after is not None and before.obj is not None \
                and after.obj is not None:
            f = (stamp - before.stamp_ns) / (after.stamp_ns - before.stamp_ns)
            obj = before.obj + f * (after.obj - before.obj)
        return PairedFrame(stamp, hand, obj, near.target)

    @staticmethod
    def _hand_in_base(frame: _Frame, pose: _Pose | None) -> np.ndarray | None:
        """The frame's hand in the base frame; None without a camera pose to move it with."""
        if frame.hand is None or frame.in_base:
            return frame.hand
        return None if pose is None else kinect_to_base(frame.hand, *pose)[0]
