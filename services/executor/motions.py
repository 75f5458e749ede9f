"""Motion generators for reproduction (pure: arrays in, arrays out; thesis §5.2.3, Algorithm 1).

- :func:`min_jerk`: joint-space point-to-point move with zero end velocity and acceleration;
- :func:`cartesian_line`: straight hand line, gripper down, joint waypoints by IK (approach
  from 38 cm above the table, descend, lift, retreat), refused if any point is unreachable;
- :func:`retarget`: a learned joint trajectory bent smoothly onto new end points;
- :func:`transport_plan`: learned S0, S1, E0, E1 drive the carry, the wrist keeps the gripper
  pointing down (:func:`services.executor.ik.solve_wrist_down` at every step);
- :func:`mean_detection`: one block estimate from several frames' detections;
- :func:`align_correction`: the last-centimetre correction from the perceived A-B offset.

The guarded press and its search are in :mod:`services.executor.press`.

Plans are returned as :class:`Plan` (``ok``/``reason`` plus time-stamped waypoints) rather
than raised errors, so the executor can report a refusal as a task fault with its cause.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from protocol import kinematics
from protocol.baxter import LOWER, MAX_SPEED, UPPER
from services.executor import ik

N_JOINTS = 7
# Thesis §3.3.2: the gripper starts 38 cm above the workbench and approaches from there.
APPROACH_HEIGHT = 0.38  # m above the table surface
ARM4 = slice(0, 4)  # S0, S1, E0, E1: the joints a learned transport trajectory drives
WRIST = slice(4, 7)  # W0, W1, W2: solved to keep the gripper pointing down


@dataclass(frozen=True)
class Plan:
    """Time-stamped joint waypoints, or a refusal (``ok`` False, ``reason`` says why)."""

    ok: bool
    reason: str
    times: np.ndarray  # (N,) s from the start of the motion; empty when refused
    q: np.ndarray  # (N, 7) joint waypoints; empty when refused
    points: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))  # (N, 3) hand path

    @staticmethod
    def refused(reason: str) -> Plan:
        return Plan(False, reason, np.empty(0), np.empty((0, N_JOINTS)))


# --------------------------------------------------------------------------- min-jerk


def min_jerk_s(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk phase s = 10 t^3 - 15 t^4 + 6 t^5 for t in [0, 1] (clipped outside)."""
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def _sample_times(duration: float, dt: float) -> np.ndarray:
    """Uniform times from 0 to ``duration`` inclusive, spacing <= ``dt``."""
    n = int(math.ceil(duration / dt - 1e-9)) + 1
    return np.linspace(0.0, duration, max(n, 2))


def min_jerk(q0: np.ndarray, q1: np.ndarray, duration: float,
             dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Times (N,) and joint waypoints (N, n) of a minimum-jerk move from ``q0`` to ``q1``.

    Starts and ends at rest (zero velocity and acceleration); the peak speed is
    1.875 * |q1 - q0| / duration, reached half-way."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    if q0.shape != q1.shape or q0.ndim != 1:
        raise ValueError("q0 and q1 must be vectors of the same length")
    if not (np.isfinite(q0).all() and np.isfinite(q1).all()):
        raise ValueError("q0 and q1 must be finite")
    if not (math.isfinite(duration) and duration > 0 and math.isfinite(dt) and dt > 0):
        raise ValueError("duration and dt must be finite and > 0")
    times = _sample_times(duration, dt)
    s = min_jerk_s(times / duration)
    q = q0 + s[:, None] * (q1 - q0)
    q[-1] = q1  # exact end point, no rounding residue
    return times, q


def min_jerk_duration(q0: np.ndarray, q1: np.ndarray, speed_fraction: float = 0.5,
                      max_speed: np.ndarray = MAX_SPEED) -> float:
    """Shortest min-jerk duration keeping every joint under ``speed_fraction`` of its limit."""
    dq = np.abs(np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float))
    return float(max(np.max(1.875 * dq / (speed_fraction * max_speed)), 1e-3))


# --------------------------------------------------------------------------- Cartesian line

# IK settings for path points: no random restarts (a restart may land on another arm branch
# and the waypoints would jump); the previous waypoint is the seed and the rest posture.
LINE_IK = ik.IKConfig(restarts=0)


def speed_factor(times: np.ndarray, q: np.ndarray, max_speed: np.ndarray) -> float:
    """How much slower than planned the path must run to respect ``max_speed`` (>= 0)."""
    if len(times) < 2:
        return 0.0
    vel = np.abs(np.diff(q, axis=0)) / np.diff(times)[:, None]
    return float(np.max(vel / max_speed))


