"""Tune Holt's alpha and gamma per joint (thesis §4.5.3, eq. 4.15, Fig. 4.11).

Three criteria per joint, each a mean over frames of the squared 3D distance (m^2):

- ``smoothed_mse``: eq. 4.15 as written, raw y_t against smoothed S_t over all measured frames.
  With the error-correction form y_t - S_t = (1 - alpha) e_t, where e_t = y_t - (S_{t-1} +
  b_{t-1}) is the one-step forecast error, so it falls monotonically towards alpha = 1: on its
  own it always asks for the least smoothing.
- ``forecast_mse``: raw y_t against the one-step-ahead forecast S_{t-1} + b_{t-1}, from the
  third measured frame on (the first forecast that uses no future sample). This has interior
  minima of the size the thesis reports.
- ``balanced``: forecast_mse + w * jerk, jerk being the mean squared third difference of the
  smoothed series (|S_t - 3S_{t-1} + 3S_{t-2} - S_{t-3}|^2, m^2 per frame^3 squared; divide
  by dt^6 for (m/s^3)^2), optimised with scipy's bounded L-BFGS-B from the best grid point.

The grid (alpha, gamma in [0.01, 0.95], step 0.005: 189 x 189 = 35,721 pairs) is evaluated
for all pairs at once per time step; only time is looped over (in blocks of joints, to keep
the arrays in cache). No time history is stored.

Untracked frames (state 0 or a non-finite coordinate) are handled like the online
:class:`~services.smoother.holt.HoltFilter`: the joint holds its level and trend, the frame
counts in no criterion, and a gap over ``max_gap`` seconds restarts the joint (S = y, then
eq. 4.14 on the next measurement). Inferred joints (state 1) count as measurements.

Pure: arrays in, arrays out; no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from protocol.kinect import INFERRED, KINECT_JOINTS
from services.smoother.holt import DEFAULT_MAX_GAP

GRID_LO, GRID_HI, GRID_STEP = 0.01, 0.95, 0.005
DEFAULT_BOX: tuple[tuple[float, float], tuple[float, float]] = ((0.10, 0.30), (0.60, 0.85))
# Weight of the jerk term in ``balanced``. White measurement noise of variance s^2 gives a raw
# (unsmoothed) series a jerk of 20 s^2 per axis (coefficients 1, -3, 3, -1) and a naive
# one-step forecast error (alpha = gamma = 1) of 6 s^2. w = 6/20 = 0.3 makes the two terms
# equal for pure noise, so neither dominates before smoothing starts; see docs/smoothing.md.
DEFAULT_JERK_WEIGHT = 0.3
_BLOCK_ELEMENTS = 400_000  # ~3 MB per work array: one block of joints stays in cache


def grid_values(lo: float = GRID_LO, hi: float = GRID_HI, step: float = GRID_STEP) -> np.ndarray:
    """Grid points lo, lo+step, ... up to hi (never beyond; rounded so 0.30 really is 0.30)."""
    if not step > 0 or hi < lo:
        raise ValueError(f"need step > 0 and hi >= lo, got lo={lo}, hi={hi}, step={step}")
    n = int(math.floor((hi - lo) / step + 1e-9)) + 1
    return np.round(lo + step * np.arange(n), 10)


@dataclass(frozen=True)
class Series:
    """One recording prepared for tuning: ``t`` (T,) s, ``y`` (T, J, 3) m, ``valid`` (T, J)."""

    t: np.ndarray
    y: np.ndarray
    valid: np.ndarray


def prepare_series(t: np.ndarray, positions: np.ndarray,
                   states: np.ndarray | None = None) -> Series:
    """Mark a joint measured in a frame when its state is inferred/tracked and x, y, z finite."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(positions, dtype=np.float64)
    if y.ndim != 3 or y.shape[2] != 3 or t.shape != (y.shape[0],):
        raise ValueError(f"want t (T,) and positions (T, J, 3), got {t.shape} and {y.shape}")
    valid = np.isfinite(y).all(axis=2)
    if states is not None:
        states = np.asarray(states)
        if states.shape != y.shape[:2]:
            raise ValueError(f"states must have shape {y.shape[:2]}, got {states.shape}")
        valid &= states >= INFERRED
    return Series(t, np.where(valid[:, :, None], y, 0.0), valid)


