"""The carry from a task-parameterised skill, and whether a layout is one the demonstrations
covered (pure: arrays in, arrays out; the query to the learner happens in the action,
services/executor/place.py).

- :func:`layout_parameters`: the reproduce query's selector parameters for a layout
  (``grasp=x,y,z;place=x,y,z;yaw=rad``, hand positions in the base frame; parsed by
  ``services.learner.tp_skill.parse_layout``);
- :func:`reply_path`: the hand path of the learner's :class:`SkillReproduction`, checked;
- :func:`tp_plan`: that hand path moved to start at the hand after the lift and end at the
  hand goal above B (the min-jerk blend of :func:`motions.retarget`, in Cartesian space),
  every sample solved by IK with the gripper pointing down (seeded by the previous one, the
  yaw turning from the grasp yaw to the place yaw with the same phase), and timed within the
  executor's joint speed limits, as :func:`motions.transport_plan` times the joint skill;
- :func:`check_range`: the layout's grasp -> place displacement against the spread the
  demonstrations covered (:class:`protocol.messages.SkillRange`), with a margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocol import kinematics
from protocol.messages import HAND_PATH_NAMES, SkillRange, SkillReproduction
from services.executor import ik, motions

N_JOINTS = 7


def layout_parameters(grasp: np.ndarray, place: np.ndarray, yaw: float) -> str:
    """Selector parameters of a reproduce query: hand positions (m) at the grasp and at the
    place, and the frames' yaw (rad), to 0.1 mm and 1e-6 rad."""
    def point(p: np.ndarray) -> str:
        return ",".join(f"{float(v):.4f}" for v in p)

    return f"grasp={point(grasp)};place={point(place)};yaw={yaw:.6f}"


def reply_path(reply: SkillReproduction | None,
               arm: str) -> tuple[np.ndarray, np.ndarray] | str:
    """Times (T,) s and hand points (T, 3) of a reproduce reply, or why it cannot be used."""
    if reply is None:
        return "no reply"
    if not reply.ok or reply.path is None:
        return f"learner refused: {reply.reason}"
    path = reply.path
    if tuple(path.joint_names) != HAND_PATH_NAMES:
        return f"reply is not a hand path (names {path.joint_names})"
    if path.arm != arm:
        return f"hand path is for the {path.arm} arm, not the {arm}"
    times = path.times.numpy().astype(float)
    if len(times) < 2 or np.any(np.diff(times) <= 0):
        return "hand path times must be at least two and strictly increasing"
    return times, path.means.numpy().astype(float)


