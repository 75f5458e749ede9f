"""Model plots (thesis Fig. 5.9, 5.16): per joint against time, the demonstrations, the
GMM states as two-sigma ellipses in (t, q_j) and the GMR mean with a two-sigma band.

Headless: the figure is drawn with the Agg canvas directly, pyplot is never imported,
so nothing depends on (or changes) a global backend.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse

from services.learner.gmm import GMMParams
from services.learner.gmr import GMR

N_SIGMA = 2.0


def _ellipse(mean: np.ndarray, cov: np.ndarray, n_sigma: float, **kw: object) -> Ellipse:
    """The n-sigma contour of a 2-D Gaussian as a patch."""
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0.0, None)
    angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))  # of the major axis
    width, height = 2 * n_sigma * math.sqrt(vals[1]), 2 * n_sigma * math.sqrt(vals[0])
    return Ellipse((float(mean[0]), float(mean[1])), width, height, angle=angle, **kw)


def plot_model(
    path: str | os.PathLike[str],
    params: GMMParams,
    demos: Sequence[np.ndarray] = (),
    *,
    n_points: int = 200,
    thesis_covariance: bool = False,
    title: str = "",
    time_label: str = "t",
) -> Path:
    """Write one PNG with a subplot per joint; ``demos`` are (T, 1 + n) arrays [t, q]."""
    path = Path(path)
    joints = list(params.variables[1:])
    n = len(joints)
    g = GMR.from_params(params, (params.variables[0],))
    t_lo = min([float(params.means[:, 0].min())] + [float(d[0, 0]) for d in demos])
    t_hi = max([float(params.means[:, 0].max())] + [float(d[-1, 0]) for d in demos])
    t = np.linspace(t_lo, t_hi, n_points)
    mean, cov = g.predict(t, thesis_covariance=thesis_covariance)
    assert cov is not None
    sd = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))

    ncols = 1 if n == 1 else 2
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(6.0 * ncols, 2.6 * nrows + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    cov_name = "eq. 5.8" if thesis_covariance else "mixture"
    for j, (ax, name) in enumerate(zip(axes, joints, strict=False)):
        col = j + 1
        for i, d in enumerate(demos):
            ax.plot(d[:, 0], d[:, col], color="0.6", lw=0.8,
                    label="demonstrations" if i == 0 else None)
        for k in range(params.n_states):
            sub = params.covariances[k][np.ix_([0, col], [0, col])]
            ax.add_patch(_ellipse(params.means[k, [0, col]], sub, N_SIGMA, facecolor="tab:red",
                                  alpha=0.25, edgecolor="tab:red", lw=0.8,
                                  label=f"GMM states ({N_SIGMA:g}σ)" if k == 0 else None))
        ax.fill_between(t, mean[:, j] - N_SIGMA * sd[:, j], mean[:, j] + N_SIGMA * sd[:, j],
                        color="tab:green", alpha=0.25,
                        label=f"GMR ±{N_SIGMA:g}σ ({cov_name})")
        ax.plot(t, mean[:, j], color="tab:green", lw=1.8, label="GMR mean")
        ax.set_title(name)
        ax.set_xlabel(time_label)
        ax.set_ylabel("angle (rad)")
        ax.grid(True, lw=0.3)
        ax.autoscale_view()
    for ax in axes[n:]:
        ax.set_visible(False)
    axes[0].legend(loc="best", fontsize="small")
    fig.suptitle(title or f"GMM ({params.n_states} states) and GMR over {len(demos)} demonstrations")
    fig.savefig(path, dpi=100)
    return path