@dataclass(frozen=True)
class Criteria:
    """Per joint and parameter pair (J, P): the three error sums and their frame counts."""

    forecast_sum: np.ndarray  # sum over running frames of |y_t - (S_{t-1} + b_{t-1})|^2
    jerk_sum: np.ndarray  # sum of |third difference of S|^2
    n_measured: np.ndarray  # (J,) frames with a measurement (smoothed_mse denominator)
    n_forecast: np.ndarray  # (J,) frames with a forecast from an initialised trend
    n_jerk: np.ndarray  # (J,) frames with four consecutive smoothed values
    alpha: np.ndarray  # broadcastable to (J, P)

    @property
    def forecast_mse(self) -> np.ndarray:
        return self.forecast_sum / np.maximum(self.n_forecast, 1)[:, None]

    @property
    def smoothed_mse(self) -> np.ndarray:
        # y_t - S_t = (1 - alpha) e_t on running frames and 0 on the first two: exact.
        return (1.0 - self.alpha) ** 2 * self.forecast_sum / np.maximum(self.n_measured, 1)[:, None]

    @property
    def jerk_ms(self) -> np.ndarray:
        return self.jerk_sum / np.maximum(self.n_jerk, 1)[:, None]

    def balanced(self, weight: float = DEFAULT_JERK_WEIGHT) -> np.ndarray:
        return self.forecast_mse + weight * self.jerk_ms


class _Block:
    """Holt state for a block of joints and all parameter pairs: arrays (J, 3, P)."""

    def __init__(self, alpha: np.ndarray, gamma: np.ndarray, n_joints: int, max_gap: float,
                 with_jerk: bool) -> None:
        self.a = alpha  # (J or 1, 1, P)
        self.g = gamma
        p = np.broadcast_shapes(alpha.shape, gamma.shape)[-1]
        shape = (n_joints, 3, p)
        self.s = np.zeros(shape)
        self.b = np.zeros(shape)
        self.e = np.zeros(shape)
        # [scratch, ΔS_{t-1}, ΔS_{t-2}] on entry to a step
        self.d = [np.zeros(shape) for _ in range(3)] if with_jerk else []
        self.tmp = np.zeros(shape)
        self.fc = np.zeros((n_joints, p))
        self.jk = np.zeros((n_joints, p))
        self.acc = np.zeros((n_joints, p))
        self.count = np.zeros(n_joints, dtype=np.int64)  # measurements since restart
        self.last_t = np.full(n_joints, -np.inf)
        self.n_meas = np.zeros(n_joints, dtype=np.int64)
        self.n_fc = np.zeros(n_joints, dtype=np.int64)
        self.n_jk = np.zeros(n_joints, dtype=np.int64)
        self.max_gap = max_gap
        self.with_jerk = with_jerk

    def restart_all(self) -> None:
        """A new recording: forget state, keep the error sums."""
        self.count[:] = 0
        self.last_t[:] = -np.inf

    def step(self, t: float, y: np.ndarray, valid: np.ndarray) -> None:
        """One frame: y (J, 3) measurements, valid (J,)."""
        stale = valid & (t - self.last_t > self.max_gap)
        self.count[stale] = 0
        yc = y[:, :, None]
        self.n_meas += valid
        self.last_t[valid] = t
        if valid.all() and (self.count >= 3).all():
            self._run_all(yc)
            return
        self._run_masked(yc, valid)

    def _run_all(self, yc: np.ndarray) -> None:
        """Every joint measured with an initialised trend and ΔS history: no masks."""
        s, b, e, tmp = self.s, self.b, self.e, self.tmp
        s += b  # s now holds the forecast f = S_{t-1} + b_{t-1}
        np.subtract(yc, s, out=e)
        np.einsum("jkp,jkp->jp", e, e, out=self.acc)
        self.fc += self.acc
        self.n_fc += 1
        e *= self.a
        s += e  # S_t = f + alpha*e
        if self.with_jerk:
            d0, d1, d2 = self.d
            np.add(b, e, out=d0)  # ΔS_t = b_{t-1} + alpha*e
            np.subtract(d0, d1, out=tmp)
            tmp -= d1
            tmp += d2
            np.einsum("jkp,jkp->jp", tmp, tmp, out=self.acc)
            self.jk += self.acc
            self.n_jk += 1
            self.d = [d2, d0, d1]  # rotate: d2 buffer is reused for the next ΔS_t
        e *= self.g
        b += e  # b_t = b_{t-1} + gamma*alpha*e
        self.count += 1

    def _run_masked(self, yc: np.ndarray, valid: np.ndarray) -> None:
        """Some joints missing, restarting or still initialising: same update under masks."""
        s, b, e, tmp = self.s, self.b, self.e, self.tmp
        run = valid & (self.count >= 2)
        second = valid & (self.count == 1)
        first = valid & (self.count == 0)
        jerk = valid & (self.count >= 3)  # ΔS_t, ΔS_{t-1}, ΔS_{t-2} all defined after this
        m_run = run[:, None, None]
        f = s + b
        np.subtract(yc, f, out=e)
        np.einsum("jkp,jkp->jp", e, e, out=self.acc)
        np.add(self.fc, self.acc, out=self.fc, where=run[:, None])
        self.n_fc += run
        e *= self.a
        s_new = f + e
        if self.with_jerk:
            _, d1, d2 = self.d
            d_new = b + e
            np.subtract(d_new, d1, out=tmp)
            tmp -= d1
            tmp += d2
            np.einsum("jkp,jkp->jp", tmp, tmp, out=self.acc)
            np.add(self.jk, self.acc, out=self.jk, where=jerk[:, None])
            self.n_jk += jerk
            # Shift the ΔS history (d1 = ΔS_{t-1}, d2 = ΔS_{t-2}; d0 is scratch) only for
            # joints that produced a new smoothed value; held joints keep theirs.
            np.copyto(d2, d1, where=(run | second)[:, None, None])
            np.copyto(d1, d_new, where=m_run)
            np.copyto(d1, yc - s, where=second[:, None, None])  # ΔS_2 = y_2 - y_1 (s = S_1)
        e *= self.g
        np.copyto(b, b + e, where=m_run)
        np.copyto(s, s_new, where=m_run)
        m = second[:, None, None]
        np.copyto(b, yc - s, where=m)  # eq. 4.14
        np.copyto(s, yc, where=m)
        m = first[:, None, None]
        np.copyto(s, yc, where=m)
        np.copyto(b, 0.0, where=m)
        self.count[valid] += 1