def paced(arm: str, t: np.ndarray, q: np.ndarray, speed_fraction: float,
          max_slowdown: float, what: str, cause: str = "") -> Plan:
    """Joints ``q`` (T, 7) at times ``t`` (T,), from 0, as a plan within ``speed_fraction`` of
    the joint speed limits: stretched in time when too fast (said in ``reason``), refused
    when that would need more than ``max_slowdown`` times the duration ("refused: ``what``
    needs joint speeds ...x the allowed ones", then ``cause``)."""
    factor = speed_factor(t, q, speed_fraction * MAX_SPEED)
    if factor > max_slowdown:
        return Plan.refused(f"refused: {what} needs joint speeds {factor:.1f}x the allowed "
                            f"ones{cause}")
    reason = ""
    if factor > 1.0:
        t = t * factor
        reason = f"slowed {factor:.2f}x to respect joint speed limits"
    return Plan(True, reason, t, q, kinematics.fk_hand(arm, q)[:, :3, 3])


def solve_down_path(arm: str, points: np.ndarray, yaws: np.ndarray, seed: np.ndarray,
                    q_rest: np.ndarray, config: ik.IKConfig = LINE_IK
                    ) -> tuple[np.ndarray, None] | tuple[None, tuple[int, str]]:
    """Joints (T, 7) putting the hand at each of ``points`` (T, 3) with the gripper down at
    ``yaws`` (T,), each solve seeded by the previous one (the first by ``seed``) so the arm
    stays on one branch; a point that fails is tried once more with ``q_rest`` as the rest
    posture and the IK's restarts. ``(q, None)``, or ``(None, (index, the IK's reason))`` for
    the first point that stays unreachable."""
    q = np.empty((len(points), N_JOINTS))
    prev = seed
    for k, (p, y) in enumerate(zip(points, yaws, strict=True)):
        r = ik.solve_down(arm, p, float(y), prev, q_rest=prev, config=config)
        if not r.ok:
            r = ik.solve_down(arm, p, float(y), prev, q_rest=q_rest)
        if not r.ok:
            return None, (k, r.reason)
        q[k] = prev = r.q
    return q, None


def cartesian_line(arm: str, q_start: np.ndarray, p_from: np.ndarray, p_to: np.ndarray,
                   yaw: float, speed: float, dt: float, *, speed_fraction: float = 0.8,
                   max_slowdown: float = 4.0, config: ik.IKConfig = LINE_IK) -> Plan:
    """Joint waypoints moving the hand on a straight line ``p_from`` -> ``p_to`` with the
    gripper pointing down at ``yaw``.

    The hand follows a minimum-jerk time law whose peak Cartesian speed is ``speed`` (m/s), so
    the motion starts and ends at rest. Each waypoint is solved by IK seeded from the previous
    one (the first from ``q_start``; if the arm is not at ``p_from`` the caller moves it to
    ``plan.q[0]`` first). If the joints would exceed ``speed_fraction`` of Baxter's speed
    limits, the whole line is slowed uniformly (up to ``max_slowdown`` times: more means a
    singularity or a branch switch, refused). Any unreachable point refuses the whole line."""
    q_start = np.asarray(q_start, dtype=float)
    p_from = np.asarray(p_from, dtype=float)
    p_to = np.asarray(p_to, dtype=float)
    if q_start.shape != (N_JOINTS,) or p_from.shape != (3,) or p_to.shape != (3,):
        return Plan.refused("invalid: q_start must be (7,), p_from and p_to (3,)")
    if not (np.isfinite(q_start).all() and np.isfinite(p_from).all()
            and np.isfinite(p_to).all() and math.isfinite(yaw)):
        return Plan.refused("invalid: non-finite input")
    if not (math.isfinite(speed) and speed > 0 and math.isfinite(dt) and dt > 0):
        return Plan.refused("invalid: speed and dt must be > 0")
    length = float(np.linalg.norm(p_to - p_from))
    duration = max(1.875 * length / speed, dt)
    limit = speed_fraction * MAX_SPEED
    for _ in range(3):  # plan, and re-plan slower if the joints would be too fast
        times = _sample_times(duration, dt)
        s = min_jerk_s(times / duration)
        points = p_from + s[:, None] * (p_to - p_from)
        q, failed = solve_down_path(arm, points, np.full(len(points), yaw),
                                    np.clip(q_start, LOWER, UPPER), q_start, config)
        if failed is not None:
            k, why = failed
            return Plan.refused(f"unreachable: line point {k}/{len(points) - 1} at "
                                f"{np.round(points[k], 3).tolist()}: {why}")
        assert q is not None
        factor = speed_factor(times, q, limit)
        if factor <= 1.0 + 1e-9:
            return Plan(True, "", times, q, points)
        if factor * duration / max(1.875 * length / speed, dt) > max_slowdown:
            break
        duration *= factor * 1.02
    return Plan.refused(f"refused: line needs joint speeds {factor:.1f}x the allowed ones "
                        "(singularity or IK branch switch on the way)")


