"""Spline resampling and stacking of demonstrations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.arrays import NDArray
from protocol.messages import Demonstration
from services.learner.resample import (
    DemoArrays,
    DemoError,
    resample,
    resample_at,
    stack,
)

JOINTS = ("right_s0", "right_s1", "right_e0")


def _demo(name: str = "d.csv", n: int = 40, seed: int = 0, joints=JOINTS) -> DemoArrays:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.01, 0.05, n)) + 7.0  # irregular, not starting at 0
    q = np.stack([np.sin(2 * np.pi * (t - 7) * (j + 1) / 2) for j in range(len(joints))], axis=1)
    return DemoArrays(name, t, q, tuple(joints))


def test_shape_time_axes_and_exact_end_points() -> None:
    d = _demo()
    out = resample(d)
    assert out.shape == (100, 1 + len(JOINTS))
    assert out[0, 0] == 0.0 and out[-1, 0] == 1.0
    assert np.allclose(np.diff(out[:, 0]), 1 / 99)
    np.testing.assert_array_equal(out[0, 1:], d.positions[0])
    np.testing.assert_array_equal(out[-1, 1:], d.positions[-1])
    real = resample(d, 50, time="real")
    assert real.shape == (50, 4)
    assert real[0, 0] == 0.0
    assert real[-1, 0] == pytest.approx(d.times[-1] - d.times[0])
    # Same spline, different time labels.
    np.testing.assert_allclose(real[:, 1:], resample(d, 50)[:, 1:], atol=1e-12)


def test_keeps_the_shape_of_a_smooth_motion() -> None:
    d = _demo(n=60)
    out = resample(d, 200, time="real")
    tt = out[:, 0] + d.times[0] - 7.0  # the real axis starts at the first sample
    truth = np.stack([np.sin(2 * np.pi * tt * (j + 1) / 2) for j in range(3)], axis=1)
    assert np.abs(out[:, 1:] - truth).max() < 2e-3


def test_reproduces_a_cubic_exactly() -> None:
    # A not-a-knot cubic spline is exact for cubic polynomials, on any grid.
    t = np.array([0.0, 0.1, 0.35, 0.4, 0.8, 1.3, 2.0])
    q = (t**3 - 2 * t**2 + 0.5)[:, None]
    out = resample(DemoArrays("cubic", t, q, ("j",)), 33, time="real")
    np.testing.assert_allclose(out[:, 1], out[:, 0] ** 3 - 2 * out[:, 0] ** 2 + 0.5, atol=1e-12)


def test_resample_at_normalised_times() -> None:
    d = _demo()
    u = np.array([0.0, 0.25, 1.0])
    got = resample_at(d, u)
    np.testing.assert_allclose(got[[0, 2]], d.positions[[0, -1]], atol=1e-12)
    with pytest.raises(ValueError):
        resample_at(d, np.array([1.5]))


def test_stack_several_demos() -> None:
    demos = [_demo(f"d{i}.csv", n=30 + 10 * i, seed=i) for i in range(3)]
    s = stack(demos, 100)
    assert s.data.shape == (300, 4)
    assert s.variables == ("t", *JOINTS)
    assert s.n_demos == 3 and s.names == ("d0.csv", "d1.csv", "d2.csv")
    assert s.demos().shape == (3, 100, 4)
    np.testing.assert_array_equal(s.demos()[1], resample(demos[1]))
    assert s.t_range == (0.0, 1.0)
    assert len(s.durations) == 3 and all(v > 0 for v in s.durations)


def test_from_message() -> None:
    d = _demo()
    msg = Demonstration(demo_id="abc", skill="assembly", arm="right", joint_names=list(JOINTS),
                        times=NDArray.of(d.times), positions=NDArray.of(d.positions))
    arr = DemoArrays.from_message(msg)
    assert arr.name == "demo abc"
    np.testing.assert_array_equal(resample(arr), resample(d))


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda t, q: (t[:4], q[:4]), "only 4 samples, need at least 5"),
        (lambda t, q: (t, np.where(np.arange(q.size).reshape(q.shape) == 7, np.nan, q)),
         "NaN or infinite position at sample 2, joint right_s1"),
        (lambda t, q: (np.where(np.arange(t.size) == 3, np.inf, t), q), "time is NaN"),
        (lambda t, q: (np.concatenate([t[:5], t[4:5], t[6:]]), q), "time does not increase at sample 5"),
        (lambda t, q: (t[::-1], q), "time does not increase at sample 1"),
        (lambda t, q: (t, q[:, :2]), "2 position columns for 3 joint names"),
    ],
)
def test_bad_demos_name_the_demo_and_the_reason(change, reason) -> None:
    d = _demo("/data/demo7.csv")
    t, q = change(d.times.copy(), d.positions.copy())
    with pytest.raises(DemoError) as info:
        resample(DemoArrays(d.name, t, q, d.joint_names))
    assert str(info.value).startswith("/data/demo7.csv: ")
    assert reason in str(info.value)
    assert isinstance(info.value, ValueError)


def test_mismatched_joints_name_both_demos() -> None:
    a = _demo("a.csv")
    b = _demo("b.csv", joints=("right_s0", "right_e0", "right_s1"))
    with pytest.raises(DemoError, match=r"^b\.csv: joints .* differ from .* of a\.csv"):
        stack([a, b])


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(5, 60),
    seed=st.integers(0, 10_000),
    points=st.integers(2, 150),
)
def test_end_points_kept_and_finite_for_any_valid_demo(n: int, seed: int, points: int) -> None:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(1e-3, 1.0, n))
    q = rng.normal(size=(n, 2))
    out = resample(DemoArrays("h", t, q, ("a", "b")), points)
    assert out.shape == (points, 3)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out[[0, -1], 1:], q[[0, -1]])