def evaluate(series: Sequence[Series], alpha: np.ndarray, gamma: np.ndarray, *,
             max_gap: float = DEFAULT_MAX_GAP, with_jerk: bool = True,
             progress: Callable[[int, int], None] | None = None) -> Criteria:
    """Error sums for every joint and every parameter pair.

    ``alpha``/``gamma`` are (P,) pairs shared by all joints, or (J, P) per joint. Recordings
    are pooled: each restarts the filter, their error sums add up.
    """
    if not series:
        raise ValueError("need at least one recording")
    n_joints = series[0].y.shape[1]
    if any(s.y.shape[1] != n_joints for s in series):
        raise ValueError("all recordings must have the same joints")
    a = np.atleast_1d(np.asarray(alpha, dtype=np.float64))
    g = np.atleast_1d(np.asarray(gamma, dtype=np.float64))
    a, g = np.broadcast_arrays(a, g)
    if a.ndim == 1:
        a, g = a[None, :], g[None, :]
    if a.ndim != 2 or a.shape[0] not in (1, n_joints):
        raise ValueError(f"alpha/gamma must be (P,) or ({n_joints}, P), got {a.shape}")
    if np.any(a < 0) or np.any(a > 1) or np.any(g < 0) or np.any(g > 1):
        raise ValueError("alpha and gamma must lie in [0, 1]")
    p = a.shape[1]
    block = max(1, _BLOCK_ELEMENTS // (3 * p))
    total = sum(s.y.shape[0] for s in series) * -(-n_joints // block)
    done = 0
    out = {k: np.zeros((n_joints, p)) for k in ("fc", "jk")}
    counts = {k: np.zeros(n_joints, dtype=np.int64) for k in ("meas", "fc", "jk")}
    for j0 in range(0, n_joints, block):
        js = slice(j0, min(j0 + block, n_joints))
        nj = js.stop - js.start
        aj = (a if a.shape[0] == 1 else a[js])[:, None, :]
        gj = (g if g.shape[0] == 1 else g[js])[:, None, :]
        blk = _Block(aj, gj, nj, max_gap, with_jerk)
        for s in series:
            blk.restart_all()
            t_prev = -np.inf
            for i in range(s.y.shape[0]):
                ti = float(s.t[i])
                if ti < t_prev:
                    blk.restart_all()
                t_prev = ti
                blk.step(ti, s.y[i, js], s.valid[i, js])
                done += 1
                if progress is not None and done % 50 == 0:
                    progress(done, total)
        out["fc"][js] = blk.fc
        out["jk"][js] = blk.jk
        counts["meas"][js] = blk.n_meas
        counts["fc"][js] = blk.n_fc
        counts["jk"][js] = blk.n_jk
    if progress is not None:
        progress(total, total)
    return Criteria(out["fc"], out["jk"], counts["meas"], counts["fc"], counts["jk"],
                    np.broadcast_to(a, (n_joints, p)))


@dataclass(frozen=True)
class Optimum:
    """A (alpha, gamma) choice and its criterion value."""

    alpha: float
    gamma: float
    value: float

    def as_dict(self, key: str = "mse") -> dict[str, float]:
        return {"alpha": self.alpha, "gamma": self.gamma, key: self.value}


def grid_minimum(values: np.ndarray, alphas: np.ndarray, gammas: np.ndarray,
                 box: tuple[tuple[float, float], tuple[float, float]] | None = None) -> Optimum:
    """Smallest entry of an (A, G) map, over the whole grid or inside box ((a_lo, a_hi),
    (g_lo, g_hi)) (bounds inclusive, with a little slack for float grid points)."""
    v = np.asarray(values, dtype=np.float64)
    if box is not None:
        (alo, ahi), (glo, ghi) = box
        eps = 1e-9
        ma = (alphas >= alo - eps) & (alphas <= ahi + eps)
        mg = (gammas >= glo - eps) & (gammas <= ghi + eps)
        if not ma.any() or not mg.any():
            raise ValueError(f"box {box} contains no grid point")
        v = np.where(ma[:, None] & mg[None, :], v, np.inf)
    ia, ig = np.unravel_index(int(np.argmin(v)), v.shape)
    return Optimum(float(alphas[ia]), float(gammas[ig]), float(v[ia, ig]))


@dataclass(frozen=True)
class GridResult:
    """Criterion maps over the grid: arrays (J, A, G) for joints ``joints``."""

    joints: tuple[str, ...]
    alphas: np.ndarray
    gammas: np.ndarray
    smoothed_mse: np.ndarray
    forecast_mse: np.ndarray
    jerk_ms: np.ndarray | None
    n_measured: np.ndarray


def tune_grid(series: Sequence[Series], joints: Sequence[int] | None = None, *,
              alphas: np.ndarray | None = None, gammas: np.ndarray | None = None,
              max_gap: float = DEFAULT_MAX_GAP, with_jerk: bool = True,
              joint_names: Sequence[str] = KINECT_JOINTS,
              progress: Callable[[int, int], None] | None = None) -> GridResult:
    """Evaluate the (alpha, gamma) grid for the selected joint indices (default: all)."""
    alphas = grid_values() if alphas is None else np.asarray(alphas, dtype=np.float64)
    gammas = grid_values() if gammas is None else np.asarray(gammas, dtype=np.float64)
    n_all = series[0].y.shape[1]
    idx = list(range(n_all)) if joints is None else [int(j) for j in joints]
    sub = [Series(s.t, s.y[:, idx], s.valid[:, idx]) for s in series]
    aa, gg = np.meshgrid(alphas, gammas, indexing="ij")
    crit = evaluate(sub, aa.ravel(), gg.ravel(), max_gap=max_gap, with_jerk=with_jerk,
                    progress=progress)
    shape = (len(idx), alphas.size, gammas.size)
    return GridResult(
        joints=tuple(joint_names[j] for j in idx), alphas=alphas, gammas=gammas,
        smoothed_mse=crit.smoothed_mse.reshape(shape),
        forecast_mse=crit.forecast_mse.reshape(shape),
        jerk_ms=crit.jerk_ms.reshape(shape) if with_jerk else None,
        n_measured=crit.n_measured)


def optimise_balanced(series: Sequence[Series], joint: int, *,
                      weight: float = DEFAULT_JERK_WEIGHT, x0: tuple[float, float] = (0.3, 0.85),
                      bounds: tuple[float, float] = (GRID_LO, GRID_HI),
                      max_gap: float = DEFAULT_MAX_GAP) -> Optimum:
    """Minimise forecast_mse + weight * jerk for one joint with bounded L-BFGS-B from x0."""
    sub = [Series(s.t, s.y[:, [joint]], s.valid[:, [joint]]) for s in series]

    def objective(x: np.ndarray) -> float:
        c = evaluate(sub, np.array([x[0]]), np.array([x[1]]), max_gap=max_gap)
        return float(c.balanced(weight)[0, 0])

    x0a = np.clip(np.asarray(x0, dtype=np.float64), *bounds)
    f0 = objective(x0a)
    if not f0 > 0.0:
        return Optimum(float(x0a[0]), float(x0a[1]), f0)  # nothing to improve (no data)
    # Scaled to 1 at the start: the raw objective (~1e-4 m^2) would trip the gradient
    # tolerance at once.
    res = optimize.minimize(lambda x: objective(x) / f0, x0a, method="L-BFGS-B",
                            bounds=[bounds, bounds], options={"eps": 1e-6})
    value = float(res.fun) * f0
    # Keep the start when the optimiser wanders off (it must never make things worse).
    if not np.isfinite(value) or value > f0:
        return Optimum(float(x0a[0]), float(x0a[1]), f0)
    return Optimum(float(res.x[0]), float(res.x[1]), value)


@dataclass(frozen=True)
class JointTuning:
    """Everything the tuner reports for one joint."""

    joint: str
    smoothed_global: Optimum
    smoothed_box: Optimum
    forecast_global: Optimum
    forecast_box: Optimum
    balanced: Optimum
    n_measured: int

    def as_json(self) -> dict[str, object]:
        return {
            "smoothed_mse": {"global": self.smoothed_global.as_dict(),
                             "box": self.smoothed_box.as_dict()},
            "forecast_mse": {"global": self.forecast_global.as_dict(),
                             "box": self.forecast_box.as_dict()},
            "balanced": self.balanced.as_dict("objective"),
            "n_frames": self.n_measured,
        }


def tune(series: Sequence[Series], joints: Sequence[int] | None = None, *,
         box: tuple[tuple[float, float], tuple[float, float]] = DEFAULT_BOX,
         jerk_weight: float = DEFAULT_JERK_WEIGHT, max_gap: float = DEFAULT_MAX_GAP,
         alphas: np.ndarray | None = None, gammas: np.ndarray | None = None,
         joint_names: Sequence[str] = KINECT_JOINTS,
         progress: Callable[[int, int], None] | None = None
         ) -> tuple[list[JointTuning], GridResult]:
    """Grid search for both MSE criteria (global and in the box) and a bounded optimisation of
    the balanced criterion started from its best grid point, per joint."""
    grid = tune_grid(series, joints, alphas=alphas, gammas=gammas, max_gap=max_gap,
                     with_jerk=True, joint_names=joint_names, progress=progress)
    idx = list(range(series[0].y.shape[1])) if joints is None else [int(j) for j in joints]
    results = []
    assert grid.jerk_ms is not None
    for k, j in enumerate(idx):
        bal_map = grid.forecast_mse[k] + jerk_weight * grid.jerk_ms[k]
        start = grid_minimum(bal_map, grid.alphas, grid.gammas)
        bal = optimise_balanced(series, j, weight=jerk_weight, x0=(start.alpha, start.gamma),
                                bounds=(float(grid.alphas[0]), float(grid.alphas[-1])),
                                max_gap=max_gap)
        results.append(JointTuning(
            joint=grid.joints[k],
            smoothed_global=grid_minimum(grid.smoothed_mse[k], grid.alphas, grid.gammas),
            smoothed_box=grid_minimum(grid.smoothed_mse[k], grid.alphas, grid.gammas, box),
            forecast_global=grid_minimum(grid.forecast_mse[k], grid.alphas, grid.gammas),
            forecast_box=grid_minimum(grid.forecast_mse[k], grid.alphas, grid.gammas, box),
            balanced=bal, n_measured=int(grid.n_measured[k])))
    return results, grid
