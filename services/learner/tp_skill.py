"""The carry as a task-parameterised skill (pure: arrays in, arrays out; the fit and the
reproduction are :mod:`services.learner.tpgmm`).

* **Hand path of a demonstration.** The demonstrations carry S0, S1, E0, E1 (the mapper
  drives those; the wrist is held fixed while teaching, and the executor does not replay it:
  it solves the wrist so the gripper points down). So the hand path learned here is the one
  the robot would carry: the hand with the gripper pointing down, from forward kinematics of
  the demonstrated S0-E1. Pointing down fixes the hand's orientation, and in Baxter's wrist
  the W1 -> W2 offset and the W2 -> hand offset both lie along the hand z axis, so the hand
  is the W1 origin plus :data:`W1_TO_HAND` straight down. The W1 origin depends on S0-E1 and,
  by the 1 cm W0 -> W1 offset, on W0, which pointing down fixes up to half a turn (W1's axis
  must be horizontal): the solution nearer the executor's neutral-down W0 is taken
  (:data:`NEUTRAL_DOWN_WRIST`, ``services.executor.ik.NEUTRAL_DOWN_RIGHT[4:]``; a test checks
  they agree, and that this hand is the wrist-down IK's). Demonstrated wrist joints, if any,
  are not used: the robot would not use them either.
* **Frames.** Each demonstration's time is normalised to a phase in [0, 1]; its task frames
  are "grasp" at the hand's first position and "place" at its last, both turned about z by
  the direction of the displacement from the first to the last in the xy plane, so the
  skill generalises over the direction of the carry as well as its end points.
* **Range.** The spread of the grasp -> place displacement over the demonstrations
  (horizontal distance, direction, height change): :class:`protocol.messages.SkillRange`,
  shipped with the trajectory so the executor can tell a layout the demonstrations did not
  cover.
* **Requests.** A reproduce query names the new layout in its selector parameters:
  ``grasp=x,y,z;place=x,y,z`` (hand positions, m, base frame) and optionally ``yaw=rad``
  (the frames' direction; default: from grasp to place). :func:`parse_layout` refuses
  anything else with a message naming what was wrong.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocol.arrays import NDArray
from protocol.baxter import HAND_FRAME, JOINT_FRAMES
from protocol.kinematics import fk_all
from protocol.messages import HAND_PATH_NAMES, SkillRange, Trajectory
from services.learner.gmm import ModelError
from services.learner.tpgmm import FRAME_NAMES, TPGMM, Frame, TPDemo

ARM_JOINTS = ("s0", "s1", "e0", "e1")  # what a demonstration must carry for its hand path
W0_INDEX = 4  # fk_all's poses: S0..W2 then the hand
# W1 origin -> hand along the hand z axis: the W2 joint offset (along W1's x, which is W2's
# z) plus the hand frame's offset (along W2's z).
W1_TO_HAND = JOINT_FRAMES[6].xyz[0] + HAND_FRAME.xyz[2]
# The executor's neutral-down wrist (services/executor/ik.py NEUTRAL_DOWN_RIGHT[4:]); the
# left arm's is the mirror image (W0 and W2 change sign).
NEUTRAL_DOWN_WRIST = {"right": (-1.08071, 1.06472, 0.369), "left": (1.08071, 1.06472, -0.369)}
# A grasp -> place displacement shorter than this in xy has no direction to turn frames by.
MIN_DIRECTION_M = 0.005
LAYOUT_PARAMS = ("grasp", "place", "yaw")


def hand_path(arm: str, joint_names: Sequence[str], positions: np.ndarray) -> np.ndarray:
    """Hand positions (N, 3), base frame, with the gripper pointing down, for demonstrated
    joints ``positions`` (N, n) named ``joint_names`` (full names, ``right_s0`` ..), which
    must include S0, S1, E0, E1 of ``arm`` (see the module docstring)."""
    names = list(joint_names)
    wanted = [f"{arm}_{j}" for j in ARM_JOINTS]
    missing = [j for j in wanted if j not in names]
    if missing:
        raise ValueError(f"hand path needs joints {wanted}; missing {missing}")
    q = np.asarray(positions, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(names):
        raise ValueError(f"positions must be (N, {len(names)}), got {q.shape}")
    q7 = np.zeros((q.shape[0], 7))
    q7[:, :4] = q[:, [names.index(j) for j in wanted]]
    w0 = fk_all(arm, q7)[:, W0_INDEX]  # the W0 frame at W0 = 0: its axes x0, y0, z0
    x0, y0, z0, origin = w0[:, :3, 0], w0[:, :3, 1], w0[:, :3, 2], w0[:, :3, 3]
    # W1 turns about W0's y axis (after W0); the gripper can point down only if that axis
    # is horizontal: z . (cos w0 y0 - sin w0 x0) = 0. Of the two solutions, half a turn
    # apart, the one nearer the executor's neutral W0.
    angle = np.arctan2(y0[:, 2], x0[:, 2])
    neutral = NEUTRAL_DOWN_WRIST[arm][0]
    flip = np.abs((angle - neutral + math.pi) % (2 * math.pi) - math.pi) > math.pi / 2
    angle = angle + np.where(flip, math.pi, 0.0)
    off_x, _, off_z = JOINT_FRAMES[W0_INDEX + 1].xyz  # W0 -> W1, in the turned W0 frame
    w1 = (origin + off_x * (np.cos(angle)[:, None] * x0 + np.sin(angle)[:, None] * y0)
          + off_z * z0)
    return w1 - np.array([0.0, 0.0, W1_TO_HAND])


def direction(start: np.ndarray, end: np.ndarray, what: str) -> float:
    """Angle (rad) of ``end - start`` in the xy plane; ValueError naming ``what`` when the
    two are too close in xy for a direction."""
    d = np.asarray(end, dtype=float)[:2] - np.asarray(start, dtype=float)[:2]
    length = float(np.hypot(*d))
    if length < MIN_DIRECTION_M:
        raise ValueError(f"{what}: grasp and place are {length * 1e3:.1f} mm apart in xy "
                         f"(< {MIN_DIRECTION_M * 1e3:.0f} mm): no direction for the frames")
    return math.atan2(float(d[1]), float(d[0]))


def layout_frames(grasp: np.ndarray, place: np.ndarray, yaw: float) -> tuple[Frame, Frame]:
    """The grasp and place frames of a layout, both turned by ``yaw`` about z."""
    return Frame.planar(grasp, yaw), Frame.planar(place, yaw)


def tp_demo(name: str, phase: np.ndarray, hand: np.ndarray) -> TPDemo:
    """One demonstration as a :class:`TPDemo`: phase (N,) in [0, 1], hand path (N, 3), its
    frames at the first and last hand positions, turned by the direction between them."""
    yaw = direction(hand[0], hand[-1], name)
    return TPDemo(name, np.asarray(phase, dtype=float), np.asarray(hand, dtype=float),
                  layout_frames(hand[0], hand[-1], yaw))


def _unwrapped(angles: np.ndarray) -> np.ndarray:
    """Angles unwrapped around their circular mean (each within pi of it)."""
    centre = math.atan2(float(np.sin(angles).mean()), float(np.cos(angles).mean()))
    return centre + (angles - centre + math.pi) % (2 * math.pi) - math.pi


def demo_range(starts: np.ndarray, ends: np.ndarray) -> SkillRange:
    """The spread of the grasp -> place displacement over demonstrations whose hand paths
    start at ``starts`` (M, 3) and end at ``ends`` (M, 3)."""
    d = np.asarray(ends, dtype=float) - np.asarray(starts, dtype=float)
    if d.ndim != 2 or d.shape[1] != 3 or len(d) == 0:
        raise ValueError(f"starts and ends must be (M, 3) with M >= 1, got {d.shape}")
    dist = np.hypot(d[:, 0], d[:, 1])
    angle = _unwrapped(np.arctan2(d[:, 1], d[:, 0]))
    return SkillRange(n_demos=len(d), distance_min_m=float(dist.min()),
                      distance_max_m=float(dist.max()), direction_min_rad=float(angle.min()),
                      direction_max_rad=float(angle.max()), height_min_m=float(d[:, 2].min()),
                      height_max_m=float(d[:, 2].max()))


_RANGE_FIELDS = ("distance_min_m", "distance_max_m", "direction_min_rad", "direction_max_rad",
                 "height_min_m", "height_max_m")


def range_lineage(r: SkillRange) -> dict[str, str]:
    """A range as model lineage entries (``range.distance_min_m`` ..), so a stored model
    ships it again after a restart."""
    out = {f"range.{f}": repr(getattr(r, f)) for f in _RANGE_FIELDS}
    out["range.n_demos"] = str(r.n_demos)
    return out


def demo_clearance(clearances: list[float | None]) -> float | None:
    """The least clearance (m) the demonstrations kept over an obstacle (each demo's from
    its segment; None for one that passed over none), floored at 0 (a demo that dipped
    below a top still asks for no less than touching); None when none passed over one."""
    known = [c for c in clearances if c is not None and math.isfinite(c)]
    return max(0.0, min(known)) if known else None


def clearance_lineage(clearance: float | None, n_over: int) -> dict[str, str]:
    """A demonstrated clearance as model lineage entries (none when it is None)."""
    if clearance is None:
        return {}
    return {"demo_clearance_m": repr(clearance), "demo_clearance_n": str(n_over)}


def clearance_from_lineage(lineage: dict[str, str]) -> float | None:
    """The clearance stored by :func:`clearance_lineage`, or None."""
    try:
        return float(lineage["demo_clearance_m"])
    except (KeyError, ValueError):
        return None


def range_from_lineage(lineage: dict[str, str]) -> SkillRange | None:
    """The range stored by :func:`range_lineage`, or None (a model from before ranges)."""
    try:
        return SkillRange(n_demos=int(lineage["range.n_demos"]),
                          **{f: float(lineage[f"range.{f}"]) for f in _RANGE_FIELDS})
    except (KeyError, ValueError):
        return None


@dataclass(frozen=True)
class Layout:
    """A reproduce request: grasp and place hand positions (m, base frame), frame yaw (rad)."""

    grasp: np.ndarray
    place: np.ndarray
    yaw: float

    def as_dict(self) -> dict[str, float]:
        out = {f"grasp_{a}": float(v) for a, v in zip("xyz", self.grasp, strict=True)}
        out.update({f"place_{a}": float(v) for a, v in zip("xyz", self.place, strict=True)})
        out["yaw"] = self.yaw
        return out


def _point(value: str, name: str) -> np.ndarray:
    parts = value.split(",")
    try:
        p = np.array([float(v) for v in parts])
    except ValueError:
        p = np.empty(0)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"{name} must be three finite numbers x,y,z (m), got {value!r}")
    return p


def parse_layout(parameters: str) -> Layout:
    """The layout of a reproduce query's selector parameters (``grasp=x,y,z;place=x,y,z``,
    optionally ``;yaw=rad``); ValueError naming what is missing, unknown or malformed."""
    values: dict[str, str] = {}
    for item in filter(None, (i.strip() for i in parameters.split(";"))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"parameter {item!r} has no value (use name=value)")
        if key not in LAYOUT_PARAMS:
            raise ValueError(f"unknown parameter {key!r} (use {', '.join(LAYOUT_PARAMS)})")
        if key in values:
            raise ValueError(f"parameter {key!r} given twice")
        values[key] = value.strip()
    missing = [k for k in ("grasp", "place") if k not in values]
    if missing:
        raise ValueError(f"missing {' and '.join(missing)} (grasp=x,y,z;place=x,y,z)")
    grasp, place = _point(values["grasp"], "grasp"), _point(values["place"], "place")
    if "yaw" in values:
        try:
            yaw = float(values["yaw"])
        except ValueError:
            yaw = math.nan
        if not math.isfinite(yaw):
            raise ValueError(f"yaw must be a finite angle (rad), got {values['yaw']!r}")
    else:
        yaw = direction(grasp, place, "layout")
    return Layout(grasp, place, yaw)


def reproduce(model: TPGMM, layout: Layout, skill: str, arm: str, duration_s: float,
              n_points: int, skill_range: SkillRange | None = None) -> Trajectory:
    """The TP skill's hand path for ``layout``: ``n_points`` phases over ``duration_s``
    seconds, mean (T, 3) and covariance (T, 3, 3) by TP-GMR (:meth:`TPGMM.reproduce`)."""
    if tuple(model.frame_names) != FRAME_NAMES:
        raise ModelError("tp skill", f"frames {list(model.frame_names)} are not "
                                     f"{list(FRAME_NAMES)}")
    u = np.linspace(0.0, 1.0, n_points)
    mean, cov = model.reproduce(layout_frames(layout.grasp, layout.place, layout.yaw), u)
    return Trajectory(skill=skill, arm=arm, joint_names=list(HAND_PATH_NAMES),
                      times=NDArray.of(u * duration_s, "<f8"), means=NDArray.of(mean, "<f8"),
                      covariances=NDArray.of(cov, "<f8"), demo_range=skill_range)


__all__ = [
    "Layout", "W1_TO_HAND", "clearance_from_lineage", "clearance_lineage", "demo_clearance",
    "demo_range", "direction", "hand_path",
    "layout_frames", "parse_layout", "range_from_lineage", "range_lineage", "reproduce",
    "tp_demo",
]
