"""Imitation metrics on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.learner import metrics


def test_m1_hand_computed() -> None:
    repro = np.zeros((3, 2))
    d1 = np.tile([3.0, 4.0], (3, 1))  # distance 5 at every step
    d2 = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]])  # 0, 1, 2
    assert metrics.m1(repro, [d1]) == pytest.approx(5.0)
    assert metrics.m1(repro, [d1, d2]) == pytest.approx((5.0 + 1.0) / 2)
    assert metrics.m1(repro, np.stack([d1, d2])) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="resample"):
        metrics.m1(repro, [np.zeros((4, 2))])
    with pytest.raises(ValueError, match="dimensions"):
        metrics.m1(repro, [np.zeros((3, 3))])


def test_m2_ignores_timing_m1_does_not() -> None:
    repro = np.array([0.0, 1.0, 2.0, 3.0, 3.0])[:, None]
    slow = np.array([0.0, 0.0, 0.0, 1.0, 2.0, 3.0])[:, None]  # same path, started late
    assert metrics.m2(repro, [slow]) == 0.0
    late = np.array([0.0, 0.0, 1.0, 2.0, 3.0])[:, None]
    assert metrics.m1(repro, [late]) == pytest.approx(0.6)
    assert metrics.m2(repro, [late]) == 0.0
    # A real spatial offset survives the alignment.
    assert metrics.m2(repro, [slow + 0.5]) == pytest.approx(0.5)


def _naive_dtw(a: np.ndarray, b: np.ndarray) -> float:
    n, m = len(a), len(b)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            c = np.linalg.norm(a[i - 1] - b[j - 1])
            acc[i, j] = c + min(acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
    return float(acc[n, m])


@settings(max_examples=50, deadline=None)
@given(n=st.integers(1, 25), m=st.integers(1, 25), d=st.integers(1, 3), seed=st.integers(0, 10**6))
def test_dtw_matches_the_textbook_recurrence(n: int, m: int, d: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(n, d)), rng.normal(size=(m, d))
    cost, path = metrics.dtw(a, b)
    assert cost == pytest.approx(_naive_dtw(a, b), rel=1e-9, abs=1e-12)
    # The path is a valid warping path whose cost is the optimum.
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (n - 1, m - 1)
    steps = np.diff(path, axis=0)
    assert ((steps >= 0) & (steps <= 1)).all() and (steps.sum(axis=1) >= 1).all()
    along = np.linalg.norm(a[path[:, 0]] - b[path[:, 1]], axis=1).sum()
    assert along == pytest.approx(cost, rel=1e-9, abs=1e-12)


def test_m3_is_the_jerk_of_a_cubic_on_any_grid() -> None:
    t = np.array([0.0, 0.1, 0.15, 0.4, 0.7, 0.75, 1.2, 2.0])
    x = np.column_stack([2.0 * t**3 - t, -1.0 * t**3 + 4 * t**2])  # jerk (12, -6)
    j = metrics.jerk(x, t)
    assert j.shape == (len(t) - 3, 2)
    np.testing.assert_allclose(j, np.tile([12.0, -6.0], (len(t) - 3, 1)), atol=1e-9)
    assert metrics.m3(x, t) == pytest.approx(np.hypot(12.0, 6.0))
    # A straight line and a parabola have no jerk.
    assert metrics.m3(np.column_stack([t, t**2]), t) == pytest.approx(0.0, abs=1e-9)
    # Unit steps by default: 0, 1, 8, 27, 64 -> third difference 6.
    assert metrics.m3(np.arange(5.0) ** 3) == pytest.approx(6.0)
    with pytest.raises(ValueError, match="at least 4"):
        metrics.m3(np.zeros((3, 1)))


def test_final_position_error() -> None:
    repro = np.array([[0.0, 0.0], [1.0, 1.0]])
    mean, each = metrics.final_position_error(repro, [np.array([[9.0, 9.0], [1.0, 4.0]]),
                                                      np.array([[0.0, 0.0], [1.0, 1.0]])])
    assert each == [3.0, 0.0] and mean == 1.5


def test_weighted_distance_and_h() -> None:
    cand = np.array([[1.0, 2.0], [0.0, 0.0]])
    ref = np.zeros((2, 2))
    # diagonal weights: 1*1 + 2*4 = 9 at the first step, 0 at the second
    assert metrics.weighted_distance(cand, ref, np.array([1.0, 2.0])) == pytest.approx(9.0)
    w = np.array([[1.0, 0.5], [0.5, 2.0]])  # e^T W e = 1 + 2*0.5*2 + 2*4 = 11
    assert metrics.weighted_distance(cand, ref, w) == pytest.approx(11.0)
    wt = np.stack([w, 100 * np.eye(2)])  # the second step has zero error anyway
    assert metrics.weighted_distance(cand, ref, wt) == pytest.approx(11.0)
    hand = np.array([[0.0, 0.0, 1.0]])
    h = metrics.similarity_h([(cand, ref, w), (hand, np.zeros((1, 3)), np.array([3.0, 3.0, 3.0]))])
    assert h == pytest.approx(11.0 + 3.0)
    with pytest.raises(ValueError, match="weights"):
        metrics.weighted_distance(cand, ref, np.eye(3))


def test_summary_keys() -> None:
    t = np.linspace(0, 1, 20)
    repro = np.column_stack([np.sin(t), t])
    s = metrics.summary(repro, t, [repro + 0.1])
    assert set(s) == {"M1", "M2", "M3", "final_position_error"}
    assert s["M1"] == pytest.approx(0.1 * np.sqrt(2))
    assert s["final_position_error"] == pytest.approx(0.1 * np.sqrt(2))


@settings(max_examples=30, deadline=None)
@given(t=st.integers(4, 30), m=st.integers(1, 3), seed=st.integers(0, 10**6))
def test_m2_never_exceeds_m1_on_a_common_grid(t: int, m: int, seed: int) -> None:
    """DTW considers the diagonal path, which is what M1 measures."""
    rng = np.random.default_rng(seed)
    repro = np.cumsum(rng.normal(size=(t, 2)), axis=0)
    demos = [repro + rng.normal(scale=0.5, size=(t, 2)) for _ in range(m)]
    assert metrics.m2(repro, demos) <= metrics.m1(repro, demos) + 1e-12
