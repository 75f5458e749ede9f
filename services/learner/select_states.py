"""Choosing the number of GMM states (thesis §5.3.3, Fig. 5.11-5.15).

For each K the model is fitted and scored: log-likelihood and BIC of the fit, M1
(accuracy of the GMR mean against the demos) and M3 (jerk of the GMR mean, i.e. lack of
smoothness) and the time GMR takes. The table shows the thesis' trade-off: more states
follow the demos more closely (M1 falls) and the reproduction gets less smooth (M3 rises).
``auto`` takes the K of least BIC.

A caution the table makes visible: demonstrations are curves, so a state that covers a
short piece of one is nearly flat in some directions and the likelihood keeps growing
with K until ``reg_covar`` stops it; BIC then tends to the largest K tried. The
``tradeoff`` criterion is the alternative: the smallest K whose M1 is within
``tolerance`` (relative) of the best M1 in the table.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from services.learner import metrics
from services.learner.gmm import DEFAULT_STATES, REG_COVAR, GMMParams, fit_gmm
from services.learner.gmr import GMR
from services.learner.resample import Stacked

MAX_STATES = 20
Criterion = Literal["bic", "tradeoff"]


@dataclass(frozen=True)
class StateScore:
    """One row of the selection table."""

    n_states: int
    log_likelihood: float
    bic: float
    m1: float
    m3: float
    gmr_ms: float
    converged: bool
    n_iter: int


@dataclass(frozen=True)
class Selection:
    best: int
    criterion: str
    scores: tuple[StateScore, ...]
    models: dict[int, GMMParams]

    @property
    def model(self) -> GMMParams:
        return self.models[self.best]

    def table(self) -> str:
        """A fixed-width table, one row per K, the chosen row marked with ``*``."""
        head = (f"{'K':>3} {'log-lik':>12} {'BIC':>12} {'M1':>10} {'M3':>12} "
                f"{'GMR ms':>8} {'iter':>5} conv")
        lines = [head, "-" * len(head)]
        for s in self.scores:
            mark = "*" if s.n_states == self.best else " "
            lines.append(
                f"{s.n_states:>3} {s.log_likelihood:>12.5g} {s.bic:>12.5g} {s.m1:>10.4g} "
                f"{s.m3:>12.4g} {s.gmr_ms:>8.3f} {s.n_iter:>5} {'yes' if s.converged else 'no'}"
                f" {mark}"
            )
        lines.append(f"chosen K = {self.best} (by {self.criterion})")
        return "\n".join(lines)


def _time_gmr(g: GMR, t: np.ndarray, repeats: int = 20) -> float:
    """Best-of time (ms) of a full GMR (mean and covariance) over ``t``."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        g.predict(t)
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def score(stacked: Stacked, params: GMMParams) -> StateScore:
    """Score one fitted model against the demos it was fitted to."""
    demos = stacked.demos()  # (M, T, 1 + n)
    g = GMR.from_params(params)
    # Time grid: the first demo's (all demos share it on normalised time).
    t = demos[0, :, 0]
    mean, _ = g.predict(t, covariance=False)
    if stacked.time_basis == "normalised":
        m1 = metrics.m1(mean, demos[:, :, 1:])
    else:
        # Real time: each demo on its own grid; compare to GMR at the demo's own times.
        m1 = float(np.mean([metrics.m1(g.predict(d[:, 0], covariance=False)[0], [d[:, 1:]])
                            for d in demos]))
    return StateScore(
        n_states=params.n_states, log_likelihood=params.fit.log_likelihood, bic=params.fit.bic,
        m1=m1, m3=metrics.m3(mean, t), gmr_ms=_time_gmr(g, t), converged=params.fit.converged,
        n_iter=params.fit.n_iter,
    )


def select_states(
    stacked: Stacked,
    candidates: Sequence[int] | None = None,
    *,
    criterion: Criterion = "bic",
    tolerance: float = 0.1,
    seed: int = 0,
    reg_covar: float = REG_COVAR,
) -> Selection:
    """Fit every K in ``candidates`` (default 1..20, capped by the number of rows) and pick one."""
    n_rows = stacked.data.shape[0]
    ks = list(candidates) if candidates is not None else list(range(1, MAX_STATES + 1))
    ks = [k for k in ks if 1 <= k <= n_rows]
    if not ks:
        raise ValueError(f"no candidate state count fits {n_rows} data rows")
    models, scores = {}, []
    for k in ks:
        p = fit_gmm(stacked.data, stacked.variables, k, seed=seed, reg_covar=reg_covar)
        models[k] = p
        scores.append(score(stacked, p))
    if criterion == "bic":
        best = min(scores, key=lambda s: s.bic).n_states
    elif criterion == "tradeoff":
        floor = min(s.m1 for s in scores)
        best = min(s.n_states for s in scores if s.m1 <= floor * (1 + tolerance) + 1e-12)
    else:
        raise ValueError(f"unknown criterion {criterion!r}")
    return Selection(best=best, criterion=criterion, scores=tuple(scores), models=models)


__all__ = ["DEFAULT_STATES", "MAX_STATES", "Selection", "StateScore", "score", "select_states"]