def tp_plan(arm: str, times: np.ndarray, points: np.ndarray, q_start: np.ndarray,
            q_goal: np.ndarray, yaw: float, *, speed_fraction: float = 1.0,
            max_slowdown: float = 4.0, config: ik.IKConfig = motions.LINE_IK) -> motions.Plan:
    """The carry along a TP skill's hand path ``points`` (T, 3) at ``times`` (T,) s.

    The path is bent (min-jerk blend, shape kept) to start at the hand of ``q_start`` (the
    arm after the lift) and end at the hand of ``q_goal`` (the IK solution above B); each
    point is solved with the gripper down, its yaw turning from the yaw at ``q_start`` to
    ``yaw`` the short way round, seeded by the previous solution (the first by ``q_start``,
    so the arm stays on its branch). Refused, with the point and the IK's reason, when a
    point is unreachable; and when keeping within ``speed_fraction`` of Baxter's joint speed
    limits would need more than ``max_slowdown`` times the demonstrated duration (an IK branch
    switch or a singularity); a smaller slowdown stretches the times and says so in
    ``reason``."""
    times = np.asarray(times, dtype=float)
    points = np.asarray(points, dtype=float)
    qa = np.asarray(q_start, dtype=float)
    qb = np.asarray(q_goal, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 2:
        return motions.Plan.refused("invalid: hand path must be (T, 3) with T >= 2")
    if times.shape != (points.shape[0],) or np.any(np.diff(times) <= 0):
        return motions.Plan.refused("invalid: times must be (T,) and strictly increasing")
    if qa.shape != (N_JOINTS,) or qb.shape != (N_JOINTS,):
        return motions.Plan.refused("invalid: q_start and q_goal must be (7,)")
    if not (np.isfinite(points).all() and np.isfinite(times).all() and np.isfinite(qa).all()
            and np.isfinite(qb).all() and math.isfinite(yaw)):
        return motions.Plan.refused("invalid: non-finite input")
    start, goal = kinematics.fk_hand(arm, np.stack([qa, qb]))
    path = motions.retarget(points, start[:3, 3], goal[:3, 3], blend="min_jerk", times=times)
    t = times - times[0]
    s = motions.min_jerk_s(t / t[-1])
    yaw0 = kinematics.hand_yaw(start[:3, :3])
    yaws = yaw0 + s * ik.wrap_angle(yaw - yaw0)
    q, failed = motions.solve_down_path(arm, path, yaws, qa, qa, config)
    if failed is not None:
        k, why = failed
        return motions.Plan.refused(
            f"unreachable: hand path point {k}/{len(t) - 1} (t={t[k]:.2f} s) at "
            f"{np.round(path[k], 3).tolist()}: {why}")
    assert q is not None
    return motions.paced(arm, t, q, speed_fraction, max_slowdown, "hand path",
                         " (an IK branch switch or a singularity on the way)")


# --------------------------------------------------------------------------- range


@dataclass(frozen=True)
class RangeCheck:
    """A layout against the demonstrated range: ``inside`` (within the margins), each
    dimension outside with its numbers (``reasons``), and the figures for the result."""

    inside: bool
    reasons: tuple[str, ...] = ()
    figures: dict[str, float] = field(default_factory=dict)

    @property
    def reason(self) -> str:
        return "; ".join(self.reasons)


def check_range(demo_range: SkillRange, grasp: np.ndarray, place: np.ndarray,
                margin_m: float, margin_rad: float) -> RangeCheck:
    """Is the grasp -> place displacement (hand positions, base frame) within what the
    demonstrations covered: horizontal distance and height change within their spread
    widened by ``margin_m`` on both sides, direction within theirs widened by
    ``margin_rad``? The figures are the layout's distance (m), direction (deg), height
    change (m) and ``out_of_range`` (1.0 or 0.0)."""
    d = np.asarray(place, dtype=float) - np.asarray(grasp, dtype=float)
    distance = float(np.hypot(d[0], d[1]))
    height = float(d[2])
    r = demo_range
    # The direction unwrapped next to the middle of the demonstrated spread.
    mid = 0.5 * (r.direction_min_rad + r.direction_max_rad)
    angle = mid + ik.wrap_angle(math.atan2(float(d[1]), float(d[0])) - mid)
    reasons = []
    for name, value, low, high, margin, unit, scale in (
            ("distance", distance, r.distance_min_m, r.distance_max_m, margin_m, "m", 1.0),
            ("direction", angle, r.direction_min_rad, r.direction_max_rad, margin_rad, "deg",
             math.degrees(1.0)),
            ("height change", height, r.height_min_m, r.height_max_m, margin_m, "m", 1.0)):
        if not low - margin <= value <= high + margin:
            reasons.append(f"{name} {value * scale:.3g} {unit} outside the demonstrated "
                           f"{low * scale:.3g}..{high * scale:.3g} {unit} "
                           f"(margin {margin * scale:.3g} {unit}, {r.n_demos} demos)")
    figures = {"layout_distance_m": round(distance, 4),
               "layout_direction_deg": round(math.degrees(angle), 2),
               "layout_height_m": round(height, 4),
               "out_of_range": float(bool(reasons))}
    return RangeCheck(not reasons, tuple(reasons), figures)


__all__ = ["RangeCheck", "check_range", "layout_parameters", "reply_path", "tp_plan"]
