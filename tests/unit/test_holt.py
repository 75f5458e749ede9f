"""Holt filter: against a direct scalar transcription of eq. 4.11-4.14, holds, gap restarts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.kinect import INFERRED, N_JOINTS, NOT_TRACKED, TRACKED
from services.smoother.holt import HoltFilter, holt_series, smooth_recording


def reference(ys: list[float], alpha: float, gamma: float) -> tuple[list[float], list[float]]:
    """Eq. 4.11-4.12 verbatim for one scalar series, S_1 = y_1, b_1 = y_2 - y_1 (eq. 4.14)."""
    s = [ys[0]]
    b = [ys[1] - ys[0] if len(ys) > 1 else 0.0]
    for t in range(1, len(ys)):
        s.append(alpha * ys[t] + (1 - alpha) * (s[t - 1] + b[t - 1]))
        b.append(gamma * (s[t] - s[t - 1]) + (1 - gamma) * b[t - 1])
    return s, b


def reference_array(y: np.ndarray, alpha: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Scalar loops over every joint and axis of (T, J, 3) data."""
    out = np.empty_like(y)
    for j in range(y.shape[1]):
        for k in range(3):
            out[:, j, k] = reference(list(y[:, j, k]), float(alpha[j]), float(gamma[j]))[0]
    return out


