"""The teach-time check (services/learner/feasibility.py): each reason triggers on a crafted
trajectory and names its number; a feasible trajectory, noisy as the skeleton makes it, passes."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from protocol import kinematics
from protocol.baxter import LOWER, UPPER, arm_joint_names
from protocol.workcell import FINGERTIP_Z, TABLE_Z
from services.executor import ik
from services.learner.feasibility import FeasibilityConfig, check_demonstration

NAMES = arm_joint_names("right")
FPS = 30.0


def reach(duration: float = 3.0, seed: int = 0, noise: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """A slow, feasible reach from the working posture, with skeleton-like noise on S0-E1:
    (times, positions (T, 7))."""
    t = np.arange(0.0, duration, 1.0 / FPS)
    u = t / duration
    q = np.tile(ik.neutral_down("right"), (t.size, 1))
    q[:, 0] += 0.4 * (3 * u**2 - 2 * u**3)  # S0 sweeps 0.4 rad: well under the speed limit
    q[:, 3] += 0.2 * np.sin(np.pi * u)
    q[:, :4] += np.random.default_rng(seed).normal(scale=noise, size=(t.size, 4))
    return t, q


def numbers(text: str) -> list[float]:
    return [float(x) for x in re.findall(r"[-+]?\d+\.?\d*", text)]


def test_a_feasible_noisy_reach_is_accepted_with_its_figures() -> None:
    t, q = reach()
    q[40, 0] += 0.05  # one skeleton outlier: the smoothed percentile speed does not care
    v = check_demonstration(t, NAMES, q, "right")
    assert v.accepted and not v.reasons and not v.notes, v
    assert v.figures["at_limit_fraction"] == 0.0
    assert 0.1 < v.figures["fingertip_height_m"] < 0.4
    assert 0.0 < v.figures["speed_ratio"] < 0.5
    assert v.summary() == "accepted"


def test_a_joint_held_at_its_limit_is_refused_with_the_fraction() -> None:
    t, q = reach()
    # The person's elbow straightens beyond Baxter's E1 range and slowly bends again; the
    # mapper clamps: E1 sits at its lower limit (-0.05 rad) until -0.35 + t/3 > -0.04, that is
    # for the first 28 of 90 samples.
    q[:, 3] = np.maximum(-0.35 + t / 3.0, LOWER[3])
    v = check_demonstration(t, NAMES, q, "right")
    assert not v.accepted and len(v.reasons) == 1, v.reasons
    (reason,) = v.reasons
    assert reason == "right_e1 at its limit -0.05 rad in 31% of the samples (at most 10%)"
    assert v.figures["at_limit_fraction"] == pytest.approx(28 / 90)
    # A moment at the limit (below the allowed fraction) is not a reason.
    t, q = reach()
    q[:, 3] = np.maximum(-0.1 + 0.5 * np.abs(t - 1.5), LOWER[3])  # 7 samples at the limit
    v = check_demonstration(t, NAMES, q, "right")
    assert v.accepted and v.figures["at_limit_fraction"] == pytest.approx(7 / 90), v


def test_the_gripper_in_the_table_is_refused_with_depth_and_time() -> None:
    t, q = reach()
    # At t = 1.2 s the hand dips so that the fingertips are 3 cm into the table top.
    depth = 0.03
    low = ik.solve_down("right", np.array([0.7, -0.4, TABLE_Z + FINGERTIP_Z - depth]),
                        math.pi, ik.neutral_down("right"))
    assert low.ok
    k = int(round(1.2 * FPS))
    weight = np.exp(-0.5 * ((t - t[k]) / 0.15) ** 2)[:, None]
    q = (1 - weight) * ik.neutral_down("right") + weight * low.q
    tips = kinematics.fk_hand("right", q[k])
    assert tips[2, 3] - FINGERTIP_Z - TABLE_Z == pytest.approx(-depth, abs=1e-3)
    v = check_demonstration(t, NAMES, q, "right")
    assert not v.accepted
    (reason,) = [r for r in v.reasons if r.startswith("gripper")]
    assert reason.startswith("gripper 3.0 cm into the table at t=1.20 s"), reason
    assert v.figures["fingertip_height_m"] == pytest.approx(-depth, abs=2e-3)
    # The same dip beside the table is no collision.
    beside = check_demonstration(t, NAMES, q, "right", FeasibilityConfig(table_x=[1.0, 1.5]))
    assert not any(r.startswith("gripper") for r in beside.reasons), beside.reasons
    assert beside.figures["fingertip_height_m"] == math.inf


def test_a_joint_faster_than_baxter_is_refused_with_its_speed() -> None:
    t, q = reach(duration=2.0)
    # S1 swings at up to 3 rad/s (Baxter: 2 rad/s), noise on top.
    q[:, 1] += (3.0 / (2 * np.pi * 1.5)) * np.sin(2 * np.pi * 1.5 * t)
    v = check_demonstration(t, NAMES, q, "right")
    assert not v.accepted
    (reason,) = v.reasons
    assert reason.startswith("right_s1 moves at ") and "over the 2.00 rad/s limit" in reason
    assert 2.6 < numbers(reason)[1] < 3.2, reason  # the 99th percentile of the smoothed speed
    assert v.figures["speed_ratio"] > 1.3
    # Allowed when the limit is raised (the fraction is a config threshold).
    assert check_demonstration(t, NAMES, q, "right", FeasibilityConfig(speed_limit_fraction=2.0)).accepted


def test_every_reason_that_applies_is_given() -> None:
    t, q = reach(duration=2.0)
    q[:, 1] += (3.0 / (2 * np.pi * 1.5)) * np.sin(2 * np.pi * 1.5 * t)
    q[:, 0] = UPPER[0]
    v = check_demonstration(t, NAMES, q, "right")
    assert [r.split()[0] for r in v.reasons] == ["right_s0", "right_s1"]
    assert "; " in v.summary()


def test_without_the_wrist_joints_the_table_check_is_said_to_be_skipped() -> None:
    t, q = reach()
    v = check_demonstration(t, NAMES[:4], q[:, :4], "right")
    assert v.accepted and "fingertip_height_m" not in v.figures
    assert v.notes == ("table not checked: the trajectory lacks right_w0, right_w1, right_w2",)
    assert "table not checked" in v.summary()


def test_disabled_accepts_and_says_so() -> None:
    t, q = reach()
    q[:, 0] = UPPER[0]
    v = check_demonstration(t, NAMES, q, "right", FeasibilityConfig(enabled=False))
    assert v.accepted and v.notes == ("not checked: feasibility.enabled is false",)


@pytest.mark.parametrize("bad, match", [
    (dict(times=np.array([0.0, 0.1, 0.1])), "times must increase"),
    (dict(names=("left_s0",) + NAMES[1:]), "joints of the right arm"),
    (dict(positions=np.zeros((3, 6))), "positions must have shape"),
    (dict(arm="middle"), "unknown arm"),
    (dict(positions=np.full((3, 7), np.nan)), "finite"),
])
def test_bad_input_is_a_clear_error(bad: dict, match: str) -> None:
    args = dict(times=np.array([0.0, 0.1, 0.2]), names=NAMES, positions=np.zeros((3, 7)),
                arm="right")
    args.update(bad)
    with pytest.raises(ValueError, match=match):
        check_demonstration(**args)


@pytest.mark.parametrize("field, value", [
    ("table_x", [1.0, 0.5]), ("table_margin_m", math.nan), ("max_at_limit_fraction", 1.0),
    ("speed_window_s", 0.0), ("speed_percentile", 20.0), ("speed_limit_fraction", -1.0),
    ("limit_band_rad", -0.1),
])
def test_config_is_validated(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        FeasibilityConfig(**{field: value})
