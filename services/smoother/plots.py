"""Figures for the smoother: raw vs smoothed (thesis Fig. 4.9-4.10) and MSE maps (Fig. 4.11).

Uses matplotlib's object API with the Agg canvas, so it never needs a display and never
changes the global backend of a caller.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from services.smoother.holt import DEFAULT_MAX_GAP, smooth_recording
from services.smoother.tune import DEFAULT_BOX, DEFAULT_JERK_WEIGHT, GridResult, grid_minimum

ALPHA_SET = (0.10, 0.30, 0.80)  # Fig. 4.9, gamma fixed at 0.85
GAMMA_SET = (0.65, 0.75, 0.85)  # Fig. 4.10, alpha fixed at 0.30


def _save(fig: Figure, path: str | os.PathLike[str]) -> str:
    FigureCanvasAgg(fig)
    fig.savefig(os.fspath(path), dpi=110)
    return os.fspath(path)


def plot_smoothing(path: str | os.PathLike[str], t: np.ndarray, y: np.ndarray,
                   states: np.ndarray | None = None, *,
                   params: Sequence[tuple[float, float]] = tuple((a, 0.85) for a in ALPHA_SET),
                   title: str = "", max_gap: float = DEFAULT_MAX_GAP) -> str:
    """Raw vs smoothed x, y, z of one joint (``y`` (T, 3), states (T,)) for each (alpha,
    gamma) in ``params``; one panel per axis."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if y.shape != (t.shape[0], 3):
        raise ValueError(f"want y of shape ({t.shape[0]}, 3), got {y.shape}")
    st = None if states is None else np.asarray(states).reshape(-1, 1)
    fig = Figure(figsize=(9, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for k, ax in enumerate(axes):
        ax.plot(t, y[:, k], color="0.2", lw=0.8, marker=".", ms=3, label="raw")
        ax.set_ylabel(f"{'xyz'[k]} (m)")
    for a, g in params:
        s, _ = smooth_recording(t, y[:, None, :], st, alpha=a, gamma=g, max_gap=max_gap)
        for k, ax in enumerate(axes):
            ax.plot(t, s[:, 0, k], lw=1.2, label=f"alpha={a:.2f}, gamma={g:.2f}")
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("t (s)")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_mse_maps(path: str | os.PathLike[str], grid: GridResult,
                  joints: Sequence[str] | None = None, *,
                  box: tuple[tuple[float, float], tuple[float, float]] = DEFAULT_BOX,
                  jerk_weight: float = DEFAULT_JERK_WEIGHT) -> str:
    """Heat maps over (alpha, gamma), one row per joint: smoothed_mse, forecast_mse and the
    balanced objective (log colour scale), with global minima (x), box minima (+) and the box."""
    names = list(grid.joints if joints is None else joints)
    if not names:
        raise ValueError("no joints to plot")
    cols = ["smoothed_mse", "forecast_mse", "balanced"]
    fig = Figure(figsize=(13, 3.6 * len(names)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(names), 3))
    a, g = grid.alphas, grid.gammas
    extent = (g[0], g[-1], a[0], a[-1])
    for r, name in enumerate(names):
        k = grid.joints.index(name)
        maps = [grid.smoothed_mse[k], grid.forecast_mse[k]]
        maps.append(maps[1] + jerk_weight * grid.jerk_ms[k] if grid.jerk_ms is not None
                    else np.full_like(maps[1], np.nan))
        for c, (label, m) in enumerate(zip(cols, maps, strict=True)):
            ax = axes[r, c]
            pos = m[np.isfinite(m) & (m > 0)]
            if pos.size == 0:
                ax.set_axis_off()
                continue
            img = ax.imshow(m, origin="lower", aspect="auto", extent=extent,
                            norm=LogNorm(vmin=pos.min(), vmax=pos.max()), cmap="viridis")
            fig.colorbar(img, ax=ax, label="m$^2$")
            glob = grid_minimum(m, a, g)
            inbox = grid_minimum(m, a, g, box)
            ax.plot(glob.gamma, glob.alpha, "rx", ms=9,
                    label=f"min {glob.value:.2e} @ a={glob.alpha:.3f}, g={glob.gamma:.3f}")
            ax.plot(inbox.gamma, inbox.alpha, "w+", ms=11,
                    label=f"box {inbox.value:.2e} @ a={inbox.alpha:.3f}, g={inbox.gamma:.3f}")
            (alo, ahi), (glo, ghi) = box
            ax.add_patch(Rectangle((glo, alo), ghi - glo, ahi - alo, fill=False, ec="w", ls="--"))
            ax.set_title(f"{name}: {label}" + (f" (w={jerk_weight:g})" if c == 2 else ""),
                         fontsize=10)
            ax.set_xlabel("gamma")
            ax.set_ylabel("alpha")
            ax.legend(fontsize=7, loc="lower left")
    return _save(fig, path)
