"""How far a demonstrated carry kept the block above the obstacles it passed over.

Pure: positions in, a clearance out; no I/O, no clock. The sequencer node gives a
:class:`ClearanceMeter` the block positions it feeds the segmenter and the obstacles
perception reports, and asks it for each demonstration's least clearance when the
segmenter ends one (``SegmentEvent.obstacle_clearance_m``).

**An obstacle** is a detection labelled :data:`protocol.workcell.OBSTACLE`: a box of
:data:`protocol.workcell.OBSTACLE_SIZE` standing on the table (:data:`TABLE_Z`) at the
detection's x, y and yaw, as the executor's world model has it (its ``standing_box``).

**Over an obstacle** means the block's footprint overlaps the obstacle's. The block's
yaw is not known while it is carried (the hand hides most of it, and the pairing passes
positions only), so its footprint is taken as the disc it covers at any yaw: radius
:data:`BLOCK_FOOTPRINT_RADIUS`, half the 60 x 30 mm brick's width. A sample over the
obstacle is then surely over it. Why not the disc around the brick (its half diagonal,
34 mm, the reach the synthetic person keeps their clearance over: sim_bridge/human/teacher.py
``BLOCK_REACH``)? A held block's detection is pulled up to 11 mm sideways when the hand hides
part of it, and in the obstacle teach scene the block rests and is placed 45 mm from the
wall's side: with 34 mm, the block being lowered beside the wall onto its target counted as
over it, and 16 of 30 demonstrations (teach seeds 9100-9109) came out negative, down to
-126 mm; with 15 mm none did (least 38 mm). The price of the
smaller disc: where only a corner of a brick turned across the wall passes over it, the
crossing's edge is not counted, and the clearance found may be larger than the least one.
For the brick as the person carries it (long side along the wall, 15 mm either side of its
centre across it) the disc is its true reach across the wall.

**The clearance** of one sample over one obstacle is the block's underside (centre z minus
:data:`BLOCK_HALF_HEIGHT`) minus the obstacle's top; a demonstration's is the least over
the samples in which the block was over an obstacle. A negative one (the block surely over
an obstacle and below its top: a touch, or a detection that far off) is reported as
measured, never clamped.

**Only what was seen.** While carried the block is often hidden by the hand: the samples
are the positions the segmenter was given (detections, and interpolations between two
consecutive detections that both saw the block), never an extrapolation over a gap. A
crossing made while the block was hidden is not measured: the least clearance may then be
larger than the true one, and a demonstration whose block was never seen over an obstacle
has no clearance (None; :class:`DemoClearance` says which case it was).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from protocol.messages import ObjectDetection
from protocol.workcell import OBSTACLE, OBSTACLE_SIZE, TABLE_Z

BLOCK_HALF_HEIGHT = 0.0125  # m: the MEGA brick body's (studs not counted), centre to underside
BLOCK_FOOTPRINT_RADIUS = 0.015  # m: half the 60 x 30 mm brick's width (the disc it covers at any yaw)
# Block samples kept (30 Hz frames): a demonstration and the idle time before it fit well
# within 5 minutes; older samples fall out first.
KEPT_SAMPLES = 30 * 300


@dataclass(frozen=True)
class StandingBox:
    """An obstacle: a box of ``size`` (length along ``yaw``, width, height; m) standing on
    ``floor_z`` with its centre at ``xy`` (base frame)."""

    xy: tuple[float, float]
    yaw: float
    size: tuple[float, float, float] = OBSTACLE_SIZE
    floor_z: float = TABLE_Z

    def __post_init__(self) -> None:
        if len(self.xy) != 2 or not all(math.isfinite(v) for v in (*self.xy, self.yaw,
                                                                      self.floor_z)):
            raise ValueError(f"StandingBox needs a finite xy, yaw and floor_z, got "
                             f"{self.xy!r}, {self.yaw!r}, {self.floor_z!r}")
        if len(self.size) != 3 or not all(math.isfinite(v) and v > 0 for v in self.size):
            raise ValueError(f"StandingBox.size must be three positive lengths, got {self.size!r}")

    @property
    def top(self) -> float:
        """Height of its top face (base z, m)."""
        return self.floor_z + self.size[2]

    def footprint_distance(self, xy: np.ndarray) -> np.ndarray:
        """x-y distance (m) of points (..., 2) to its footprint rectangle; 0 inside it."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = np.asarray(xy, dtype=float)[..., :2] - np.asarray(self.xy)
        along = np.abs(c * d[..., 0] + s * d[..., 1]) - self.size[0] / 2
        across = np.abs(-s * d[..., 0] + c * d[..., 1]) - self.size[1] / 2
        return np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0))