# --------------------------------------------------------------------------- retargeting


def _phase(n: int, times: np.ndarray | None, blend: str) -> np.ndarray:
    if times is None:
        tau = np.linspace(0.0, 1.0, n)
    else:
        times = np.asarray(times, dtype=float)
        if times.shape != (n,) or not np.isfinite(times).all() or np.any(np.diff(times) <= 0):
            raise ValueError("times must be (T,), finite and strictly increasing")
        tau = (times - times[0]) / (times[-1] - times[0])
    if blend == "linear":
        return tau
    if blend == "min_jerk":
        return min_jerk_s(tau)
    raise ValueError(f"blend must be 'linear' or 'min_jerk', got {blend!r}")


def retarget(trajectory_q: np.ndarray, q_start_actual: np.ndarray, q_end_goal: np.ndarray,
             blend: Literal["linear", "min_jerk"] = "min_jerk",
             times: np.ndarray | None = None) -> np.ndarray:
    """The learned trajectory (T, n) moved to start at ``q_start_actual`` and end at
    ``q_end_goal``, keeping its shape.

    offset(t) = (1 - s(t)) (q_start_actual - traj[0]) + s(t) (q_end_goal - traj[-1]), with s
    going smoothly from 0 to 1 over the samples (or over ``times`` when given). "min_jerk"
    makes the offset's velocity zero at both ends, so the start and end velocities of the
    learned motion are kept too; "linear" adds a constant velocity. No joint limits here: the
    caller checks them (transport_plan does), and the safety layer clamps anyway."""
    traj = np.asarray(trajectory_q, dtype=float)
    if traj.ndim != 2 or traj.shape[0] < 2:
        raise ValueError("trajectory_q must be (T, n) with T >= 2")
    a = np.asarray(q_start_actual, dtype=float)
    b = np.asarray(q_end_goal, dtype=float)
    if a.shape != (traj.shape[1],) or b.shape != (traj.shape[1],):
        raise ValueError("end points must have one value per trajectory column")
    if not (np.isfinite(traj).all() and np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("trajectory and end points must be finite")
    s = _phase(traj.shape[0], times, blend)[:, None]
    out = traj + (1.0 - s) * (a - traj[0]) + s * (b - traj[-1])
    out[0], out[-1] = a, b  # exact, free of rounding residue
    return out


# --------------------------------------------------------------------------- transport

# Wrist solves during transport: no random restarts (they could flip the wrist branch).
TRANSPORT_IK = ik.IKConfig(restarts=0)


def transport_plan(arm: str, learned: np.ndarray, times: np.ndarray, q_after_grasp: np.ndarray,
                   q_above_b: np.ndarray, yaw: float, *, limit_slack: float = 0.05,
                   speed_fraction: float = 1.0, max_slowdown: float = 4.0,
                   config: ik.IKConfig = TRANSPORT_IK) -> Plan:
    """The carry from the grasp to above B: (T, 7) joint waypoints.

    ``learned`` (T, 4) are the learned S0, S1, E0, E1, retargeted (min-jerk blend) to start at
    ``q_after_grasp[:4]`` and end at ``q_above_b[:4]``. At every step the wrist (W0, W1, W2) is
    solved so the gripper points down, its yaw turning smoothly (same phase) from the yaw at
    the grasp to ``yaw`` the short way round. The first wrist solve is seeded with the grasp
    wrist, each later one with the previous solution, so the wrist stays on one branch.

    Refused when the retargeted arm joints leave the limits by more than ``limit_slack`` rad
    (less is clipped), when the wrist cannot point down at some step, or when respecting the
    speed limits would need more than ``max_slowdown`` times the learned duration; a smaller
    slowdown is applied (times stretched) and said in ``reason``."""
    learned = np.asarray(learned, dtype=float)
    times = np.asarray(times, dtype=float)
    qa = np.asarray(q_after_grasp, dtype=float)
    qb = np.asarray(q_above_b, dtype=float)
    if learned.ndim != 2 or learned.shape[1] != 4 or learned.shape[0] < 2:
        return Plan.refused("invalid: learned must be (T, 4) with T >= 2 (S0, S1, E0, E1)")
    if times.shape != (learned.shape[0],) or np.any(np.diff(times) <= 0):
        return Plan.refused("invalid: times must be (T,) and strictly increasing")
    if qa.shape != (N_JOINTS,) or qb.shape != (N_JOINTS,):
        return Plan.refused("invalid: q_after_grasp and q_above_b must be (7,)")
    if not (np.isfinite(learned).all() and np.isfinite(times).all() and np.isfinite(qa).all()
            and np.isfinite(qb).all() and math.isfinite(yaw)):
        return Plan.refused("invalid: non-finite input")
    arm4 = retarget(learned, qa[ARM4], qb[ARM4], blend="min_jerk", times=times)
    excess = np.maximum(LOWER[ARM4] - arm4, arm4 - UPPER[ARM4]).max()
    if excess > limit_slack:
        return Plan.refused(f"refused: retargeted trajectory leaves the joint limits by "
                            f"{excess:.3f} rad")
    arm4 = np.clip(arm4, LOWER[ARM4], UPPER[ARM4])
    s = _phase(len(times), times, "min_jerk")
    yaw0 = kinematics.hand_yaw(kinematics.fk_hand(arm, qa)[:3, :3])
    yaw1 = yaw0 + ik.wrap_angle(yaw - yaw0)
    q = np.empty((len(times), N_JOINTS))
    wrist = qa[WRIST].copy()
    for k in range(len(times)):
        seed = np.concatenate([arm4[k], wrist])
        r = ik.solve_wrist_down(arm, seed, yaw0 + s[k] * (yaw1 - yaw0), config)
        if not r.ok:
            return Plan.refused(f"unreachable: wrist cannot point down at step {k} "
                                f"(t={times[k] - times[0]:.2f} s): {r.reason}")
        q[k] = r.q
        wrist = r.q[WRIST]
    return paced(arm, times - times[0], q, speed_fraction, max_slowdown, "transport",
                 " (wrist near a singularity, or a fast demonstration)")


# --------------------------------------------------------------------------- perception


def mean_detection(positions: np.ndarray, yaws: np.ndarray) -> tuple[np.ndarray, float]:
    """One estimate from several frames' detections of a block that does not move: the
    median position per axis (a frame with a stray blob counts little) and the mean yaw of
    a shape that looks the same turned half a turn (mean of 2 yaw on the circle, halved).
    ``positions`` (n, 3), ``yaws`` (n,); n >= 1."""
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    y = np.asarray(yaws, dtype=float).reshape(-1)
    if len(p) == 0 or len(p) != len(y):
        raise ValueError("mean_detection needs as many positions as yaws, at least one")
    yaw = 0.5 * math.atan2(float(np.sin(2 * y).mean()), float(np.cos(2 * y).mean()))
    return np.median(p, axis=0), yaw


# --------------------------------------------------------------------------- alignment


@dataclass(frozen=True)
class Correction:
    """The corrected target, or a refusal (``ok`` False: ``target`` is the uncorrected one)."""

    ok: bool
    target: np.ndarray  # same shape as the target given (2,) or (3,); z unchanged
    offset: np.ndarray  # (2,) xy correction applied (zeros when refused)
    reason: str


def align_correction(perceived_a_xy: np.ndarray, perceived_b_xy: np.ndarray,
                     current_target: np.ndarray, *, max_correction: float = 0.03,
                     gain: float = 1.0) -> Correction:
    """Shift ``current_target`` by the perceived offset from A (held) to B (on the table).

    The hand moves by gain * (B - A) in xy so that A ends over B (thesis §5.2.1: the A-B
    distance as feedback after the planned trajectory). Corrections larger than
    ``max_correction`` (m) are refused: so large an error means perception or the grasp is
    wrong, and a blind move of that size near the table is not a "last centimetre"."""
    a = np.asarray(perceived_a_xy, dtype=float)
    b = np.asarray(perceived_b_xy, dtype=float)
    tgt = np.asarray(current_target, dtype=float)
    zero = np.zeros(2)
    if a.shape != (2,) or b.shape != (2,) or tgt.shape not in ((2,), (3,)):
        return Correction(False, tgt.copy(), zero, "invalid: a, b must be (2,), target (2,)/(3,)")
    if not (np.isfinite(a).all() and np.isfinite(b).all() and np.isfinite(tgt).all()):
        return Correction(False, np.nan_to_num(tgt), zero, "invalid: non-finite input")
    if not (0 < gain <= 1 and max_correction > 0):
        return Correction(False, tgt.copy(), zero, "invalid: need 0 < gain <= 1, max > 0")
    offset = gain * (b - a)
    size = float(np.linalg.norm(offset))
    if size > max_correction:
        return Correction(False, tgt.copy(), zero,
                          f"refused: A-B correction {size * 1e3:.1f} mm > "
                          f"{max_correction * 1e3:.1f} mm")
    out = tgt.copy()
    out[:2] += offset
    return Correction(True, out, offset, "")


__all__ = [
    "APPROACH_HEIGHT", "ARM4", "Correction", "LINE_IK", "Plan", "TRANSPORT_IK", "WRIST",
    "align_correction", "cartesian_line", "mean_detection", "min_jerk", "min_jerk_duration",
    "min_jerk_s", "retarget", "transport_plan",
]
