"""Cut demonstrations out of a stream by object-hand distance (thesis §5.2.1, listing C.2).

Pure: positions in, events out; no I/O, no clock, no asyncio. Feed one frame at a
time to :class:`Segmenter` (the sequencer node does this), or a whole recording to
:func:`segment_series` (offline use, tests, benchmarks).

The rule, per demonstration:

* **start** when the hand-object distance stays below ``grasp_distance_m`` for
  ``grasp_frames`` (N) consecutive frames *and* the object then moves more than
  ``moved_distance_m`` from where it rested. The start is stamped at the *first
  frame of the N-run*, i.e. when the hand reached the object, not when the object
  was seen to move: the reach-and-close part of the grasp belongs to the skill, and
  stamping at the move would cut it off. The event is therefore reported a few
  frames after its stamp (``detected_index`` says when).
* **end, reason "placed"** when the object is within ``place_distance_m`` (in x-y)
  of the target, no higher than ``place_height_m`` above it, and has been still (speed below ``still_speed_m_per_frame``) for
  ``still_frames`` (M) frames. Stamped at the first frame of that still run. The
  speed of frame j is measured from j to j + ``still_lag_frames``, so the end is
  reported about M + lag frames after its stamp.
* **end, reason "released"** when the hand is farther than ``release_distance_m``
  from the object for ``release_frames`` consecutive frames (the teacher let go
  away from the target). Stamped at the last frame the hand was still within the
  grasp distance. If the object is resting at the target at that moment the end
  is reported as "placed" instead (the teacher let go before M still frames).
* **abort, reason "lost_tracking"** when the hand is missing for more than
  ``max_missing_frames`` (K) consecutive frames during a demonstration, or the object
  for more than ``max_hidden_frames`` with the hand seen (it is then in the hand, hidden
  by it). Stamped at the last frame with both detections.

Missing frames before a start: up to K neither break nor extend the N-run; more clear
it, except that once the run is complete (armed) the object may stay unseen for up to
``max_hidden_frames`` while the hand stays near where it rested. A hand closing on a
block hides it, and the block is often next seen already lifted; the start is then still
stamped at the first frame of the run.

A start is stamped at the first frame the hand is *seen* at the object: if the
detections of the actual first frames are missing, the stamp is that much later.

After an end or abort the segmenter waits for the hand to move away (beyond the
release distance) before it can arm again, so one grasp never yields two demos.

The thesis' listing counts close frames without ever resetting the counter; here
the frames must be consecutive (a missing frame neither breaks nor extends a run).
Hand, object and target positions must be in the same frame (the robot base).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from enum import Enum, auto
from typing import Literal

import numpy as np

SegmentKind = Literal["start", "end", "abort"]


@dataclass(frozen=True)
class SegmenterConfig:
    """Thresholds of the segmentation rule; defaults are for a Kinect at about 30 fps."""

    # Hand-object distance (m) under which the hand is "at" the object (the thesis'
    # MinDistThreshold). 10 cm: Kinect noise on an inferred hand plus the colour tracker's
    # error on a half-hidden block reach 3 cm, and a hand joint on a block sits 4-5 cm from
    # its centre (measured with the synthetic teacher, whose contact distance is the same).
    grasp_distance_m: float = 0.10
    # N: consecutive frames the hand must stay at the object before a grasp counts
    # (the thesis' MaxDistCount); 5 frames is about 0.17 s at 30 fps.
    grasp_frames: int = 5
    # How far (m) the object must move from its resting position to show it was
    # picked up; well above the centroid noise of a colour tracker (a few mm).
    moved_distance_m: float = 0.02
    # x-y distance (m) from object to target under which the object counts as placed.
    place_distance_m: float = 0.06
    # ... and at most this far (m) above the target's centroid: a teacher pausing to
    # align the block above B is not a place (stacked 4 cm blocks sit 4 cm up).
    place_height_m: float = 0.06
    # M: frames the object must be still at the target to end the demo (~0.33 s).
    still_frames: int = 10
    # Object speed (m per frame) below which it counts as still (12 cm/s at 30 fps).
    still_speed_m_per_frame: float = 0.004
    # Speed is measured over this many frames (1 = frame to frame) and credited to
    # the *earlier* frame of the pair: averaging over 3 keeps a few mm of tracker
    # noise from breaking a still run, and looking forward (the end is reported
    # late anyway) keeps the end stamp from lagging behind the moment of rest.
    still_lag_frames: int = 3
    # Hand-object distance (m) beyond which the hand has let go. Larger than the grasp
    # distance on purpose: the hysteresis keeps a jittery hand from "letting go".
    release_distance_m: float = 0.15
    # Consecutive frames beyond the release distance before a let-go counts, so a
    # single skeleton glitch does not end a demonstration.
    release_frames: int = 3
    # K: consecutive frames with a missing hand or object that are tolerated.
    max_missing_frames: int = 5
    # Frames the object may stay unseen while the hand is seen at it: from the end of the
    # N-run (the hand within the release distance of where the object rested) and during
    # a demonstration (the object is in the hand). A hand closing on a small block hides
    # it from the camera: the synthetic teacher's hides the 21-pixel block for up to about
    # 1 s. 45 frames is 1.5 s at 30 fps.
    max_hidden_frames: int = 45

    def __post_init__(self) -> None:
        for name in ("grasp_distance_m", "moved_distance_m", "place_distance_m",
                     "place_height_m", "still_speed_m_per_frame", "release_distance_m"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        for name in ("grasp_frames", "still_frames", "still_lag_frames", "release_frames"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("max_missing_frames", "max_hidden_frames"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        if self.release_distance_m <= self.grasp_distance_m:
            raise ValueError("release_distance_m must be larger than grasp_distance_m (hysteresis)")

    def thresholds(self) -> dict[str, float]:
        """All settings as floats, for SegmentEvent.thresholds and demo lineage."""
        return {k: float(v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class SegmentOutput:
    """One segmentation event."""

    kind: SegmentKind
    stamp_ns: int  # when it happened (see the module docstring for each kind)
    index: int  # frame index (0-based count of update calls) of stamp_ns
    detected_index: int  # frame index at which the segmenter could tell
    reason: str  # "grasp", "placed", "released" or "lost_tracking"
    start_stamp_ns: int  # stamp of this demonstration's start (== stamp_ns for "start")
    thresholds: dict[str, float] = field(default_factory=dict)


class _Phase(Enum):
    IDLE = auto()  # looking for the hand to stay at the object (the N-run)
    ARMED = auto()  # N-run complete, waiting for the object to move
    RECORDING = auto()  # demonstration under way
    COOLDOWN = auto()  # demo over, waiting for the hand to leave before re-arming


def _as_point(p: Sequence[float] | np.ndarray | None, name: str) -> np.ndarray | None:
    """A finite (3,) float array, or None for a missing detection (None or any NaN)."""
    if p is None:
        return None
    a = np.asarray(p, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    # A detector reporting NaN/inf has not seen the thing: treat it as missing.
    return a if np.all(np.isfinite(a)) else None


class Segmenter:
    """Frame-by-frame segmenter; see the module docstring for the rule."""

    def __init__(self, config: SegmenterConfig | None = None) -> None:
        self.config = config or SegmenterConfig()
        self._thresholds = self.config.thresholds()
        self.frames_out_of_order = 0  # frames dropped because their stamp went backwards
        self.reset()

    @property
    def recording(self) -> bool:
        """True between a start and its end/abort."""
        return self._phase is _Phase.RECORDING

    @property
    def phase(self) -> str:
        """The internal phase name (idle, armed, recording, cooldown), for status displays."""
        return self._phase.name.lower()

    def reset(self) -> None:
        """Forget everything (a demo in progress is dropped without an event)."""
        self._phase = _Phase.IDLE
        self._index = -1
        self._last_stamp: int | None = None
        self._target: np.ndarray | None = None
        self._missing = 0
        # N-run bookkeeping
        self._run_count = 0
        self._run_start: tuple[int, int] | None = None  # (index, stamp)
        self._run_objects: list[np.ndarray] = []
        self._rest: np.ndarray | None = None  # where the object rested before the grasp
        # recording bookkeeping
        self._start_stamp = 0
        self._last_good: tuple[int, int] = (0, 0)
        self._last_contact: tuple[int, int] = (0, 0)
        self._far_count = 0
        self._still_count = 0
        self._still_start: tuple[int, int] | None = None
        cfg = self.config
        # recent object samples (index, stamp, position) for the speed estimate
        self._history: deque[tuple[int, int, np.ndarray]] = deque(
            maxlen=cfg.still_lag_frames + cfg.max_missing_frames + 2)
        self._rec_index = 0  # frame index at which the recording started
        self._credited = -1  # last frame index a speed was credited to

    # ------------------------------------------------------------------ feeding

    def update(
        self,
        stamp_ns: int,
        hand_pos: Sequence[float] | np.ndarray | None,
        object_pos: Sequence[float] | np.ndarray | None,
        target_pos: Sequence[float] | np.ndarray | None = None,
    ) -> list[SegmentOutput]:
        """Feed one frame; returns the events it completes (usually none, at most one).

        ``None`` (or NaN) means "not detected this frame". A missing target keeps the
        last one seen: the target block does not move during a demonstration.
        """
        stamp_ns = int(stamp_ns)
        if self._last_stamp is not None and stamp_ns < self._last_stamp:
            # A replay glitch or reordered message: never let time run backwards.
            self.frames_out_of_order += 1
            return []
        self._last_stamp = stamp_ns
        self._index += 1
        hand = _as_point(hand_pos, "hand_pos")
        obj = _as_point(object_pos, "object_pos")
        target = _as_point(target_pos, "target_pos")
        if target is not None:
            self._target = target
        if obj is not None:
            self._history.append((self._index, stamp_ns, obj))

        if hand is None or obj is None:
            return self._on_missing(hand)
        self._missing = 0
        dist = float(np.linalg.norm(hand - obj))
        if self._phase is _Phase.RECORDING:
            return self._recording(stamp_ns, dist, obj)
        if self._phase is _Phase.COOLDOWN:
            if dist > self.config.release_distance_m:
                self._phase = _Phase.IDLE
            return []
        return self._looking(stamp_ns, dist, obj)

    # ------------------------------------------------------------------ phases

    def _on_missing(self, hand: np.ndarray | None) -> list[SegmentOutput]:
        self._missing += 1
        if self._missing <= self.config.max_missing_frames or self._hidden_by_hand(hand):
            return []  # a short dropout neither breaks nor extends anything
        if self._phase is _Phase.RECORDING:
            idx, stamp = self._last_good
            self._clear_run(_Phase.COOLDOWN)
            return [self._out("abort", stamp, idx, "lost_tracking")]
        if self._phase in (_Phase.IDLE, _Phase.ARMED):
            self._clear_run()
        return []

    def _hidden_by_hand(self, hand: np.ndarray | None) -> bool:
        """Only the object is unseen, and the hand is where it would hide it: at the object
        it has reached (armed) or holding it (recording); up to ``max_hidden_frames``."""
        cfg = self.config
        if hand is None or self._missing > cfg.max_hidden_frames:
            return False
        if self._phase is _Phase.RECORDING:
            return True
        return (self._phase is _Phase.ARMED and self._rest is not None
                and float(np.linalg.norm(hand - self._rest)) < cfg.release_distance_m)

    def _clear_run(self, phase: _Phase = _Phase.IDLE) -> None:
        self._phase = phase
        self._run_count = 0
        self._run_start = None
        self._run_objects = []
        self._rest = None

    def _looking(self, stamp: int, dist: float, obj: np.ndarray) -> list[SegmentOutput]:
        cfg = self.config
        if dist >= cfg.grasp_distance_m:
            self._clear_run()  # the run must be consecutive (missing frames aside)
            return []
        if self._run_start is None:
            self._run_start = (self._index, stamp)
        self._run_count += 1
        if self._phase is _Phase.IDLE:
            self._run_objects.append(obj)
            if self._run_count < cfg.grasp_frames:
                return []
            # Where the object rested while the hand closed in: the mean of the run
            # is steadier than any single noisy detection.
            self._rest = np.mean(self._run_objects, axis=0)
            self._phase = _Phase.ARMED
        assert self._rest is not None
        if float(np.linalg.norm(obj - self._rest)) <= cfg.moved_distance_m:
            return []
        idx, start = self._run_start
        self._clear_run(_Phase.RECORDING)
        self._start_stamp = start
        self._last_good = self._last_contact = (self._index, stamp)
        self._far_count = 0
        self._still_count = 0
        self._still_start = None
        self._rec_index = self._index
        self._credited = self._index - 1
        return [self._out("start", start, idx, "grasp")]

    def _lagged(self) -> tuple[int, int, np.ndarray] | None:
        """The newest sample at least still_lag_frames old not yet credited with a speed."""
        for j, stamp, p in reversed(self._history):
            if self._index - j >= self.config.still_lag_frames:
                return (j, stamp, p) if j > self._credited and j >= self._rec_index else None
        return None

    def _at_target(self, p: np.ndarray) -> bool:
        if self._target is None:
            return False
        t = self._target
        return (float(np.linalg.norm(p[:2] - t[:2])) < self.config.place_distance_m
                and p[2] - t[2] <= self.config.place_height_m)

    def _recording(self, stamp: int, dist: float, obj: np.ndarray) -> list[SegmentOutput]:
        cfg = self.config
        self._last_good = (self._index, stamp)
        if dist < cfg.grasp_distance_m:
            self._last_contact = (self._index, stamp)

        lagged = self._lagged()
        if lagged is not None:
            # Credit the speed over [j, now] to frame j: is the object at rest from j on?
            j, stamp_j, p_j = lagged
            self._credited = j
            speed = float(np.linalg.norm(obj - p_j)) / (self._index - j)
            at_target = self._at_target(p_j)
            if at_target and speed < cfg.still_speed_m_per_frame:
                if self._still_start is None:
                    self._still_start = (j, stamp_j)
                self._still_count += 1
            else:
                self._still_start = None
                self._still_count = 0
        if self._still_start is not None and self._still_count >= cfg.still_frames:
            return self._end(self._still_start, "placed")

        self._far_count = self._far_count + 1 if dist > cfg.release_distance_m else 0
        if self._far_count >= cfg.release_frames:
            if self._still_start is not None:
                # Let go with the object already resting on the target: that is a place.
                return self._end(self._still_start, "placed")
            return self._end(self._last_contact, "released")
        return []

    def _end(self, at: tuple[int, int], reason: str) -> list[SegmentOutput]:
        self._clear_run(_Phase.COOLDOWN)
        return [self._out("end", at[1], at[0], reason)]

    def _out(self, kind: SegmentKind, stamp: int, index: int, reason: str) -> SegmentOutput:
        start = stamp if kind == "start" else self._start_stamp
        return SegmentOutput(kind=kind, stamp_ns=stamp, index=index, detected_index=self._index,
                             reason=reason, start_stamp_ns=start, thresholds=dict(self._thresholds))


# ---------------------------------------------------------------------- batch


def _rows(a: np.ndarray | Sequence | None, t: int, name: str) -> np.ndarray | None:
    if a is None:
        return None
    arr = np.asarray(a, dtype=float)
    if arr.shape == (3,):  # a fixed target
        return np.broadcast_to(arr, (t, 3))
    if arr.shape != (t, 3):
        raise ValueError(f"{name} must have shape ({t}, 3), got {arr.shape}")
    return arr


def segment_series(
    stamps: Sequence[int] | np.ndarray,
    hands: np.ndarray,
    objects: np.ndarray,
    targets: np.ndarray | None = None,
    cfg: SegmenterConfig | None = None,
) -> list[SegmentOutput]:
    """Segment a whole recording: (T,) stamps, (T,3) hands and objects, (T,3) or (3,) targets.

    Rows with NaN are missing detections.
    """
    st = np.asarray(stamps).astype(np.int64)
    t = st.shape[0]
    h = _rows(hands, t, "hands")
    o = _rows(objects, t, "objects")
    g = _rows(targets, t, "targets")
    assert h is not None and o is not None
    seg = Segmenter(cfg)
    out: list[SegmentOutput] = []
    for i in range(t):
        out.extend(seg.update(int(st[i]), h[i], o[i], None if g is None else g[i]))
    return out


def to_segment_event_fields(out: SegmentOutput) -> dict[str, object]:
    """Keyword arguments for protocol.messages.SegmentEvent (add demo_id and arm)."""
    end = out.stamp_ns if out.kind != "start" else 0
    return {"event": out.kind, "reason": out.reason, "start_stamp_ns": out.start_stamp_ns,
            "end_stamp_ns": end, "thresholds": dict(out.thresholds)}
