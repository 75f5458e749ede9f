"""Can the robot reproduce this demonstration safely? A check at teach time (pure).

A demonstration is the robot's joints as the mapper made them from a person's arm. A person
does not move as the robot can, so three things are checked on the joint trajectory:

- **joint limits**: the mapper clamps each joint into Baxter's range, so a joint that sits at
  its limit for more than a small fraction of the samples says the person's arm asked for a
  posture the robot does not have (the taught shape is lost there);
- **the table**: the gripper's fingertips (forward kinematics, :mod:`protocol.kinematics`)
  must stay above the table top plus a margin wherever they are over the table;
- **speed**: a joint moving faster than Baxter's speed limit
  (:data:`protocol.baxter.MAX_SPEED`) would make the executor slow the skill down beyond
  what was taught. The speed is the change over a short window (a smoothed finite difference,
  robust to the skeleton's noise), and its 99th percentile is what counts, not a single
  noisy sample.

:func:`check_demonstration` returns a :class:`Verdict`: accepted, or refused with every reason
that applies, each naming its number (so the teacher knows what to do differently), plus the
figures measured and the checks that could not run (``notes``: e.g. no table check for a
trajectory without the wrist joints, never silently passed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol import kinematics
from protocol.baxter import ARMS, LOWER, MAX_SPEED, UPPER, arm_joint_names
from protocol.workcell import FINGERTIP_Z, TABLE_X, TABLE_Y, TABLE_Z


@dataclass(frozen=True)
class FeasibilityConfig:
    """Thresholds of the teach-time check. The defaults accept the synthetic teacher's
    demonstrations (robot-feasible by construction) with room for the skeleton's noise."""

    enabled: bool = True  # false: every demonstration is accepted unchecked (the verdict says so)
    table_z: float = TABLE_Z  # table top in the base frame (m); the executor's table_z
    table_x: list[float] = field(default_factory=lambda: list(TABLE_X))  # table's x extent, base frame (m)
    table_y: list[float] = field(default_factory=lambda: list(TABLE_Y))  # table's y extent, base frame (m)
    table_margin_m: float = 0.0  # fingertips over the table lower than table_z + this (m): refused; 0: below the table top (the synthetic teacher's lowest: 7 cm above it); negative tolerates that much
    fingertip_m: float = FINGERTIP_Z  # fingertips along the hand z axis from the hand frame (m)
    limit_band_rad: float = 0.01  # a joint this close to (or beyond) a limit counts as at it (rad)
    max_at_limit_fraction: float = 0.1  # a joint at a limit in more than this fraction of the samples: refused
    speed_window_s: float = 0.1  # joint speed = its change over this window (s): smooths the noise
    speed_percentile: float = 99.0  # the percentile of each joint's speed that must be within the limit
    speed_limit_fraction: float = 1.0  # of Baxter's speed limit (protocol.baxter.MAX_SPEED) allowed

    def __post_init__(self) -> None:
        for name in ("table_z", "table_margin_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"feasibility.{name} must be finite")
        for name in ("table_x", "table_y"):
            v = getattr(self, name)
            if not (len(v) == 2 and all(map(math.isfinite, v)) and v[0] < v[1]):
                raise ValueError(f"feasibility.{name} must be two finite numbers, low < high, "
                                 f"got {v!r}")
        for name in ("fingertip_m", "limit_band_rad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"feasibility.{name} must be finite and >= 0, got {v!r}")
        if not 0 <= self.max_at_limit_fraction < 1:
            raise ValueError("feasibility.max_at_limit_fraction must be in [0, 1)")
        if not (math.isfinite(self.speed_window_s) and self.speed_window_s > 0):
            raise ValueError("feasibility.speed_window_s must be positive")
        if not 50 <= self.speed_percentile <= 100:
            raise ValueError("feasibility.speed_percentile must be in [50, 100]")
        if not (math.isfinite(self.speed_limit_fraction) and self.speed_limit_fraction > 0):
            raise ValueError("feasibility.speed_limit_fraction must be positive")


@dataclass(frozen=True)
class Verdict:
    """The outcome of the check for one demonstration."""

    accepted: bool
    reasons: tuple[str, ...] = ()  # why it was refused, one per failed check, with its number
    figures: dict[str, float] = field(default_factory=dict)  # what was measured (see check)
    notes: tuple[str, ...] = ()  # checks that did not run, and why

    def summary(self) -> str:
        """One line: "accepted" or the reasons, then any notes."""
        text = "accepted" if self.accepted else "; ".join(self.reasons)
        return f"{text} ({'; '.join(self.notes)})" if self.notes else text


def check_demonstration(times: np.ndarray, names: Sequence[str], positions: np.ndarray,
                        arm: str, config: FeasibilityConfig | None = None) -> Verdict:
    """Check one demonstration: ``times`` (T,) s, increasing; ``positions`` (T, n) rad of the
    joints ``names`` (full names of ``arm``'s joints, e.g. ``right_s0``). The table check needs
    all seven joints of the arm; the limit and speed checks use the joints given.

    Figures: ``at_limit_fraction`` (the largest over the joints), ``fingertip_height_m`` (lowest
    fingertip height over the table top, where over the table), ``speed_ratio`` (the largest
    percentile speed over its limit)."""
    cfg = config or FeasibilityConfig()
    t, q, cols = _validated(times, names, positions, arm)
    if not cfg.enabled:
        return Verdict(True, notes=("not checked: feasibility.enabled is false",))
    reasons: list[str] = []
    notes: list[str] = []
    figures: dict[str, float] = {}
    _check_limits(q, cols, names, cfg, reasons, figures)
    if len(cols) == len(LOWER) and np.array_equal(np.sort(cols), np.arange(len(LOWER))):
        full = np.empty((q.shape[0], len(LOWER)))
        full[:, cols] = q
        _check_table(t, full, arm, cfg, reasons, figures)
    else:
        missing = sorted(set(arm_joint_names(arm)) - set(names))
        notes.append(f"table not checked: the trajectory lacks {', '.join(missing)}")
    if t[-1] - t[0] >= cfg.speed_window_s:
        _check_speed(t, q, cols, names, cfg, reasons, figures)
    else:
        notes.append(f"speed not checked: {t[-1] - t[0]:.2f} s is shorter than "
                     f"speed_window_s = {cfg.speed_window_s:g} s")
    return Verdict(not reasons, tuple(reasons), figures, tuple(notes))


def _validated(times: np.ndarray, names: Sequence[str], positions: np.ndarray,
               arm: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times, positions, column of each name among the arm's seven joints), or ValueError."""
    if arm not in ARMS:
        raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}")
    t = np.asarray(times, dtype=float)
    q = np.asarray(positions, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"times must be one-dimensional with at least 2 samples, got {t.shape}")
    if q.shape != (t.size, len(names)):
        raise ValueError(f"positions must have shape (len(times), len(names)) = "
                         f"{(t.size, len(names))}, got {q.shape}")
    if not (np.isfinite(t).all() and np.isfinite(q).all()):
        raise ValueError("times and positions must be finite")
    if not (np.diff(t) > 0).all():
        raise ValueError("times must increase")
    arm_names = arm_joint_names(arm)
    unknown = [n for n in names if n not in arm_names]
    if unknown or len(set(names)) != len(names):
        raise ValueError(f"names must be distinct joints of the {arm} arm, got {list(names)}")
    return t, q, np.array([arm_names.index(n) for n in names], dtype=np.intp)


def _check_limits(q: np.ndarray, cols: np.ndarray, names: Sequence[str], cfg: FeasibilityConfig,
                  reasons: list[str], figures: dict[str, float]) -> None:
    lo, hi = LOWER[cols], UPPER[cols]
    band = cfg.limit_band_rad
    at_lo = (q <= lo + band).mean(axis=0)
    at_hi = (q >= hi - band).mean(axis=0)
    figures["at_limit_fraction"] = float(np.maximum(at_lo, at_hi).max())
    for j, name in enumerate(names):
        for frac, limit in ((at_lo[j], lo[j]), (at_hi[j], hi[j])):
            if frac > cfg.max_at_limit_fraction:
                reasons.append(f"{name} at its limit {limit:+.2f} rad in {frac:.0%} of the "
                               f"samples (at most {cfg.max_at_limit_fraction:.0%})")


def _check_table(t: np.ndarray, q: np.ndarray, arm: str, cfg: FeasibilityConfig,
                 reasons: list[str], figures: dict[str, float]) -> None:
    hand = kinematics.fk_hand(arm, q)  # (T, 4, 4)
    tips = hand[:, :3, 3] + cfg.fingertip_m * hand[:, :3, 2]
    (x0, x1), (y0, y1) = cfg.table_x, cfg.table_y
    over = (tips[:, 0] >= x0) & (tips[:, 0] <= x1) & (tips[:, 1] >= y0) & (tips[:, 1] <= y1)
    if not over.any():
        figures["fingertip_height_m"] = math.inf
        return
    height = np.where(over, tips[:, 2] - cfg.table_z, np.inf)
    i = int(np.argmin(height))
    low = float(height[i])
    figures["fingertip_height_m"] = low
    if low < cfg.table_margin_m:
        where = (f"{-low * 100:.1f} cm into the table" if low < 0
                 else f"{low * 100:.1f} cm over the table")
        reasons.append(f"gripper {where} at t={t[i] - t[0]:.2f} s (limit "
                       f"{cfg.table_margin_m * 100:+.1f} cm from the table top)")


def _check_speed(t: np.ndarray, q: np.ndarray, cols: np.ndarray, names: Sequence[str],
                 cfg: FeasibilityConfig, reasons: list[str], figures: dict[str, float]) -> None:
    # Central difference over the window, interpolated at every sample far enough from the
    # ends: the mean speed over speed_window_s, whatever the sampling (frames may be missing).
    h = 0.5 * cfg.speed_window_s
    inner = t[(t - h >= t[0]) & (t + h <= t[-1])]
    if inner.size == 0:
        inner = np.array([t[0] + h])
    ahead = np.stack([np.interp(inner + h, t, q[:, j]) for j in range(q.shape[1])], axis=1)
    behind = np.stack([np.interp(inner - h, t, q[:, j]) for j in range(q.shape[1])], axis=1)
    speed = np.abs(ahead - behind) / (2.0 * h)
    fast = np.percentile(speed, cfg.speed_percentile, axis=0)
    limit = cfg.speed_limit_fraction * MAX_SPEED[cols]
    ratio = fast / limit
    figures["speed_ratio"] = float(ratio.max())
    for j, name in enumerate(names):
        if ratio[j] > 1.0:
            k = int(np.argmax(speed[:, j]))
            reasons.append(f"{name} moves at {fast[j]:.2f} rad/s ({cfg.speed_percentile:g}th "
                           f"percentile; fastest at t={inner[k] - t[0]:.2f} s), over the "
                           f"{limit[j]:.2f} rad/s limit")
