"""Tuner: vectorised grid against brute force, known optimum, untracked frames, real data."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.kinect import JOINT_INDEX, NOT_TRACKED, TRACKED
from protocol.kinect_csv import read_kinect_csv, shared_data_dir
from services.smoother.holt import HoltFilter, holt_series
from services.smoother.tune import (
    DEFAULT_BOX,
    evaluate,
    grid_minimum,
    grid_values,
    optimise_balanced,
    prepare_series,
    tune,
    tune_grid,
)


def brute_force(y: np.ndarray, a: float, g: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Criteria from the batch smoother and plain array slicing, per joint (J,)."""
    s, b = holt_series(y, a, g)
    smoothed = ((y - s) ** 2).sum(-1).mean(0)
    forecast = ((y[2:] - (s[1:-1] + b[1:-1])) ** 2).sum(-1).mean(0)
    jerk = ((s[3:] - 3 * s[2:-1] + 3 * s[1:-2] - s[:-3]) ** 2).sum(-1).mean(0)
    return smoothed, forecast, jerk


def walk(seed: int, t: int = 70, j: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (np.cumsum(rng.normal(scale=0.01, size=(t, j, 3)), axis=0)
            + rng.normal(scale=0.003, size=(t, j, 3)))


def innovations(alpha: float, gamma: float, t: int, j: int, seed: int,
                sigma: float = 0.01) -> np.ndarray:
    """Data from Holt's own innovations model: with the true (alpha, gamma) the one-step
    forecast errors are the white innovations, so that pair minimises forecast_mse."""
    rng = np.random.default_rng(seed)
    e = rng.normal(scale=sigma, size=(t, j, 3))
    y = np.empty_like(e)
    s = np.zeros((j, 3))
    b = np.zeros((j, 3))
    for i in range(t):
        f = s + b
        y[i] = f + e[i]
        s = f + alpha * e[i]
        b = b + alpha * gamma * e[i]
    return y


def test_grid_values():
    g = grid_values()
    assert g.size == 189 and g[0] == 0.01 and g[-1] == 0.95
    assert 0.30 in g and 0.85 in g
    assert grid_values(0.1, 0.3, 0.1).tolist() == [0.1, 0.2, 0.3]
    assert grid_values(0.01, 0.95, 0.05)[-1] == 0.91  # never beyond hi
    with pytest.raises(ValueError):
        grid_values(0.1, 0.3, 0.0)


def test_vectorised_grid_matches_brute_force_on_coarse_grid():
    y = walk(3)
    t = np.arange(len(y)) / 30
    axis = np.array([0.05, 0.3, 0.61, 0.95])
    grid = tune_grid([prepare_series(t, y)], alphas=axis, gammas=axis,
                     joint_names=["j0", "j1", "j2"])
    for ia, a in enumerate(axis):
        for ig, g in enumerate(axis):
            sm, fc, jk = brute_force(y, a, g)
            np.testing.assert_allclose(grid.smoothed_mse[:, ia, ig], sm, rtol=1e-10)
            np.testing.assert_allclose(grid.forecast_mse[:, ia, ig], fc, rtol=1e-10)
            np.testing.assert_allclose(grid.jerk_ms[:, ia, ig], jk, rtol=1e-10)


def test_untracked_frames_match_the_online_filter():
    """With holds and a gap restart, the grid's forecast error equals what the online
    HoltFilter's one-step forecasts would have scored on the measured frames."""
    y = walk(5, t=90, j=2)
    t = np.arange(90) / 30.0
    states = np.full((90, 2), TRACKED)
    states[20:23, 0] = NOT_TRACKED  # short hold
    states[40:60, 1] = NOT_TRACKED  # 0.67 s: restart
    y_nan = y.copy()
    y_nan[70, 0, 2] = np.nan  # a NaN coordinate is untracked too
    pairs = [(0.2, 0.7), (0.5, 0.3), (0.9, 0.9)]
    crit = evaluate([prepare_series(t, y_nan, states)], np.array([p[0] for p in pairs]),
                    np.array([p[1] for p in pairs]))
    for k, (a, g) in enumerate(pairs):
        f = HoltFilter(n_joints=2, alpha=a, gamma=g)
        fc_sum, n_fc, sm_sum, n_meas = np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
        counts = np.zeros(2, dtype=int)
        last = np.full(2, -np.inf)
        for i in range(90):
            fc = f.level + f.trend  # the forecast the update corrects (also after a hold)
            out = f.update(t[i], y_nan[i], states[i])
            for j in range(2):
                if not f.fresh[j]:
                    continue
                if t[i] - last[j] > 0.5:
                    counts[j] = 0
                last[j] = t[i]
                counts[j] += 1
                n_meas[j] += 1
                sm_sum[j] += ((y[i, j] - out[j]) ** 2).sum()
                if counts[j] >= 3:
                    fc_sum[j] += ((y[i, j] - fc[j]) ** 2).sum()
                    n_fc[j] += 1
        np.testing.assert_allclose(crit.forecast_mse[:, k], fc_sum / n_fc, rtol=1e-10)
        np.testing.assert_allclose(crit.smoothed_mse[:, k], sm_sum / n_meas, rtol=1e-10)
    assert list(crit.n_measured) == [90 - 3 - 1, 90 - 20]


@pytest.mark.parametrize(("a0", "g0"), [(0.5, 0.3), (0.3, 0.6), (0.75, 0.15)])
def test_forecast_criterion_finds_the_generating_parameters(a0, g0):
    y = innovations(a0, g0, t=2000, j=1, seed=11)
    axis = grid_values(0.05, 0.95, 0.025)
    grid = tune_grid([prepare_series(np.arange(2000) / 30, y)], alphas=axis, gammas=axis,
                     with_jerk=False, joint_names=["j"])
    best = grid_minimum(grid.forecast_mse[0], axis, axis)
    assert abs(best.alpha - a0) <= 0.06
    assert abs(best.gamma - g0) <= 0.08
    assert best.value == pytest.approx(3 * 0.01**2, rel=0.08)  # 3 axes of white noise
    # Eq. 4.15 read literally always wants the least smoothing.
    assert grid_minimum(grid.smoothed_mse[0], axis, axis).alpha == axis[-1]


def test_grid_minimum_global_and_box():
    a = grid_values()
    g = grid_values()
    m = (a[:, None] - 0.61) ** 2 + (g[None, :] - 0.69) ** 2 + 1e-4
    glob = grid_minimum(m, a, g)
    assert (glob.alpha, glob.gamma) == (0.61, 0.69)
    box = grid_minimum(m, a, g, DEFAULT_BOX)
    assert (box.alpha, box.gamma) == (0.30, 0.69)
    with pytest.raises(ValueError):
        grid_minimum(m, a, g, ((0.96, 0.99), (0.1, 0.2)))


def test_balanced_optimiser_improves_on_the_grid_start():
    y = walk(8, t=200, j=1)
    s = [prepare_series(np.arange(200) / 30, y)]
    axis = grid_values(0.05, 0.95, 0.15)
    grid = tune_grid(s, alphas=axis, gammas=axis, joint_names=["j"])
    bal = grid.forecast_mse[0] + 0.3 * grid.jerk_ms[0]
    start = grid_minimum(bal, axis, axis)
    opt = optimise_balanced(s, 0, weight=0.3, x0=(start.alpha, start.gamma))
    assert 0.01 <= opt.alpha <= 0.95 and 0.01 <= opt.gamma <= 0.95
    assert opt.value <= start.value * (1 + 1e-12)
    # Consistent with a direct evaluation at the reported point.
    sm, fc, jk = brute_force(y, opt.alpha, opt.gamma)
    assert opt.value == pytest.approx(fc[0] + 0.3 * jk[0], rel=1e-9)


def test_tune_reports_all_criteria():
    y = walk(9, t=120, j=2)
    axis = grid_values(0.05, 0.95, 0.05)
    results, grid = tune([prepare_series(np.arange(120) / 30, y)], alphas=axis, gammas=axis,
                         joint_names=["A", "B"])
    assert [r.joint for r in results] == ["A", "B"]
    doc = results[0].as_json()
    assert set(doc) >= {"smoothed_mse", "forecast_mse", "balanced"}
    for crit in ("smoothed_mse", "forecast_mse"):
        assert set(doc[crit]) == {"global", "box"}
        assert set(doc[crit]["box"]) == {"alpha", "gamma", "mse"}
        assert 0.10 <= doc[crit]["box"]["alpha"] <= 0.30
        assert 0.60 <= doc[crit]["box"]["gamma"] <= 0.85
        assert doc[crit]["global"]["mse"] <= doc[crit]["box"]["mse"]
    assert {"alpha", "gamma"} <= set(doc["balanced"])


def test_evaluate_validation():
    s = prepare_series(np.arange(5) / 30, np.zeros((5, 2, 3)))
    with pytest.raises(ValueError):
        evaluate([], np.array([0.3]), np.array([0.8]))
    with pytest.raises(ValueError):
        evaluate([s], np.array([1.3]), np.array([0.8]))
    with pytest.raises(ValueError):
        evaluate([s], np.zeros((3, 2)), np.zeros((3, 2)))  # 3 rows for 2 joints
    with pytest.raises(ValueError):
        prepare_series(np.arange(4), np.zeros((5, 2, 3)))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), a=st.floats(0.01, 0.99), g=st.floats(0.01, 0.99))
