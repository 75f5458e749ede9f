"""Inverse kinematics for one Baxter arm (pure: arrays in, arrays out).

Built on the cached forward kinematics and Jacobian of :mod:`protocol.kinematics` (the chain,
``fk_all``, ``fk_hand``, ``jacobian`` and the rotation helpers live there, because the learner
needs them too; import them from there). The solver is damped least squares in the
Levenberg-Marquardt form of Sugihara (damping = task error + a small constant, so it is
robust far away and converges quadratically near the goal) with:

- an analytic geometric Jacobian from the ``all_frames`` poses (joint z axes and origins);
- tasks: full pose, "gripper pointing down at a given yaw", position only, and orientation only
  with a subset of joints (``solve_wrist_down``);
- joint limits: every iterate is clamped, and a joint at a limit that the step pushes further
  out is frozen for that step (active set) so the other joints do the work;
- a null-space pull towards a rest posture (the neutral down posture unless given) for the
  first two seeds, switched off near the goal so it cannot leave a steady error;
- restarts from the seed, the rest posture and deterministic random configurations, with an
  attempt abandoned early when it stalls far from the goal;
- an honest result: ``ok=False, reason="unreachable: ..."`` instead of a bad pose.

Conventions: positions in metres and rotations in the torso (base) frame, like the FK. "Down"
means the hand z axis along the base -z; ``yaw`` is the angle of the hand x axis in the base
xy plane, measured from base +x towards +y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocol.baxter import ARMS, JOINT_SUFFIXES, LOWER, UPPER
from protocol.kinematics import (
    N_JOINTS,
    chain,
    down_rotation,
    fk_all,
    jacobian,
    rotation_log,
)

_EYE3 = np.eye(3)
WRIST = np.array([False, False, False, False, True, True, True])


# --------------------------------------------------------------------------- solver


@dataclass(frozen=True)
class IKConfig:
    """Solver settings; the defaults reach 0.2 mm / 0.1 deg, well inside the 2 mm / 1 deg goal."""

    tol_position: float = 2e-4  # m: converged (and ok) below this position error
    tol_orientation: float = 2e-3  # rad: converged (and ok) below this orientation error
    orientation_weight: float = 0.4  # m per rad: trades rotation against position in one norm
    damping: float = 1e-6  # constant part of the LM damping; keeps singular poses well-posed
    max_iterations: int = 60  # per attempt
    max_step: float = 0.4  # rad: largest joint change per iteration (keeps linearisation valid)
    null_gain: float = 0.2  # pull of the redundant DoF towards the rest posture, per iteration
    restarts: int = 12  # extra attempts from the rest posture and random configurations
    random_seed: int = 0  # restarts are deterministic: same target, same answer
    stall_window: int = 8  # iterations without 2 % progress that end an attempt early

    def __post_init__(self) -> None:
        for name in ("tol_position", "tol_orientation", "orientation_weight", "max_step"):
            if not getattr(self, name) > 0:
                raise ValueError(f"IKConfig.{name} must be > 0")
        if self.damping < 0 or self.null_gain < 0:
            raise ValueError("IKConfig.damping and null_gain must be >= 0")
        if self.max_iterations < 1 or self.restarts < 0 or self.stall_window < 2:
            raise ValueError("IKConfig: max_iterations >= 1, restarts >= 0, stall_window >= 2")


DEFAULT_CONFIG = IKConfig()


@dataclass(frozen=True)
class IKResult:
    """Outcome of one solve. On failure ``q`` is the (clamped) seed, never a half-solved pose;
    the errors then describe the best attempt. An error is 0 when that part is not a task."""

    q: np.ndarray  # (7,) joint angles, within limits
    ok: bool
    position_error: float  # m
    orientation_error: float  # rad
    iterations: int  # summed over all attempts
    reason: str = ""  # empty when ok; "unreachable: ..." or "invalid: ..." otherwise
    attempts: int = field(default=1)


def _fail(q: np.ndarray, reason: str, pe: float = 0.0, oe: float = 0.0, it: int = 0,
          attempts: int = 0) -> IKResult:
    return IKResult(q, False, pe, oe, it, reason, attempts)


def _lm_step(jac: np.ndarray, err: np.ndarray, lam: float, pull: np.ndarray | None) -> np.ndarray:
    """Damped least-squares step for ``jac`` (m, k) plus ``pull`` projected on its null space.

    Without a pull: J^T (J J^T + lam I)^-1 e, one small solve. With a pull, one SVD gives the
    damped step V diag(s / (s^2 + lam)) U^T e and an exact null-space projector. (A
    regularised (J J^T)^-1 projector leaks the pull into the task near singular poses, which
    then settles at a steady error of a few tenths of a millimetre.)"""
    rows, k = jac.shape
    if pull is None or k <= rows:
        if k >= rows:
            return jac.T @ np.linalg.solve(jac @ jac.T + lam * np.eye(rows), err)
        return np.linalg.solve(jac.T @ jac + lam * np.eye(k), jac.T @ err)
    u, sv, vt = np.linalg.svd(jac, full_matrices=True)
    dq = vt[:rows].T @ ((sv / (sv * sv + lam)) * (u.T @ err))
    null = vt[rows:]
    return dq + null.T @ (null @ pull)


def _attempt(arm: str, q0: np.ndarray, p_t: np.ndarray | None, r_t: np.ndarray | None,
             active: np.ndarray, q_rest: np.ndarray | None,
             cfg: IKConfig) -> tuple[np.ndarray, float, float, int, bool]:
    """One LM run from ``q0``: returns (q, position error, orientation error, iterations, ok).

    ``q_rest`` None switches the null-space pull off (random restarts: pulling them back to the
    rest posture would send them into the basin that already failed)."""
    w = cfg.orientation_weight
    rows = ([0, 1, 2] if p_t is not None else []) + ([3, 4, 5] if r_t is not None else [])
    weights = np.array([1.0] * (3 if p_t is not None else 0) + [w] * (3 if r_t is not None else 0))
    cols = np.flatnonzero(active)
    full_rows = len(rows) == 6
    lo, hi = LOWER[cols], UPPER[cols]
    q = q0.copy()
    history: list[float] = []
    pe = oe = math.inf
    for it in range(cfg.max_iterations + 1):
        poses = fk_all(arm, q)
        hand = poses[N_JOINTS]
        parts = []
        if p_t is not None:
            dp = p_t - hand[:3, 3]
            pe = float(math.sqrt(dp @ dp))
            parts.append(dp)
        else:
            pe = 0.0
        if r_t is not None:
            dr = rotation_log(r_t @ hand[:3, :3].T)
            oe = float(math.sqrt(dr @ dr))
            parts.append(dr)
        else:
            oe = 0.0
        if pe <= cfg.tol_position and oe <= cfg.tol_orientation:
            return q, pe, oe, it, True
        if it == cfg.max_iterations:
            break
        err = np.concatenate(parts) * weights
        cost = float(err @ err)
        history.append(cost)
        # Stalled far from the goal (a joint limit or local minimum): give the time to another
        # seed. Near the goal convergence can be slow but sure (close to a singularity), so go on.
        near = pe < 5 * cfg.tol_position and oe < 5 * cfg.tol_orientation
        if (not near and len(history) > cfg.stall_window
                and cost > 0.98 * history[-cfg.stall_window]):
            break
        jac = jacobian(poses)
        if full_rows is False:
            jac = jac[rows]
        if len(cols) < N_JOINTS:
            jac = jac[:, cols]
        jac = jac * weights[:, None]
        # Sugihara's damping: 0.5 |e|^2 + constant, large far away, vanishing near the goal.
        lam = 0.5 * cost + cfg.damping
        qc = q[cols]
        # The rest-posture pull shapes the way in but is switched off near the goal: a null
        # space step is exact only to first order, and near singular poses its second-order
        # leak into the task would otherwise settle into a steady error.
        pull = (None if q_rest is None or cfg.null_gain == 0 or near
                else cfg.null_gain * (q_rest[cols] - qc))
        dq = _lm_step(jac, err, lam, pull)
        # Joint-limit active set: a joint at its limit that the step pushes further out is
        # frozen and the step recomputed with the others, instead of being clipped (clipping
        # leaves the rest of the step aimed at a motion that does not happen).
        out = ((qc <= lo + 1e-9) & (dq < 0)) | ((qc >= hi - 1e-9) & (dq > 0))
        if out.any():
            free = ~out
            for _ in range(3):
                dq = np.zeros(len(cols))
                if not free.any():
                    break
                dq[free] = _lm_step(jac[:, free], err, lam,
                                    None if pull is None else pull[free])
                out = free & (((qc <= lo + 1e-9) & (dq < 0)) | ((qc >= hi - 1e-9) & (dq > 0)))
                if not out.any():
                    break
                free &= ~out
        big = float(np.abs(dq).max()) if dq.size else 0.0
        if big > cfg.max_step:
            dq *= cfg.max_step / big
        # minimum/maximum rather than np.clip: same result, a fraction of the call overhead.
        q[cols] = np.minimum(np.maximum(qc + dq, lo), hi)
    return q, pe, oe, cfg.max_iterations, False


def _seeds(q_seed: np.ndarray, q_rest: np.ndarray, active: np.ndarray, cfg: IKConfig):
    """The seed, the rest posture, then deterministic random in-limit configurations."""
    yield q_seed
    if not np.allclose(q_rest[active], q_seed[active]):
        yield q_rest
    rng = np.random.default_rng(cfg.random_seed)
    for _ in range(cfg.restarts):
        q = q_seed.copy()
        q[active] = rng.uniform(LOWER[active], UPPER[active])
        yield q


def _solve(arm: str, p_t: np.ndarray | None, r_t: np.ndarray | None, q_seed: np.ndarray | None,
           q_rest: np.ndarray | None, active: np.ndarray, cfg: IKConfig) -> IKResult:
    ch = chain(arm)
    rest = neutral_down(arm) if q_rest is None else np.asarray(q_rest, dtype=float)
    seed = rest.copy() if q_seed is None else np.asarray(q_seed, dtype=float)
    if seed.shape != (N_JOINTS,) or rest.shape != (N_JOINTS,):
        raise ValueError("q_seed and q_rest must have shape (7,)")
    if not (np.isfinite(seed).all() and np.isfinite(rest).all()):
        return _fail(np.clip(np.nan_to_num(seed), LOWER, UPPER), "invalid: non-finite seed")
    # minimum/maximum rather than np.clip here and below: same result, less call overhead.
    seed = np.minimum(np.maximum(seed, LOWER), UPPER)
    rest = np.minimum(np.maximum(rest, LOWER), UPPER)
    if p_t is not None:
        p_t = np.asarray(p_t, dtype=float)
        if p_t.shape != (3,) or not np.isfinite(p_t).all():
            return _fail(seed, "invalid: target position must be 3 finite numbers")
        d = p_t - ch.shoulder
        dist = math.sqrt(float(d @ d))
        if dist > ch.max_reach:
            return _fail(seed, f"unreachable: target {dist:.3f} m from the {arm} shoulder, "
                               f"reach < {ch.max_reach:.3f} m", pe=dist - ch.max_reach)
    if r_t is not None:
        r_t = np.asarray(r_t, dtype=float)
        if r_t.shape != (3, 3) or not np.isfinite(r_t).all():
            return _fail(seed, "invalid: target rotation must be a finite 3x3 matrix")
        # Orthonormal with det +1; the determinant on plain floats (numpy's det and cross cost
        # more than the whole check should).
        (a, b, c), (d, e, f), (g, h, i) = r_t.tolist()
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        if np.abs(r_t @ r_t.T - _EYE3).max() > 1e-6 or det < 0:
            return _fail(seed, "invalid: target rotation is not a rotation matrix")
    best = (math.inf, math.inf, math.inf)
    total = 0
    attempts = 0
    for q0 in _seeds(seed, rest, active, cfg):
        attempts += 1
        pull_to = rest if attempts <= 2 else None
        q, pe, oe, it, ok = _attempt(arm, q0, p_t, r_t, active, pull_to, cfg)
        total += it
        if ok:
            return IKResult(q, True, pe, oe, total, "", attempts)
        score = pe + cfg.orientation_weight * oe
        if score < best[0]:
            best = (score, pe, oe)
    return _fail(seed, f"unreachable: no solution from {attempts} seeds (best "
                       f"{best[1] * 1e3:.1f} mm, {math.degrees(best[2]):.2f} deg)",
                 best[1], best[2], total, attempts)


def solve_pose(arm: str, position: np.ndarray, rotation: np.ndarray,
               q_seed: np.ndarray | None = None, *, q_rest: np.ndarray | None = None,
               config: IKConfig = DEFAULT_CONFIG) -> IKResult:
    """Joint angles putting the hand at ``position`` (3,) with ``rotation`` (3, 3)."""
    return _solve(arm, position, rotation, q_seed, q_rest, np.ones(N_JOINTS, bool), config)


def solve_down(arm: str, position: np.ndarray, yaw: float, q_seed: np.ndarray | None = None,
               *, q_rest: np.ndarray | None = None,
               config: IKConfig = DEFAULT_CONFIG) -> IKResult:
    """Hand at ``position`` with the gripper pointing down (hand z = base -z) at ``yaw``."""
    if not math.isfinite(yaw):
        return _fail(np.clip(neutral_down(arm) if q_seed is None else np.nan_to_num(q_seed),
                             LOWER, UPPER), "invalid: non-finite yaw")
    return solve_pose(arm, position, down_rotation(yaw), q_seed, q_rest=q_rest, config=config)


def solve_position(arm: str, position: np.ndarray, q_seed: np.ndarray | None = None, *,
                   q_rest: np.ndarray | None = None,
                   config: IKConfig = DEFAULT_CONFIG) -> IKResult:
    """Hand at ``position`` (3,), any orientation; the rest posture takes up the freedom."""
    return _solve(arm, position, None, q_seed, q_rest, np.ones(N_JOINTS, bool), config)


def solve_wrist_down(arm: str, q_seed: np.ndarray, yaw: float,
                     config: IKConfig = DEFAULT_CONFIG) -> IKResult:
    """Keep S0, S1, E0, E1 of ``q_seed`` and solve W0, W1, W2 so the gripper points down at
    ``yaw``. The hand position is whatever the arm joints give (``position_error`` = 0)."""
    q_seed = np.asarray(q_seed, dtype=float)
    if q_seed.shape != (N_JOINTS,):
        raise ValueError("q_seed must have shape (7,)")
    if not math.isfinite(yaw):
        return _fail(np.clip(np.nan_to_num(q_seed), LOWER, UPPER), "invalid: non-finite yaw")
    # Rest = the seed itself: with three joints for three equations there is no null space,
    # and restarts keep the arm joints of the seed.
    return _solve(arm, None, down_rotation(yaw), q_seed, q_seed, WRIST, config)


# --------------------------------------------------------------------------- postures

# Found with solve_down (seeded from Baxter's untucked posture): right hand at
# (0.65, -0.45, 0.10) m, i.e. ~0.27 m above a table at z = -0.17, pointing down with yaw = pi
# (hand x along base -x; for a parallel gripper yaw and yaw + pi are the same grasp). This
# branch keeps every joint well inside its range (w2 = 0.37, so +-2.7 rad of yaw is left). The
# left arm is the mirror image (s0, e0, w0, w2 change sign; yaw -> -yaw). Unit tests check both.
NEUTRAL_DOWN_RIGHT = np.array([-0.17772, -0.43249, 1.0159, 1.58623, -1.08071, 1.06472, 0.369])
MIRROR_SIGNS = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
NEUTRAL_DOWN_LEFT = NEUTRAL_DOWN_RIGHT * MIRROR_SIGNS
NEUTRAL_DOWN_YAW_RIGHT = math.pi
NEUTRAL_DOWN_POSITION_RIGHT = np.array([0.65, -0.45, 0.10])


def neutral_down(arm: str) -> np.ndarray:
    """A copy of the top-down working posture of ``arm`` (the default seed and rest)."""
    if arm == "right":
        return NEUTRAL_DOWN_RIGHT.copy()
    if arm == "left":
        return NEUTRAL_DOWN_LEFT.copy()
    raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}")


def wrap_angle(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def symmetric_yaw(yaw: float, current_yaw: float) -> float:
    """Of ``yaw`` and ``yaw + pi`` (the same grasp for a parallel gripper), the one nearer to
    ``current_yaw``, unwrapped next to it, so the wrist turns the short way."""
    best = min((yaw, yaw + math.pi), key=lambda y: abs(wrap_angle(y - current_yaw)))
    return current_yaw + wrap_angle(best - current_yaw)


__all__ = [
    "DEFAULT_CONFIG", "IKConfig", "IKResult", "JOINT_SUFFIXES", "MIRROR_SIGNS",
    "NEUTRAL_DOWN_LEFT", "NEUTRAL_DOWN_POSITION_RIGHT", "NEUTRAL_DOWN_RIGHT",
    "NEUTRAL_DOWN_YAW_RIGHT", "neutral_down", "solve_down", "solve_pose", "solve_position",
    "solve_wrist_down", "symmetric_yaw", "wrap_angle",
]
