"""Imitation metrics (thesis §2.5, eq. 2.8-2.10).

Trajectories are arrays of shape (T, d): T time steps of a d-dimensional position
(joint angles here). ``demos`` is a sequence of such arrays or one (M, T, d) array.

* M1 (eq. 2.9): (1 / MT) sum_m sum_t ||x'_t - x_{m,t}||. The thesis (after Calinon)
  calls it an RMS error; as written it is the mean Euclidean distance, and that is
  what is computed. The demos must be on the reproduction's time grid (resample first).
* M2: M1 after aligning each demo with the reproduction by dynamic time warping: the
  mean distance along the optimal warping path, averaged over the demos. Demos may
  have any length; on the reproduction's grid (as for M1) M2 <= M1, since the
  diagonal is one of the paths DTW considers.
* M3 (eq. 2.10): mean norm of the third time derivative (jerk; the text says the
  derivative of the acceleration). Taken by third divided differences, exact for
  cubics on any time grid, so the mean runs over T - 3 values. Its unit follows the
  time axis: on normalised time it is rad per (duration)^3.
* H (eq. 2.8): sum over blocks (joint angles, hand path, hand-object vectors) and time
  of (x - x̂)^T W (x - x̂).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _as_traj(x: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] == 0:
        raise ValueError(f"{name} must be a (T, d) array, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _as_demos(demos: Sequence[np.ndarray] | np.ndarray, d: int) -> list[np.ndarray]:
    out = [_as_traj(m, f"demo {i}") for i, m in enumerate(demos)]
    if not out:
        raise ValueError("no demonstrations given")
    for i, m in enumerate(out):
        if m.shape[1] != d:
            raise ValueError(f"demo {i} has {m.shape[1]} dimensions, the reproduction {d}")
    return out


def m1(repro: np.ndarray, demos: Sequence[np.ndarray] | np.ndarray) -> float:
    """Mean distance between the reproduction and each demo at the same time steps."""
    x = _as_traj(repro, "reproduction")
    ds = _as_demos(demos, x.shape[1])
    for i, m in enumerate(ds):
        if m.shape[0] != x.shape[0]:
            raise ValueError(f"demo {i} has {m.shape[0]} steps, the reproduction {x.shape[0]}; "
                             "resample it to the same grid")
    return float(np.mean([np.linalg.norm(x - m, axis=1).mean() for m in ds]))


def dtw(a: np.ndarray, b: np.ndarray) -> tuple[float, np.ndarray]:
    """Dynamic time warping of (N, d) against (M, d) with Euclidean step cost.

    Returns the total cost of the optimal path and the path as a (L, 2) index array,
    from (0, 0) to (N-1, M-1). O(N*M) time and memory, one numpy pass per row.
    """
    a, b = _as_traj(a, "a"), _as_traj(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"dimensions differ: {a.shape[1]} and {b.shape[1]}")
    n, m = a.shape[0], b.shape[0]
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)  # (N, M)
    acc = np.empty((n, m))
    acc[0] = np.cumsum(cost[0])
    for i in range(1, n):
        prev = acc[i - 1]
        # Arriving from above or diagonally needs only the previous row ...
        best = np.empty(m)
        best[0] = prev[0]
        np.minimum(prev[1:], prev[:-1], out=best[1:])
        step = best + cost[i]
        # ... arriving from the left is a running minimum along the row:
        # acc[i, j] = min_{k <= j} (step[k] + cost[i, k+1 .. j]) = c_j + min_{k<=j}(step_k - c_k)
        # with c the cumulative row cost.
        c = np.cumsum(cost[i])
        acc[i] = c + np.minimum.accumulate(step - c)
    # Walk back from the end, choosing the predecessor that the recurrence used.
    path = [(n - 1, m - 1)]
    i, j = n - 1, m - 1
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            moves = ((i - 1, j - 1), (i - 1, j), (i, j - 1))
            i, j = min(moves, key=lambda ij: acc[ij])
        path.append((i, j))
    return float(acc[-1, -1]), np.array(path[::-1], dtype=int)


def m2(repro: np.ndarray, demos: Sequence[np.ndarray] | np.ndarray) -> float:
    """M1 after DTW alignment: mean distance along each optimal path, averaged over demos."""
    x = _as_traj(repro, "reproduction")
    ds = _as_demos(demos, x.shape[1])
    vals = []
    for m in ds:
        _, path = dtw(x, m)
        vals.append(np.linalg.norm(x[path[:, 0]] - m[path[:, 1]], axis=1).mean())
    return float(np.mean(vals))


def jerk(x: np.ndarray, times: np.ndarray | None = None) -> np.ndarray:
    """Third derivative by third divided differences, shape (T - 3, d).

    ``times`` defaults to unit steps. 6 * f[t_i, .., t_{i+3}] equals the third derivative
    of any cubic through the four points, on any grid.
    """
    y = _as_traj(x, "trajectory")
    t = np.arange(y.shape[0], dtype=float) if times is None else np.asarray(times, dtype=float)
    if t.shape != (y.shape[0],):
        raise ValueError(f"times of shape {t.shape} do not match {y.shape[0]} steps")
    if y.shape[0] < 4:
        raise ValueError(f"need at least 4 steps for a third derivative, got {y.shape[0]}")
    if (np.diff(t) <= 0).any():
        raise ValueError("times must increase")
    dd = y
    for order in (1, 2, 3):
        dd = (dd[1:] - dd[:-1]) / (t[order:] - t[:-order])[:, None]
    return 6.0 * dd


def m3(repro: np.ndarray, times: np.ndarray | None = None) -> float:
    """Mean norm of the jerk of the reproduction (eq. 2.10)."""
    return float(np.linalg.norm(jerk(repro, times), axis=1).mean())


def final_position_error(
    repro: np.ndarray, demos: Sequence[np.ndarray] | np.ndarray
) -> tuple[float, list[float]]:
    """Distance between the reproduction's last point and each demo's; (mean, per demo)."""
    x = _as_traj(repro, "reproduction")
    ds = _as_demos(demos, x.shape[1])
    errs = [float(np.linalg.norm(x[-1] - m[-1])) for m in ds]
    return float(np.mean(errs)), errs


def weighted_distance(candidate: np.ndarray, reference: np.ndarray, weights: np.ndarray) -> float:
    """sum_t (x_t - x̂_t)^T W_t (x_t - x̂_t) (eq. 2.7 per step, summed over time).

    ``weights`` is a (d,) diagonal, a (d, d) matrix for every step, or (T, d, d) per step.
    """
    x, r = _as_traj(candidate, "candidate"), _as_traj(reference, "reference")
    if x.shape != r.shape:
        raise ValueError(f"candidate {x.shape} and reference {r.shape} differ")
    e = x - r
    w = np.asarray(weights, dtype=float)
    t, d = x.shape
    if w.shape == (d,):
        return float(np.einsum("td,d,td->", e, w, e))
    if w.shape == (d, d):
        return float(np.einsum("ti,ij,tj->", e, w, e))
    if w.shape == (t, d, d):
        return float(np.einsum("ti,tij,tj->", e, w, e))
    raise ValueError(f"weights must be ({d},), ({d}, {d}) or ({t}, {d}, {d}), got {w.shape}")


def similarity_h(
    blocks: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
) -> float:
    """Generic similarity H (eq. 2.8): the weighted distances of every
    (candidate, reference, weights) block summed, e.g. joint angles, hand path and
    hand-object vectors. Lower is more similar."""
    if not blocks:
        raise ValueError("no blocks given")
    return float(sum(weighted_distance(c, r, w) for c, r, w in blocks))


def summary(
    repro: np.ndarray, times: np.ndarray, demos_on_grid: Sequence[np.ndarray],
    demos_raw: Sequence[np.ndarray] | None = None,
) -> dict[str, float]:
    """M1, M2, M3 and the final-position error as one dict (M2 on the raw demos if given)."""
    mean_final, _ = final_position_error(repro, demos_on_grid)
    return {
        "M1": m1(repro, demos_on_grid),
        "M2": m2(repro, demos_raw if demos_raw is not None else demos_on_grid),
        "M3": m3(repro, times),
        "final_position_error": mean_final,
    }
