"""Safety layer: each guard on its own, the combined command, and never-NaN properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from protocol import kinematics
from protocol.baxter import LOWER, MAX_SPEED, UPPER
from services.executor import ik
from services.executor.safety import (
    SafeCommand,
    SafetyLimits,
    SafetyState,
    TableGuard,
    clamp_to_limits,
    deadman,
    keep_above_table,
    limit_step,
    limit_velocity,
    make_hold_here,
    make_safe_command,
    needs_catch_up,
    refuse_non_finite,
    table_margin,
)

MID = (LOWER + UPPER) / 2


# --------------------------------------------------------------------------- config


def test_default_limits_are_baxters() -> None:
    lim = SafetyLimits()
    assert np.array_equal(lim.lower, LOWER) and np.array_equal(lim.upper, UPPER)
    assert np.array_equal(lim.speed, MAX_SPEED)
    assert lim.deadman_timeout == 0.2
    assert np.allclose(SafetyLimits(speed_scale=0.5).speed, MAX_SPEED / 2)


@pytest.mark.parametrize("kwargs", [
    {"lower": LOWER - 0.1},  # wider than Baxter
    {"upper": UPPER + 0.1},
    {"lower": UPPER - 0.01, "upper": UPPER - 0.02},  # lower > upper
    {"max_speed": MAX_SPEED * 2},
    {"max_speed": np.zeros(7)},
    {"speed_scale": 0.0},
    {"speed_scale": 1.5},
    {"max_step": -1.0},
    {"deadman_timeout": 0.0},
    {"deadman_timeout": math.nan},
    {"lower": np.zeros(6)},
    {"joint_names": ("a", "b")},
])
def test_limits_validation(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        SafetyLimits(**kwargs)


def test_limits_and_state_are_immutable() -> None:
    lim = SafetyLimits()
    with pytest.raises(ValueError):
        lim.lower[0] = 0.0
    src = MID.copy()
    state = SafetyState(last_sent=src)
    src[0] = 99.0  # the record holds its own copy
    assert state.last_sent[0] == MID[0]
    with pytest.raises(ValueError):
        state.last_sent[0] = 1.0


# --------------------------------------------------------------------------- guards


def test_clamp_to_limits_clips_and_reports() -> None:
    q = MID.copy()
    q[1] = UPPER[1] + 0.5
    q[3] = LOWER[3] - 0.5
    out, mask = clamp_to_limits(q)
    assert out[1] == UPPER[1] and out[3] == LOWER[3]
    assert mask.tolist() == [False, True, False, True, False, False, False]


def test_limit_velocity_bounds_the_move_per_dt() -> None:
    prev = MID.copy()
    target = prev + 1.0
    out, mask = limit_velocity(target, prev, 0.01, MAX_SPEED)
    assert np.allclose(out - prev, MAX_SPEED * 0.01)
    assert mask.all()
    small = prev + 0.001
    out, mask = limit_velocity(small, prev, 0.01, MAX_SPEED)
    assert np.array_equal(out, small) and not mask.any()


@pytest.mark.parametrize("dt", [0.0, -0.1, math.nan, math.inf])
def test_limit_velocity_allows_no_motion_for_a_bad_dt(dt: float) -> None:
    prev = MID.copy()
    out, _ = limit_velocity(prev + 0.5, prev, dt, MAX_SPEED)
    assert np.array_equal(out, prev)


def test_limit_step_bounds_distance_from_measured() -> None:
    cur = MID.copy()
    target = cur + np.array([0.5, -0.5, 0.1, 0.0, 0.3, -0.3, 0.2])
    out, mask = limit_step(target, cur, 0.25)
    assert np.all(np.abs(out - cur) <= 0.25 + 1e-12)
    assert mask.tolist() == [True, True, False, False, True, True, False]


def test_refuse_non_finite_names_the_joints() -> None:
    q = MID.copy()
    assert refuse_non_finite(q) is None
    q[2] = math.nan
    q[6] = math.inf
    msg = refuse_non_finite(q, tuple(f"right_{s}" for s in ("s0", "s1", "e0", "e1", "w0", "w1",
                                                             "w2")))
    assert msg is not None and "right_e0" in msg and "right_w2" in msg and "right_s0" not in msg


def test_deadman_holds_after_200ms() -> None:
    assert deadman(10.0, 10.19) == "pass"
    assert deadman(10.0, 10.2) == "pass"
    assert deadman(10.0, 10.21) == "hold"
    assert deadman(None, 10.0) == "hold"
    assert deadman(10.0, math.nan) == "hold"
    assert deadman(10.5, 10.0) == "hold"  # target from the future: clock jumped
    assert deadman(10.0, 10.3, timeout=0.5) == "pass"


# --------------------------------------------------------------------------- combined

ARM = SafetyLimits.for_arm("right")


def _running_state(q: np.ndarray, now: float) -> SafetyState:
    return SafetyState(last_sent=q, last_sent_stamp=now - 0.01, measured=q,
                       last_target_stamp=now)


def test_in_range_target_passes_unchanged() -> None:
    q = MID.copy()
    target = q + 0.005
    cmd = make_safe_command(target, _running_state(q, 5.0), 5.0, ARM)
    assert not cmd.held and cmd.reasons == [] and not cmd.clamped.any()
    assert np.array_equal(cmd.positions_sent, target)


def test_combined_clamps_to_position_limits() -> None:
    q = UPPER - 0.001
    cmd = make_safe_command(UPPER + 1.0, _running_state(q, 5.0), 5.0, ARM)
    assert np.array_equal(cmd.positions_sent, UPPER)
    assert cmd.clamped.all() and any("position limits" in r for r in cmd.reasons)


def test_combined_rate_limits_and_converges() -> None:
    lim = SafetyLimits(speed_scale=0.5)
    q = MID.copy()
    goal = q + np.array([0.3, -0.2, 0.1, 0.2, 0.5, -0.4, 0.3])
    state = SafetyState(last_sent=q, last_sent_stamp=0.0, measured=q, last_target_stamp=0.0)
    now = 0.0
    for _ in range(200):  # 2 s at 100 Hz, the arm tracking perfectly
        now += 0.01
        state = state.with_target_stamp(now)
        cmd = make_safe_command(goal, state, now, lim)
        step = np.abs(cmd.positions_sent - state.last_sent)
        assert np.all(step <= lim.speed * 0.01 + 1e-12)
        state = state.with_sent(cmd, now).with_measured(cmd.positions_sent)
    assert np.allclose(state.last_sent, goal)


def test_speed_fraction_only_slows_and_is_validated() -> None:
    lim = SafetyLimits(speed_scale=0.5)
    q = MID.copy()
    state = SafetyState(last_sent=q, last_sent_stamp=0.0, measured=q, last_target_stamp=0.01)
    goal = q + 0.2
    full = make_safe_command(goal, state, 0.01, lim)
    slow = make_safe_command(goal, state, 0.01, lim, speed_fraction=0.25)
    np.testing.assert_allclose(np.abs(full.positions_sent - q), lim.speed * 0.01)
    np.testing.assert_allclose(np.abs(slow.positions_sent - q), 0.25 * lim.speed * 0.01)
    assert any("0.25 of the speed limit" in r for r in slow.reasons)
    for bad in (0.0, -0.5, 1.5, math.nan):
        with pytest.raises(ValueError, match="speed_fraction"):
            make_safe_command(goal, state, 0.01, lim, speed_fraction=bad)


def test_needs_catch_up_when_any_joint_is_far_or_nothing_is_measured() -> None:
    q = MID.copy()
    assert not needs_catch_up(q + 0.1, q, 0.15)
    far = q.copy()
    far[3] += 0.2
    assert needs_catch_up(far, q, 0.15)
    assert needs_catch_up(q, None, 0.15)
    nan = q.copy()
    nan[0] = math.nan
    assert needs_catch_up(nan, q, 0.15)


def test_combined_step_limit_against_measured() -> None:
    q = MID.copy()
    lim = SafetyLimits(max_step=0.05)
    # The arm was pushed away: measured 0.1 rad off the last command on s0.
    meas = q.copy()
    meas[0] -= 0.1
    state = SafetyState(last_sent=q, last_sent_stamp=0.99, measured=meas, last_target_stamp=1.0)
    cmd = make_safe_command(q + 0.01, state, 1.0, lim)
    # s0 may not be sent further than max_step from where the arm is; velocity bound holds.
    assert abs(cmd.positions_sent[0] - q[0]) <= lim.speed[0] * 0.01 + 1e-12
    assert cmd.clamped[0] and any("step limited" in r for r in cmd.reasons)


def test_combined_refuses_nan_and_holds_last_sent() -> None:
    q = MID.copy()
    target = q.copy()
    target[3] = math.nan
    cmd = make_safe_command(target, _running_state(q, 2.0), 2.0, ARM)
    assert cmd.held and np.array_equal(cmd.positions_sent, q)
    assert any("right_e1" in r for r in cmd.reasons)


def test_combined_deadman_holds_after_200ms() -> None:
    q = MID.copy()
    state = SafetyState(last_sent=q, last_sent_stamp=1.0, measured=q + 0.01,
                        last_target_stamp=1.0)
    fresh = make_safe_command(q + 0.01, state, 1.19, ARM)
    assert not fresh.held
    stale = make_safe_command(q + 0.01, state, 1.21, ARM)
    assert stale.held and np.array_equal(stale.positions_sent, q)  # last sent, not measured
    assert "deadman" in stale.reasons[0]


def test_hold_without_sent_uses_measured_clamped_and_without_anything_sends_nothing() -> None:
    meas = UPPER + 0.01  # a joint state slightly past the limits
    cmd = make_safe_command(None, SafetyState(measured=meas), 0.0, ARM)
    assert cmd.held and np.array_equal(cmd.positions_sent, UPPER)
    nothing = make_safe_command(MID, SafetyState(last_target_stamp=0.0), 0.0, ARM)
    assert nothing.held and nothing.positions_sent is None


def test_first_command_moves_gently_from_measured() -> None:
    meas = MID.copy()
    state = SafetyState(measured=meas, last_target_stamp=0.0)
    cmd = make_safe_command(meas + 1.0, state, 0.0, ARM)
    assert not cmd.held
    assert np.allclose(cmd.positions_sent - meas, MAX_SPEED * ARM.nominal_dt)


def test_wrong_shape_is_refused() -> None:
    cmd = make_safe_command(np.zeros(6), _running_state(MID, 1.0), 1.0, ARM)
    assert cmd.held and "shape" in cmd.reasons[0]


def test_after_a_pause_motion_restarts_gently() -> None:
    q = MID.copy()
    # Last command 5 s ago, but a fresh target now: dt is capped at the deadman timeout.
    state = SafetyState(last_sent=q, last_sent_stamp=0.0, measured=q, last_target_stamp=5.0)
    cmd = make_safe_command(q + 2.0, state, 5.0, SafetyLimits(max_step=10.0))
    assert np.all(np.abs(cmd.positions_sent - q) <= MAX_SPEED * 0.2 + 1e-12)


def test_a_restarted_robot_clock_holds_and_moves_from_the_measured_position() -> None:
    """A new simulator (clock back at 2.6 s) while the last command went out at 45 s from
    another posture: neither the hold nor the rate limit may use that stale command."""
    old_posture, home = MID + 0.5, MID.copy()
    state = SafetyState(last_sent=old_posture, last_sent_stamp=45.0, measured=home,
                        last_target_stamp=2.6)
    held = make_safe_command(None, state, 2.6, ARM)
    assert held.held and np.array_equal(held.positions_sent, home)
    moved = make_safe_command(home + 0.5, state, 2.6, ARM)
    assert np.allclose(moved.positions_sent - home, MAX_SPEED * ARM.nominal_dt)
    # Idle for longer than sent_valid_s: the same, from where the arm is.
    idle = SafetyState(last_sent=old_posture, last_sent_stamp=1.0, measured=home,
                       last_target_stamp=1.0 + ARM.sent_valid_s + 0.1)
    assert np.array_equal(make_safe_command(None, idle, 1.0 + ARM.sent_valid_s + 0.1, ARM)
                          .positions_sent, home)


# --------------------------------------------------------------------------- properties

finite_in_limits = arrays(np.float64, 7, elements=st.floats(-1.0, 1.0)).map(
    lambda u: np.clip(LOWER + (u + 1.0) / 2.0 * (UPPER - LOWER), LOWER, UPPER))
any_floats = arrays(np.float64, 7, elements=st.floats(allow_nan=True, allow_infinity=True,
                                                      width=64))


@settings(max_examples=300, deadline=None)
@given(target=st.one_of(st.none(), any_floats),
       last_sent=st.one_of(st.none(), finite_in_limits),
       measured=st.one_of(st.none(), any_floats),
       sent_age=st.floats(-1.0, 5.0),
       target_age=st.one_of(st.none(), st.floats(-1.0, 1.0)),
       speed_scale=st.floats(0.05, 1.0),
       max_step=st.floats(0.01, 1.0))
def test_never_outputs_nan_and_respects_every_bound(target, last_sent, measured, sent_age,
                                                   target_age, speed_scale,
                                                   max_step) -> None:
    now = 100.0
    lim = SafetyLimits(speed_scale=speed_scale, max_step=max_step)
    state = SafetyState(last_sent=last_sent,
                        last_sent_stamp=None if last_sent is None else now - sent_age,
                        measured=measured,
                        last_target_stamp=None if target_age is None else now - target_age)
    cmd = make_safe_command(target, state, now, lim)
    assert cmd.clamped.shape == (7,)
    # The reference: the last sent command while recent on this clock, else the measured one.
    age = None if state.last_sent_stamp is None else now - state.last_sent_stamp  # as rounded
    recent = last_sent is not None and age is not None and 0.0 <= age <= lim.sent_valid_s
    meas_ok = measured is not None and bool(np.isfinite(measured).all())
    if cmd.positions_sent is None:
        assert cmd.held and not recent
        return
    out = cmd.positions_sent
    assert np.isfinite(out).all()
    assert np.all(out >= lim.lower) and np.all(out <= lim.upper)
    if recent:
        ref, dt = last_sent, min(age, lim.deadman_timeout)
    else:
        assert meas_ok
        ref, dt = np.clip(measured, lim.lower, lim.upper), lim.nominal_dt
    if cmd.held:
        assert np.array_equal(out, np.clip(ref, lim.lower, lim.upper))
    else:
        assert np.all(np.abs(out - ref) <= lim.speed * dt + 1e-9)
    if not cmd.held:
        assert target is not None and np.isfinite(target).all()
        assert target_age is not None and abs(target_age) <= lim.deadman_timeout
        # Unchanged joints are exactly the requested ones.
        assert np.array_equal(out[~cmd.clamped], np.asarray(target)[~cmd.clamped])


@settings(max_examples=200, deadline=None)
@given(q=any_floats)
def test_guards_never_produce_nan_from_finite_references(q) -> None:
    ref = MID
    finite = np.isfinite(q)
    for out, _ in (clamp_to_limits(q), limit_velocity(q, ref, 0.01), limit_step(q, ref, 0.2)):
        # NaN in, NaN out for that joint (refuse_non_finite stops it before): finite stays.
        assert np.isfinite(out[finite]).all()
    assert (refuse_non_finite(q) is None) == bool(finite.all())


def test_hold_here_holds_the_measured_position_not_the_last_command() -> None:
    """After a collision the last command is inside what the arm hit: hold where it is."""
    lim = SafetyLimits()
    sent = np.zeros(7)
    measured = np.full(7, 0.05)
    measured[1] = 5.0  # past S1's limit: clamped, as any hold is
    state = SafetyState(sent, 1.0, measured, 1.0)
    cmd = make_hold_here(state, 1.01, lim)
    assert cmd.held and cmd.reasons == ["hold here: at the measured position"]
    expected = measured.copy()
    expected[1] = lim.upper[1]
    np.testing.assert_array_equal(cmd.positions_sent, expected)
    # Without a valid measurement it holds the last command, as an ordinary hold does.
    bad = SafetyState(sent, 1.0, np.full(7, np.nan), 1.0)
    cmd = make_hold_here(bad, 1.01, lim)
    assert cmd.held and "no valid joint state" in cmd.reasons[0]
    np.testing.assert_array_equal(cmd.positions_sent, sent)


# --------------------------------------------------------------------------- table guard

GUARD = TableGuard(x_range=(0.35, 1.45), y_range=(-0.6, 0.6), z=-0.18, clearance=0.02)
# (2 cm rather than the default 5: the poses below are picked for it)


def _hand(q: np.ndarray) -> np.ndarray:
    return kinematics.fk_all("right", q)


def _down(x: float, y: float, z: float, seed: np.ndarray | None = None) -> np.ndarray:
    res = ik.solve_down("right", np.array([x, y, z]), math.pi, seed)
    assert res.ok, res
    return res.q


def _step(q_to: np.ndarray) -> SafeCommand:
    return SafeCommand(q_to.copy(), np.zeros(7, bool), [], False)


def test_a_step_into_the_table_stops_at_its_keep_out() -> None:
    """Hand frame from 12 cm above the table top to 5 cm below it, gripper down: the finger
    tips (7 cm below the hand frame) must stay ``clearance`` above the top."""
    q_from = _down(0.65, -0.4, GUARD.z + 0.12)
    q_to = _down(0.65, -0.4, GUARD.z - 0.05, q_from)
    assert table_margin(_hand(q_from), GUARD) > 0 > table_margin(_hand(q_to), GUARD)
    out = keep_above_table(_step(q_to), q_from, None, GUARD, _hand)
    assert table_margin(_hand(out.positions_sent), GUARD) >= 0.0
    assert not out.held and out.clamped.any() and "table:" in out.reasons[-1]
    # It got as far as the keep-out allows: most of the way down (the finger tips reach it
    # after 18 % of the straight step), not stopped where it was.
    assert np.linalg.norm(out.positions_sent - q_to) < 0.9 * np.linalg.norm(q_from - q_to)
    # Each joint moved part of the way, none past its target.
    frac = (out.positions_sent - q_from) / np.where(q_to == q_from, 1.0, q_to - q_from)
    assert np.all((frac >= -1e-9) & (frac <= 1 + 1e-9))


def test_a_hand_held_at_the_table_still_slides_along_it() -> None:
    """Down and sideways at once, from the keep-out's edge: the downward part is refused, the
    sideways part goes through (joint by joint), so the hand moves along the table."""
    q_from = _down(0.65, -0.4, GUARD.z + 0.09)  # finger tips 2 cm above the top: on the edge
    q_to = _down(0.65, -0.25, GUARD.z + 0.02, q_from)  # 15 cm sideways and 7 cm down
    out = keep_above_table(_step(q_to), q_from, None, GUARD, _hand)
    assert table_margin(_hand(out.positions_sent), GUARD) >= table_margin(_hand(q_from), GUARD) - 1e-9
    moved = _hand(out.positions_sent)[-1, :3, 3] - _hand(q_from)[-1, :3, 3]
    assert moved[1] > 0.03, f"the hand did not slide: moved {moved.round(3)}"


def _passed(out: SafeCommand, cmd: SafeCommand) -> None:
    """``out`` sends what ``cmd`` would, with no table reason added."""
    np.testing.assert_array_equal(out.positions_sent, cmd.positions_sent)
    assert out.reasons == cmd.reasons and not out.clamped.any()


def test_the_guard_lets_through_what_stays_above_or_beside_the_table_or_climbs_out() -> None:
    q_high = _down(0.65, -0.4, GUARD.z + 0.12)
    q_higher = _down(0.65, -0.4, GUARD.z + 0.2, q_high)
    cmd = _step(q_higher)
    _passed(keep_above_table(cmd, q_high, None, GUARD, _hand), cmd)
    # Beside the table (in front of its near edge) a low hand is no concern of the guard.
    q_side = _down(0.25, -0.6, GUARD.z + 0.05)
    q_side_low = _down(0.25, -0.6, GUARD.z - 0.1, q_side)
    assert table_margin(_hand(q_side_low), GUARD) == math.inf
    cmd = _step(q_side_low)
    _passed(keep_above_table(cmd, q_side, None, GUARD, _hand), cmd)
    # An arm already inside the keep-out may climb out, but not go deeper.
    q_in = _down(0.65, -0.4, GUARD.z + 0.07)  # finger tips at the table top: 2 cm inside
    q_in_higher = _down(0.65, -0.4, GUARD.z + 0.08, q_in)
    cmd = _step(q_in_higher)
    out = keep_above_table(cmd, q_in, None, GUARD, _hand)
    _passed(out, cmd)
    assert out.table_margin == pytest.approx(table_margin(_hand(q_in_higher), GUARD))
    q_in_deeper = _down(0.65, -0.4, GUARD.z + 0.03, q_in)
    out = keep_above_table(_step(q_in_deeper), q_in, None, GUARD, _hand)
    assert table_margin(_hand(out.positions_sent), GUARD) >= table_margin(_hand(q_in), GUARD)
    # Held commands and a missing start pass as they are.
    held = SafeCommand(q_in_deeper, np.ones(7, bool), ["hold"], True)
    assert keep_above_table(held, q_in, None, GUARD, _hand) is held
    assert keep_above_table(_step(q_in_deeper), None, None, GUARD, _hand).positions_sent is not None


def test_a_table_guard_refuses_a_meaningless_table() -> None:
    with pytest.raises(ValueError, match="x_range"):
        TableGuard(x_range=(1.0, 0.5))
    with pytest.raises(ValueError, match="clearance"):
        TableGuard(clearance=-0.01)