def obstacle_boxes(detections: Iterable[ObjectDetection], label: str = OBSTACLE
                   ) -> list[StandingBox]:
    """The detections labelled ``label`` as the boxes they stand for."""
    return [StandingBox((float(d.position[0]), float(d.position[1])), float(d.yaw))
            for d in detections if d.label == label]


def clearances(blocks: np.ndarray, obstacles: Sequence[StandingBox],
               radius: float = BLOCK_FOOTPRINT_RADIUS,
               half_height: float = BLOCK_HALF_HEIGHT) -> np.ndarray:
    """Per block centre (N, 3): its underside above the top of the obstacles its footprint
    (a disc of ``radius``) overlaps, the least over them (m); NaN where it is over none."""
    p = np.asarray(blocks, dtype=float).reshape(-1, 3)
    out = np.full(p.shape[0], np.nan)
    for box in obstacles:
        over = box.footprint_distance(p[:, :2]) <= radius
        gap = p[:, 2] - half_height - box.top
        out = np.where(over, np.fmin(out, gap), out)  # fmin: NaN (not over yet) loses
    return out


def least_clearance(blocks: np.ndarray, obstacles: Sequence[StandingBox],
                    radius: float = BLOCK_FOOTPRINT_RADIUS,
                    half_height: float = BLOCK_HALF_HEIGHT) -> float | None:
    """The least clearance (m) of block centres (N, 3) over ``obstacles`` (see
    :func:`clearances`); None when no sample was over one."""
    c = clearances(blocks, obstacles, radius, half_height)
    return float(np.nanmin(c)) if np.isfinite(c).any() else None


@dataclass(frozen=True)
class DemoClearance:
    """One demonstration's least clearance and what it rests on."""

    clearance_m: float | None  # None: no sample was over an obstacle
    samples: int  # block positions in the demonstration
    samples_over: int  # of those, over an obstacle
    obstacles_seen: bool  # an obstacle had been seen by then

    @property
    def why_none(self) -> str:
        """Why there is no clearance ("" when there is one)."""
        if self.clearance_m is not None:
            return ""
        if not self.obstacles_seen:
            return "no obstacle seen"
        if not self.samples:
            return "block never seen during the demonstration"
        return "block never seen over an obstacle"


class ClearanceMeter:
    """Block positions, each measured against the obstacles as last seen when it arrives;
    a demonstration's least clearance from the samples between its start and end stamps.

    The obstacles are taken while no demonstration is under way: the carrying arm hides
    part of a wall seen end-on and shifts its detection along its length (by up to 38 mm in
    the obstacle teach scene), and obstacles do not move while a person carries a block.
    During a demonstration they are taken only if none was seen before. A detection that
    shows none keeps the last ones seen (a hand may hide one)."""

    def __init__(self, radius: float = BLOCK_FOOTPRINT_RADIUS,
                 half_height: float = BLOCK_HALF_HEIGHT) -> None:
        if not (math.isfinite(radius) and radius >= 0 and math.isfinite(half_height)
                and half_height >= 0):
            raise ValueError(f"radius and half_height must be finite and >= 0, got "
                             f"{radius!r}, {half_height!r}")
        self.radius, self.half_height = radius, half_height
        self.reset()

    def reset(self) -> None:
        """Forget every sample and obstacle (a new teach session)."""
        self.obstacles: list[StandingBox] = []
        self._seen_obstacles = False
        self._samples: deque[tuple[int, float]] = deque(maxlen=KEPT_SAMPLES)  # (stamp, clearance or NaN)

    def obstacles_seen(self, boxes: Sequence[StandingBox], during_demo: bool = False) -> None:
        """A detection's obstacles (``during_demo``: seen while a block is carried); an empty
        list keeps the last ones seen."""
        if boxes and not (during_demo and self._seen_obstacles):
            self.obstacles = list(boxes)
            self._seen_obstacles = True

    def block_seen(self, stamp_ns: int, position: Sequence[float] | np.ndarray) -> None:
        """The block at ``stamp_ns``, measured against the obstacles as last seen."""
        c = clearances(np.asarray(position, dtype=float), self.obstacles, self.radius,
                       self.half_height)
        self._samples.append((int(stamp_ns), float(c[0])))

    def demo(self, start_ns: int, end_ns: int) -> DemoClearance:
        """The least clearance of the samples stamped in [start_ns, end_ns]; samples up to
        ``end_ns`` are dropped afterwards (a demonstration is asked for once)."""
        inside = [c for t, c in self._samples if start_ns <= t <= end_ns]
        over = [c for c in inside if not math.isnan(c)]
        while self._samples and self._samples[0][0] <= end_ns:
            self._samples.popleft()
        return DemoClearance(min(over) if over else None, len(inside), len(over),
                             self._seen_obstacles)
