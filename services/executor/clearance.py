"""Keeping a learned carry the demonstrated clearance above obstacles (pure: arrays in, a
plan out; the executor's transport uses it, services/executor/place.py).

The demonstrations say how far the person kept the carried block above an obstacle
(``Trajectory.demo_clearance_m``); the world check only keeps ``plan_margin`` (10 mm). When
a learned plan passes over an obstacle lower than the demonstrations did:

- :func:`raises_needed`: per obstacle crossed too low (world.overpass), where along the
  plan the hand is over it and how much to raise it there (what is missing, plus
  RAISE_EXTRA, at most a cap);
- :func:`raise_profile`: a smooth bump in [0, 1] along the hand path's length: 1 over the
  crossing, raised-cosine ramps of LEAD metres of hand travel before and after;
- :func:`raise_plan`: the plan's hand path (forward kinematics) lifted by the bumps, solved
  by IK with the gripper down at the plan's own yaw (each sample seeded by the plan's own
  joints there, so the arm keeps the learned posture where the bump is zero and stays on
  its branch), and retimed within the joint speed limits as skill_plan.tp_plan is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol import kinematics
from services.executor import ik, motions, world

RAISE_EXTRA = 0.005  # m aimed above the demonstrated clearance (IK and detection noise)
LEAD = 0.06  # m of hand travel over which a raise ramps in before a crossing (out after it)


@dataclass(frozen=True)
class Raise:
    """Raise the hand by ``height`` (m) from sample ``start`` to sample ``end`` (whole sample
    indices of the plan, inclusive) where it passes over ``obstacle``, which it clears by
    ``clearance`` (m) unraised; ``capped`` when the cap kept it short of what was needed."""

    obstacle: str
    start: int
    end: int
    height: float
    clearance: float
    capped: bool = False


def raises_needed(over: world.Overpass, names: list[str], demo_clearance: float, cap: float,
                  extra: float = RAISE_EXTRA) -> list[Raise]:
    """The raises that bring every crossing of ``over`` (one column per box, named by
    ``names``) at least ``demo_clearance`` + ``extra`` (m) above the box, each at most
    ``cap`` (m); none for a box the path clears by ``demo_clearance`` or never passes
    over."""
    if len(names) != over.height.shape[1]:
        raise ValueError(f"names: one per box of the overpass ({over.height.shape[1]}), got "
                         f"{len(names)}")
    for name, v in (("demo_clearance", demo_clearance), ("cap", cap), ("extra", extra)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0 (m), got {v!r}")
    out = []
    for j, (name, least) in enumerate(zip(names, over.least(), strict=True)):
        span = over.span(j)
        if span is None or least >= demo_clearance:
            continue
        need = demo_clearance - float(least) + extra
        # Whole samples around the crossing: the plan is streamed by interpolating between
        # them, so both samples bracketing the first and last moment over it get the raise.
        out.append(Raise(name, math.floor(span[0]), math.ceil(span[1]), min(need, cap),
                         float(least), need > cap))
    return out


def raise_profile(s: np.ndarray, start: float, end: float, lead: float) -> np.ndarray:
    """Weights (T,) in [0, 1] at path coordinates ``s`` (T,), non-decreasing (m of hand
    travel): 1 on [start, end], raised-cosine ramps of ``lead`` before and after (each
    shortened to fit between the path's ends and the span), 0 elsewhere. Zero at both ends
    of the path unless the span reaches them."""
    s = np.asarray(s, dtype=float)
    if s.ndim != 1 or len(s) < 2 or not np.isfinite(s).all() or np.any(np.diff(s) < 0):
        raise ValueError("s must be (T,) with T >= 2, finite and non-decreasing")
    if not (s[0] <= start <= end <= s[-1]):
        raise ValueError(f"need s[0] <= start <= end <= s[-1], got {s[0]:.4g} <= {start:.4g} "
                         f"<= {end:.4g} <= {s[-1]:.4g}")
    if not (math.isfinite(lead) and lead > 0):
        raise ValueError(f"lead must be a finite number > 0 (m), got {lead!r}")
    w = ((s >= start) & (s <= end)).astype(float)
    for edge, ramp, away in ((start, min(lead, start - s[0]), -1.0),
                             (end, min(lead, s[-1] - end), 1.0)):
        if ramp <= 0:
            continue
        d = away * (s - edge)  # distance from the span's edge, outwards
        on = (d > 0) & (d < ramp)
        w[on] = 0.5 + 0.5 * np.cos(math.pi * d[on] / ramp)
    return w


def raised_path(points: np.ndarray, raises: list[Raise], lead: float = LEAD) -> np.ndarray:
    """Hand points (T, 3) with z lifted by each raise's bump along the path's length (where
    bumps overlap the higher counts, they do not add)."""
    pts = np.asarray(points, dtype=float)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    lift = np.zeros(len(pts))
    for r in raises:
        lift = np.maximum(lift, r.height * raise_profile(s, s[r.start], s[r.end], lead))
    out = pts.copy()
    out[:, 2] += lift
    return out


def raise_plan(arm: str, times: np.ndarray, q: np.ndarray, raises: list[Raise], *,
               speed_fraction: float = 1.0, max_slowdown: float = 4.0, lead: float = LEAD,
               config: ik.IKConfig = motions.LINE_IK) -> motions.Plan:
    """The plan (``times`` (T,), gripper-down joints ``q`` (T, 7)) with its hand path raised
    by ``raises``: samples outside every bump keep their joints, the others are solved by IK
    at the raised point and the plan's yaw there, seeded by the plan's own joints (else by
    the previous solution, with restarts). Refused, saying why, when a raise reaches the
    plan's first or last sample (the carry must start and end where it does), a raised
    point is unreachable, or keeping within ``speed_fraction`` of the joint speed limits
    would need more than ``max_slowdown`` times the plan's duration; a smaller slowdown
    stretches the times and is said in ``reason``."""
    times = np.asarray(times, dtype=float)
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != kinematics.N_JOINTS or len(q) < 2:
        return motions.Plan.refused("invalid: q must be (T, 7) with T >= 2")
    if times.shape != (len(q),) or np.any(np.diff(times) <= 0):
        return motions.Plan.refused("invalid: times must be (T,) and strictly increasing")
    for r in raises:
        if not 0 < r.start <= r.end < len(q) - 1:
            return motions.Plan.refused(
                f"the hand is over {r.obstacle} at the carry's "
                f"{'start' if r.start <= 0 else 'end'} (samples {r.start}-{r.end} of "
                f"{len(q) - 1}): no room to raise it")
    hands = kinematics.fk_hand(arm, q)
    points = raised_path(hands[:, :3, 3], raises, lead)
    lifted = np.flatnonzero(points[:, 2] - hands[:, 2, 3] > 1e-7)
    out = q.copy()
    for k in lifted:
        yaw = kinematics.hand_yaw(hands[k, :3, :3])
        r = ik.solve_down(arm, points[k], yaw, q[k], q_rest=q[k], config=config)
        if not r.ok:
            r = ik.solve_down(arm, points[k], yaw, out[k - 1], q_rest=q[k])
        if not r.ok:
            return motions.Plan.refused(
                f"unreachable: raised point {k}/{len(q) - 1} (t={times[k] - times[0]:.2f} s) "
                f"at {np.round(points[k], 3).tolist()}: {r.reason}")
        out[k] = r.q
    return motions.paced(arm, times - times[0], out, speed_fraction, max_slowdown,
                         "the raised path")


__all__ = ["LEAD", "RAISE_EXTRA", "Raise", "raise_plan", "raise_profile", "raised_path",
           "raises_needed"]
