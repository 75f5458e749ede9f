"""Vectorised GMR against the equations (thesis eq. 5.3-5.8) written out one query and one
state at a time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.learner.gmm import GMMParams
from services.learner.gmr import GMR, regress, to_trajectory


def _random_model(k: int, d: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(k, d, d))
    covs = a @ np.swapaxes(a, 1, 2) / d + 0.05 * np.eye(d)
    means = rng.normal(size=(k, d))
    means[:, 0] = np.sort(rng.uniform(0, 1, k))
    priors = rng.uniform(0.1, 1.0, k)
    return priors / priors.sum(), means, covs


def _direct(priors, means, covs, x, in_dims, out_dims, thesis=False):
    """The equations literally: a loop over queries, a loop over states, explicit inverses."""
    i, o = list(in_dims), list(out_dims)
    ni = len(i)
    mus, sigmas = [], []
    for xq in x:
        xq = np.atleast_1d(xq)
        p, xi, sig = [], [], []
        for k in range(len(priors)):
            mu_t, mu_s = means[k, i], means[k, o]
            s_t = covs[k][np.ix_(i, i)]
            s_st = covs[k][np.ix_(o, i)]
            s_ts = covs[k][np.ix_(i, o)]
            s_s = covs[k][np.ix_(o, o)]
            inv = np.linalg.inv(s_t)
            diff = xq - mu_t
            dens = math.exp(-0.5 * diff @ inv @ diff) / math.sqrt(
                (2 * math.pi) ** ni * np.linalg.det(s_t))
            p.append(priors[k] * dens)
            xi.append(mu_s + s_st @ inv @ diff)  # eq. 5.4
            sig.append(s_s - s_st @ inv @ s_ts)  # eq. 5.5
        beta = np.array(p) / sum(p)  # eq. 5.6 with priors
        mean = sum(b * v for b, v in zip(beta, xi, strict=True))  # eq. 5.7
        if thesis:
            cov = sum(b * b * s for b, s in zip(beta, sig, strict=True))  # eq. 5.8
        else:
            cov = sum(b * (s + np.outer(v, v)) for b, v, s in zip(beta, xi, sig, strict=True))
            cov = cov - np.outer(mean, mean)
        mus.append(mean)
        sigmas.append(cov)
    return np.array(mus), np.array(sigmas)


@pytest.mark.parametrize(("k", "d"), [(1, 2), (3, 4), (7, 8), (20, 8)])
@pytest.mark.parametrize("thesis", [False, True])
def test_matches_direct_equations_on_time(k: int, d: int, thesis: bool) -> None:
    priors, means, covs = _random_model(k, d, seed=k * 100 + d)
    x = np.linspace(-0.2, 1.2, 37)
    g = GMR(priors, means, covs)
    mean, cov = g.predict(x, thesis_covariance=thesis)
    want_mean, want_cov = _direct(priors, means, covs, x, [0], range(1, d), thesis)
    np.testing.assert_allclose(mean, want_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(cov, want_cov, rtol=1e-9, atol=1e-9)
    mean_only, none = g.predict(x, covariance=False)
    assert none is None
    np.testing.assert_allclose(mean_only, want_mean, rtol=1e-9, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    k=st.integers(1, 12),
    d=st.integers(3, 7),
    seed=st.integers(0, 2**31),
    two_inputs=st.booleans(),
    thesis=st.booleans(),
)
def test_matches_direct_equations_random(k, d, seed, two_inputs, thesis) -> None:
    """Any model, one or two input dims (the general einsum path), either covariance."""
    priors, means, covs = _random_model(k, d, seed)
    in_dims = [0, 2] if two_inputs else [1]
    out_dims = [j for j in range(d) if j not in in_dims]
    rng = np.random.default_rng(seed + 1)
    x = means[rng.integers(0, k, 15)][:, in_dims] + 0.5 * rng.normal(size=(15, len(in_dims)))
    g = GMR(priors, means, covs, in_dims)
    mean, cov = g.predict(x, thesis_covariance=thesis)
    want_mean, want_cov = _direct(priors, means, covs, x, in_dims, out_dims, thesis)
    np.testing.assert_allclose(mean, want_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(cov, want_cov, rtol=1e-9, atol=1e-9)
    w = g.weights(x)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)


def test_one_state_is_linear_regression() -> None:
    """K = 1: GMR is the conditional Gaussian, i.e. least squares of q on t (with intercept)
    and a constant covariance, the residual covariance."""
    rng = np.random.default_rng(3)
    t = rng.uniform(0, 2, 400)
    q = np.stack([1.5 * t - 0.3, -0.7 * t + 2.0, 0.2 * t], axis=1) + 0.05 * rng.normal(size=(400, 3))
    data = np.column_stack([t, q])
    mu = data.mean(axis=0)
    cov = np.cov(data, rowvar=False, bias=True)
    g = GMR(np.array([1.0]), mu[None], cov[None])
    x = np.linspace(-1, 3, 11)
    mean, var = g.predict(x)
    design = np.column_stack([np.ones_like(t), t])
    coef, *_ = np.linalg.lstsq(design, q, rcond=None)
    np.testing.assert_allclose(mean, np.column_stack([np.ones_like(x), x]) @ coef, atol=1e-9)
    resid = q - design @ coef
    np.testing.assert_allclose(var, np.broadcast_to(resid.T @ resid / len(t), var.shape), atol=1e-9)


def test_far_outside_the_data_no_nan() -> None:
    priors, means, covs = _random_model(5, 8, seed=9)
    g = GMR(priors, means, covs)
    x = np.array([-1e6, -1e3, -50.0, 50.0, 1e3, 1e6])
    mean, cov = g.predict(x)
    w = g.weights(x)
    assert np.isfinite(mean).all() and np.isfinite(cov).all() and np.isfinite(w).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    # Far out one state takes all the weight (the one whose input Gaussian decays slowest).
    assert (w.max(axis=1) > 1 - 1e-12).all()
    # ... and the regression is that state's line.
    k = int(np.argmax(w[-1]))
    single = GMR(np.array([1.0]), means[k : k + 1], covs[k : k + 1])
    np.testing.assert_allclose(mean[-1], single.predict(x[-1:])[0][0], rtol=1e-12)


def test_exact_covariance_dominates_the_thesis_one() -> None:
    """beta^2 <= beta and the spread term is PSD, so exact - eq. 5.8 is PSD."""
    priors, means, covs = _random_model(6, 5, seed=11)
    g = GMR(priors, means, covs)
    x = np.linspace(0, 1, 50)
    _, exact = g.predict(x)
    _, thesis = g.predict(x, thesis_covariance=True)
    assert (np.linalg.eigvalsh(exact - thesis) > -1e-12).all()
    assert (np.linalg.eigvalsh(exact) > 0).all()


def test_from_params_and_helpers() -> None:
    priors, means, covs = _random_model(3, 4, seed=2)
    params = GMMParams(("t", "a", "b", "c"), priors, means, covs)
    x = np.linspace(0, 1, 10)
    mean, cov = regress(params, x)
    want, _ = GMR(priors, means, covs).predict(x)
    np.testing.assert_array_equal(mean, want)
    traj = to_trajectory("assembly", "right", ["a", "b", "c"], x, mean, cov)
    assert traj.means.shape == [10, 3] and traj.covariances is not None
    with pytest.raises(ValueError, match="not all in"):
        GMR.from_params(params, ("time",))


def test_rejects_bad_input() -> None:
    priors, means, covs = _random_model(2, 3, seed=4)
    g = GMR(priors, means, covs)
    with pytest.raises(ValueError, match="NaN"):
        g.predict(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="shape"):
        g.predict(np.zeros((3, 2)))
    bad = covs.copy()
    bad[1, 0, 0] = -1.0
    with pytest.raises(ValueError, match="positive definite"):
        GMR(priors, means, bad)
    with pytest.raises(ValueError, match="bad input dims"):
        GMR(priors, means, covs, in_dims=[5])