def test_property_grid_point_equals_batch_smoother(seed, a, g):
    """Any single (alpha, gamma) evaluated by the vectorised core equals the batch smoother."""
    y = walk(seed, t=25, j=1)
    crit = evaluate([prepare_series(np.arange(25) / 30, y)], np.array([a]), np.array([g]))
    sm, fc, jk = brute_force(y, a, g)
    np.testing.assert_allclose(crit.smoothed_mse[0, 0], sm[0], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(crit.forecast_mse[0, 0], fc[0], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(crit.jerk_ms[0, 0], jk[0], rtol=1e-9, atol=1e-18)


def test_real_recordings_smoothed_bottoms_at_max_alpha_forecast_has_interior_minimum():
    d = shared_data_dir()
    if d is None:
        print("skip reason: kinect-gestures data dir absent (set LFD_SHARED_DIR)")
        pytest.skip("kinect-gestures data dir absent (set LFD_SHARED_DIR)")
    recs = [read_kinect_csv(p) for p in sorted(d.glob("*.csv"))]
    series = [prepare_series(r.t, r.positions, r.states) for r in recs]
    axis = grid_values(0.05, 0.95, 0.05)
    joints = ["HandRight", "HandLeft", "ElbowRight", "WristRight"]
    grid = tune_grid(series, [JOINT_INDEX[n] for n in joints], alphas=axis, gammas=axis,
                     with_jerk=False)
    for k, name in enumerate(joints):
        sm = grid_minimum(grid.smoothed_mse[k], axis, axis)
        fc = grid_minimum(grid.forecast_mse[k], axis, axis)
        assert sm.alpha == 0.95, name
        assert fc.alpha < 0.95, name  # interior in alpha for the moving joints
        assert 1e-4 <= fc.value <= 1e-3, name  # the thesis' order for a hand (1.08e-4)
        box = grid_minimum(grid.forecast_mse[k], axis, axis, DEFAULT_BOX)
        assert (box.alpha, box.gamma) == (0.30, 0.85), name  # the thesis' box optimum
