"""Gaussian mixture regression (thesis §5.2.2, eq. 5.3-5.8), vectorised.

For input dims I (time by default) and output dims O, each state k gives a linear
Gaussian regression (eq. 5.4, 5.5)

    m_k(x) = mu_O,k + S_OI,k S_II,k^-1 (x - mu_I,k),   S'_k = S_OO,k - S_OI,k S_II,k^-1 S_IO,k

mixed with weights beta_k(x) ∝ pi_k N(x; mu_I,k, S_II,k) (eq. 5.6 is the equal-prior
case; the priors are what EM found, so they belong in the weights). The mean is
sum_k beta_k m_k (eq. 5.7). The covariance is, by default, the exact covariance of the
conditional mixture, sum_k beta_k (S'_k + m_k m_k^T) - mu mu^T, which also carries how
far apart the states' predictions are; eq. 5.8, sum_k beta_k^2 S'_k, is available with
``thesis_covariance=True``.

Everything that depends only on the model is computed once in :class:`GMR`; a query is
a handful of array operations over all query points and all states at once, with the
weights normalised in log space so that far outside the data no weight underflows to
0/0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from protocol.arrays import NDArray
from protocol.messages import Trajectory
from services.learner.gmm import GMMParams


class GMR:
    """Regression of the output dims on the input dims of one GMM."""

    def __init__(
        self,
        priors: np.ndarray,
        means: np.ndarray,
        covariances: np.ndarray,
        in_dims: Sequence[int] = (0,),
        out_dims: Sequence[int] | None = None,
    ) -> None:
        priors = np.asarray(priors, dtype=float)
        means = np.asarray(means, dtype=float)
        covs = np.asarray(covariances, dtype=float)
        k, d = means.shape
        if priors.shape != (k,) or covs.shape != (k, d, d):
            raise ValueError(f"inconsistent shapes: priors {priors.shape}, means {means.shape}, "
                             f"covariances {covs.shape}")
        i = np.asarray(in_dims, dtype=int)
        o = (np.setdiff1d(np.arange(d), i) if out_dims is None
             else np.asarray(out_dims, dtype=int))
        if i.size == 0 or o.size == 0 or np.intersect1d(i, o).size or i.max() >= d or o.max() >= d:
            raise ValueError(f"bad input dims {i.tolist()} / output dims {o.tolist()} for D={d}")
        self.in_dims, self.out_dims = i, o
        self.n_states, self.n_in, self.n_out = k, i.size, o.size

        s_ii = covs[:, i[:, None], i]  # (K, nI, nI)
        s_oi = covs[:, o[:, None], i]  # (K, nO, nI)
        s_oo = covs[:, o[:, None], o]  # (K, nO, nO)
        try:
            chol = np.linalg.cholesky(s_ii)
        except np.linalg.LinAlgError:
            raise ValueError("input block of a covariance is not positive definite") from None
        # Regression matrices A_k = S_OI S_II^-1 (eq. 5.4), from a solve, not an inverse.
        a = np.swapaxes(np.linalg.solve(s_ii, np.swapaxes(s_oi, 1, 2)), 1, 2)  # (K, nO, nI)
        self._a = a
        self._b = means[:, o] - np.einsum("koi,ki->ko", a, means[:, i])  # m_k(x) = b_k + A_k x
        cond = s_oo - a @ np.swapaxes(s_oi, 1, 2)  # eq. 5.5
        cond = 0.5 * (cond + np.swapaxes(cond, 1, 2))
        self._cond_flat = cond.reshape(k, -1)  # (K, nO*nO) for one matmul with the weights
        self._mu_in = means[:, i]  # (K, nI)
        self._chol_inv = np.linalg.inv(chol)  # (K, nI, nI), whitening of the input block
        with np.errstate(divide="ignore"):  # a zero prior is a state that never speaks
            log_pi = np.log(priors)
        self._log_norm = (log_pi - 0.5 * self.n_in * math.log(2 * math.pi)
                          - np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1))
        if self.n_in == 1:
            # The common case (conditioning on time) as plain broadcasting: (N, K).
            self._mu_t = self._mu_in[:, 0]
            self._inv_sd = self._chol_inv[:, 0, 0]
            self._a_t = a[:, :, 0]  # (K, nO)

    @classmethod
    def from_params(cls, params: GMMParams, in_vars: Sequence[str] = ("t",)) -> GMR:
        """From fitted parameters, conditioning on the named variables."""
        variables = list(params.variables)
        try:
            in_dims = [variables.index(v) for v in in_vars]
        except ValueError:
            raise ValueError(f"input variables {list(in_vars)} not all in {variables}") from None
        return cls(params.priors, params.means, params.covariances, in_dims)

    # ------------------------------------------------------------------ queries

    def _inputs(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.ndim == 1 and self.n_in == 1:
            x = x[:, None]
        if x.ndim != 2 or x.shape[1] != self.n_in:
            raise ValueError(f"queries must have shape (N, {self.n_in}), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError("queries contain NaN or inf")
        return x

    def _weights(self, x: np.ndarray) -> np.ndarray:
        if self.n_states == 1:
            return np.ones((x.shape[0], 1))  # one state is responsible for everything
        if self.n_in == 1:
            lw = x - self._mu_t  # (N, K); in place from here on, these arrays are small
            lw *= self._inv_sd
            lw *= lw
        else:
            z = np.einsum("kij,nkj->nki", self._chol_inv, x[:, None, :] - self._mu_in)
            lw = np.einsum("nki,nki->nk", z, z)
        lw *= -0.5
        lw += self._log_norm
        lw -= lw.max(axis=1, keepdims=True)  # log-sum-exp: the largest weight is exp(0)
        w = np.exp(lw, out=lw)
        w /= w.sum(axis=1, keepdims=True)
        return w

    def weights(self, x: np.ndarray) -> np.ndarray:
        """beta_k(x) for every query (rows) and state (columns); rows sum to 1."""
        return self._weights(self._inputs(x))

    def predict(
        self, x: np.ndarray, *, covariance: bool = True, thesis_covariance: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Conditional mean (N, nO) and, if asked, covariance (N, nO, nO) at queries ``x``
        ((N,) or (N, nI))."""
        x = self._inputs(x)
        n = x.shape[0]
        w = self._weights(x)  # (N, K)
        if self.n_in == 1:
            # sum_k w_k (b_k + a_k t) as two small matrix products, no (N, K, nO) temporary.
            mean = w @ self._b + (w * x) @ self._a_t
        else:
            m = self._b + np.einsum("koi,ni->nko", self._a, x)  # (N, K, nO)
            mean = np.einsum("nk,nko->no", w, m)
        if not covariance:
            return mean, None
        if thesis_covariance:
            cov = ((w * w) @ self._cond_flat).reshape(n, self.n_out, self.n_out)  # eq. 5.8
            return mean, cov
        if self.n_in == 1:
            m = x[:, :, None] * self._a_t
            m += self._b
        # Law of total covariance, the spread term taken about the mixture mean
        # (sum_k w_k d_k d_k^T, d_k = m_k - mean) so that nothing large cancels.
        dev = m
        dev -= mean[:, None, :]
        cov = (w @ self._cond_flat).reshape(n, self.n_out, self.n_out)
        cov += np.swapaxes(dev * w[:, :, None], 1, 2) @ dev
        return mean, cov


def regress(
    params: GMMParams,
    times: np.ndarray,
    *,
    covariance: bool = True,
    thesis_covariance: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """One-shot GMR on time (the variable named ``t``) for a GMMParams."""
    return GMR.from_params(params).predict(
        times, covariance=covariance, thesis_covariance=thesis_covariance
    )


def to_trajectory(
    skill: str, arm: str, joint_names: Sequence[str], times: np.ndarray, means: np.ndarray,
    covariances: np.ndarray | None = None,
) -> Trajectory:
    """The wire message for a regressed trajectory."""
    return Trajectory(
        skill=skill, arm=arm, joint_names=list(joint_names), times=NDArray.of(times, "<f8"),
        means=NDArray.of(means, "<f8"),
        covariances=None if covariances is None else NDArray.of(covariances, "<f8"),
    )