@pytest.fixture(params=["per-joint", "uniform"])
def data(request) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A random walk per joint; factors per joint (the error-correction update) or one pair
    for all joints (the matrix-product update)."""
    rng = np.random.default_rng(42)
    t = np.arange(80) / 30.0
    y = np.cumsum(rng.normal(scale=0.01, size=(80, N_JOINTS, 3)), axis=0) + rng.normal(size=3)
    alpha = rng.uniform(0.05, 0.95, N_JOINTS)
    gamma = rng.uniform(0.05, 0.95, N_JOINTS)
    if request.param == "uniform":
        alpha, gamma = np.full(N_JOINTS, alpha[0]), np.full(N_JOINTS, gamma[0])
    return t, y, alpha, gamma


def test_update_matches_scalar_transcription(data):
    t, y, alpha, gamma = data
    ref = reference_array(y, alpha, gamma)
    f = HoltFilter(alpha=alpha, gamma=gamma)
    # The update the factors choose: one matrix product when all joints share them.
    assert (f._m is not None) == bool(np.ptp(alpha) == 0 and np.ptp(gamma) == 0)
    out = np.stack([f.update(t[i], y[i], np.full(N_JOINTS, TRACKED)) for i in range(len(t))])
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.alpha, alpha)
    np.testing.assert_allclose(f.gamma, gamma)


def test_update_with_out_and_without_states(data):
    t, y, alpha, gamma = data
    ref = reference_array(y, alpha, gamma)
    f = HoltFilter(alpha=alpha, gamma=gamma)
    buf = np.empty((N_JOINTS, 3))
    for i in range(len(t)):
        res = f.update(t[i], y[i], out=buf)
        assert res is buf
        np.testing.assert_allclose(buf, ref[i], atol=1e-12)


def test_holt_series_matches_transcription(data):
    _, y, alpha, gamma = data
    s, b = holt_series(y, alpha[:, None], gamma[:, None])
    np.testing.assert_allclose(s, reference_array(y, alpha, gamma), atol=1e-12)
    sr, br = reference(list(y[:, 3, 1]), float(alpha[3]), float(gamma[3]))
    np.testing.assert_allclose(b[:, 3, 1], br, atol=1e-12)
    np.testing.assert_allclose(s[:, 3, 1], sr, atol=1e-12)


def test_defaults_are_the_thesis_values():
    f = HoltFilter()
    assert np.all(f.alpha == 0.30) and np.all(f.gamma == 0.85)
    assert f.max_gap == 0.5


def test_second_sample_applies_eq_4_14():
    f = HoltFilter(n_joints=1)
    f.update(0.0, np.array([[1.0, 2.0, 3.0]]))
    np.testing.assert_array_equal(f.trend, 0.0)  # unknown until the second sample
    f.update(0.033, np.array([[1.5, 2.0, 2.0]]))
    np.testing.assert_allclose(f.level, [[1.5, 2.0, 2.0]])
    np.testing.assert_allclose(f.trend, [[0.5, 0.0, -1.0]])


@pytest.mark.parametrize("how", ["state0", "nan"])
def test_untracked_joint_holds_then_continues(data, how):
    t, y, alpha, gamma = data
    j, lost = 7, range(20, 24)
    f = HoltFilter(alpha=alpha, gamma=gamma)
    outs = []
    for i in range(len(t)):
        states = np.full(N_JOINTS, TRACKED)
        yi = y[i].copy()
        if i in lost:
            if how == "state0":
                states[j] = NOT_TRACKED
            else:
                yi[j, 1] = np.nan
        outs.append(f.update(t[i], yi, states))
    out = np.stack(outs)
    # The held joint repeats its last estimate, trend not applied.
    for i in lost:
        np.testing.assert_array_equal(out[i, j], out[lost[0] - 1, j])
    # Afterwards it continues as if the lost frames never existed.
    keep = [i for i in range(len(t)) if i not in lost]
    ref = reference_array(y[keep][:, [j]], alpha[[j]], gamma[[j]])[:, 0]
    np.testing.assert_allclose(out[keep, j], ref, atol=1e-12)
    # The other joints are untouched by it.
    others = [k for k in range(N_JOINTS) if k != j]
    np.testing.assert_allclose(out[:, others], reference_array(y, alpha, gamma)[:, others],
                               atol=1e-12)


def test_inferred_counts_as_measurement(data):
    t, y, alpha, gamma = data
    f = HoltFilter(alpha=alpha, gamma=gamma)
    out = np.stack([f.update(t[i], y[i], np.full(N_JOINTS, INFERRED)) for i in range(len(t))])
    np.testing.assert_allclose(out, reference_array(y, alpha, gamma), atol=1e-12)


def test_gap_longer_than_max_gap_restarts_joint():
    f = HoltFilter(n_joints=2, alpha=0.3, gamma=0.85, max_gap=0.5)
    tracked, lost = np.array([2, 2]), np.array([2, 0])
    y = np.zeros((2, 3))
    for i in range(10):  # a moving joint 1 with a trend
        y[1] = [0.1 * i, 0, 0]
        f.update(i / 30, y, tracked)
    assert f.trend[1, 0] == pytest.approx(0.1)
    t = 10 / 30
    while t < 10 / 30 + 0.6:  # 0.6 s without joint 1
        f.update(t, y, lost)
        t += 1 / 30
    y_back = np.array([[0, 0, 0], [5.0, 5.0, 5.0]])
    out = f.update(t, y_back, tracked)
    np.testing.assert_array_equal(out[1], [5.0, 5.0, 5.0])  # restarted: S = y
    np.testing.assert_array_equal(f.trend[1], 0.0)
    out = f.update(t + 1 / 30, np.array([[0, 0, 0], [5.2, 5.0, 4.9]]), tracked)
    np.testing.assert_allclose(f.trend[1], [0.2, 0.0, -0.1])  # eq. 4.14 again
    np.testing.assert_allclose(out[1], [5.2, 5.0, 4.9])


def test_short_gap_does_not_restart():
    f = HoltFilter(n_joints=1, max_gap=0.5)
    for i in range(5):
        f.update(i / 30, np.array([[0.1 * i, 0, 0]]))
    f.update(5 / 30 + 0.4, np.array([[0.9, 0, 0]]))  # 0.4 s later: a normal update
    assert f.trend[0, 0] != 0.0
    assert f.level[0, 0] != 0.9


def test_all_joints_gap_restarts_everything():
    f = HoltFilter(n_joints=2)
    for i in range(5):
        f.update(i / 30, np.full((2, 3), 0.1 * i))
    out = f.update(5.0, np.full((2, 3), 7.0))  # 4.8 s silence
    np.testing.assert_array_equal(out, 7.0)
    np.testing.assert_array_equal(f.trend, 0.0)


def test_time_going_backwards_restarts():
    f = HoltFilter(n_joints=1)
    for i in range(5):
        f.update(1.0 + i / 30, np.array([[0.1 * i, 0, 0]]))
    out = f.update(0.0, np.array([[3.0, 3.0, 3.0]]))
    np.testing.assert_array_equal(out, [[3.0, 3.0, 3.0]])


def test_never_measured_joint_reads_nan_and_others_work():
    f = HoltFilter(n_joints=2)
    states = np.array([TRACKED, NOT_TRACKED])
    for i in range(4):
        out = f.update(i / 30, np.array([[i, i, i], [9, 9, 9]], dtype=float), states)
    assert np.isnan(out[1]).all()
    assert np.isfinite(out[0]).all()
    assert list(f.initialised) == [True, False]
    assert list(f.fresh) == [True, False]


def test_forecast_k_steps_and_held_joints_not_extrapolated():
    f = HoltFilter(n_joints=2, alpha=0.5, gamma=0.5)
    for i in range(6):
        f.update(i / 30, np.array([[i, 0, 0], [2 * i, 0, 0]], dtype=float))
    np.testing.assert_allclose(f.forecast(3), f.level + 3 * f.trend)
    f.update(6 / 30, np.array([[6, 0, 0], [np.nan, 0, 0]]))
    fc = f.forecast(2)
    np.testing.assert_allclose(fc[0], f.level[0] + 2 * f.trend[0])
    np.testing.assert_allclose(fc[1], f.level[1])


def test_linear_motion_is_tracked_exactly():
    f = HoltFilter(n_joints=1, alpha=0.3, gamma=0.85)
    v = np.array([0.3, -0.1, 0.05])
    for i in range(20):
        out = f.update(i / 30, (1.0 + v * i)[None])
    np.testing.assert_allclose(out[0], 1.0 + v * 19, atol=1e-12)
    np.testing.assert_allclose(f.forecast(2)[0], 1.0 + v * 21, atol=1e-12)


def test_reset_selected_joints():
    f = HoltFilter(n_joints=3)
    for i in range(4):
        f.update(i / 30, np.full((3, 3), float(i)))
    f.reset(np.array([1]))
    assert list(f.initialised) == [True, False, True]
    out = f.update(4 / 30, np.full((3, 3), 10.0))
    assert out[1, 0] == 10.0 and out[0, 0] != 10.0


def test_validation():
    with pytest.raises(ValueError, match="alpha"):
        HoltFilter(alpha=1.5)
    with pytest.raises(ValueError, match="gamma"):
        HoltFilter(gamma=np.full(N_JOINTS, -0.1))
    with pytest.raises(ValueError):
        HoltFilter(alpha=np.ones(3))  # wrong length
    with pytest.raises(ValueError, match="max_gap"):
        HoltFilter(max_gap=0.0)
    f = HoltFilter()
    with pytest.raises(ValueError, match="shape"):
        f.update(0.0, np.zeros((24, 3)))
    with pytest.raises(ValueError, match="states"):
        f.update(0.0, np.zeros((N_JOINTS, 3)), np.zeros(3))
    with pytest.raises(ValueError):
        holt_series(np.zeros((0, 3)))
    with pytest.raises(ValueError):
        holt_series(np.zeros((5, 3)), alpha=2.0)


def test_smooth_recording_mask_and_values(data):
    t, y, alpha, gamma = data
    states = np.full(y.shape[:2], TRACKED)
    states[:5, 2] = NOT_TRACKED  # joint 2 appears only at frame 5
    s, have = smooth_recording(t, y, states, alpha=alpha, gamma=gamma)
    assert not have[:5, 2].any() and have[5:, 2].all()
    assert np.isnan(s[:5, 2]).all()
    np.testing.assert_allclose(s[:, 0], reference_array(y, alpha, gamma)[:, 0], atol=1e-12)
    np.testing.assert_allclose(s[5:, 2], reference_array(y[5:], alpha, gamma)[:, 2], atol=1e-12)


finite = st.floats(-5.0, 5.0, allow_nan=False)
unit = st.floats(0.0, 1.0)


@settings(max_examples=60, deadline=None)
@given(c=st.tuples(finite, finite, finite), v=st.tuples(finite, finite, finite),
       alpha=unit, gamma=unit, n=st.integers(2, 40))
def test_property_linear_input_gives_exact_output(c, v, alpha, gamma, n):
    """Holt with S_1 = y_1, b_1 = y_2 - y_1 reproduces any straight line exactly."""
    y = np.array(c) + np.arange(n)[:, None] * np.array(v)
    s, b = holt_series(y, alpha, gamma)
    np.testing.assert_allclose(s, y, atol=1e-9)
    np.testing.assert_allclose(b, np.broadcast_to(v, y.shape), atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), alpha=unit, gamma=unit,
       lost=st.lists(st.integers(0, 29), max_size=10))
def test_property_masked_path_matches_reference(seed, alpha, gamma, lost):
    """With arbitrary frames of joint 0 lost, joint 1 (always tracked) follows eq. 4.11-4.12
    exactly and joint 0 follows them on its own measured frames; outputs stay finite."""
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(30, 2, 3))
    f = HoltFilter(n_joints=2, alpha=alpha, gamma=gamma, max_gap=10.0)
    out = []
    for i in range(30):
        states = np.array([NOT_TRACKED if i in lost else TRACKED, TRACKED])
        out.append(f.update(i / 30, y[i], states))
    out = np.stack(out)
    ref1 = reference_array(y[:, [1]], np.array([alpha]), np.array([gamma]))[:, 0]
    np.testing.assert_allclose(out[:, 1], ref1, atol=1e-9)
    keep = [i for i in range(30) if i not in lost]
    if keep:
        ref0 = reference_array(y[keep][:, [0]], np.array([alpha]), np.array([gamma]))[:, 0]
        np.testing.assert_allclose(out[keep, 0], ref0, atol=1e-9)
        assert np.isfinite(out[keep[0]:, 0]).all()
    assert not math.isnan(float(out[-1, 1, 0]))


@pytest.mark.parametrize("per_joint", [False, True], ids=["uniform", "per-joint"])
def test_held_path_agrees_with_the_general_path(per_joint):
    """Frames with some joints unmeasured take the held path (uniform factors: one product,
    held joints put back; per-joint: the update restricted to measured joints) once every
    joint runs; the general masked path must give the same, including joints that come
    back after more than max_gap (which restart)."""
    factors = ({"alpha": np.linspace(0.2, 0.9, N_JOINTS), "gamma": np.linspace(0.95, 0.5, N_JOINTS)}
               if per_joint else {})
    rng = np.random.default_rng(3)
    n = 300
    t = np.arange(n) / 30.0
    y = np.cumsum(rng.normal(scale=0.01, size=(n, N_JOINTS, 3)), axis=0)
    states = np.where(rng.random((n, N_JOINTS)) < 0.1, NOT_TRACKED, TRACKED)
    y[rng.random((n, N_JOINTS)) < 0.03, 0] = np.nan
    states[100:125, 4] = NOT_TRACKED  # 0.8 s away: a restart when it comes back
    states[:, 20] = NOT_TRACKED  # never seen (a foot behind the table)
    fast, general = HoltFilter(**factors), HoltFilter(**factors)
    assert (fast._m is None) == per_joint
    general._update_held = lambda *args: False  # type: ignore[method-assign]
    taken = []
    held = fast._update_held
    fast._update_held = lambda *args: taken.append(held(*args)) or taken[-1]  # type: ignore[method-assign]
    for i in range(n):
        a = fast.update(t[i], y[i], states[i])
        b = general.update(t[i], y[i], states[i])
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=f"frame {i}")
        np.testing.assert_array_equal(fast.fresh, general.fresh)
        np.testing.assert_allclose(fast.forecast(2.0), general.forecast(2.0), rtol=0, atol=1e-12)
    assert sum(taken) > n // 2  # the held path did run, and
    assert not all(taken)  # it let the general path restart the joint that was away
    assert np.isnan(fast.level[20]).all()  # the joint never seen reads NaN
    # Once every joint is measured (the new one initialised), the fast path takes over.
    for i in range(3):
        fast.update(t[-1] + (i + 1) / 30.0, y[-1], np.full(N_JOINTS, TRACKED))
    taken.clear()
    fast.update(t[-1] + 4 / 30.0, y[-1], np.full(N_JOINTS, TRACKED))
    assert fast._steady and taken == []
