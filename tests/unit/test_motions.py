"""Motion generators: min-jerk, Cartesian lines, retargeting, transport, align; and the guarded
press (services/executor/press.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from protocol import kinematics
from protocol.baxter import LOWER, MAX_SPEED, UPPER, forward_kinematics
from services.executor import ik, press
from services.executor import motions as m

# --------------------------------------------------------------------------- min-jerk


def test_min_jerk_endpoints_and_rest_at_both_ends() -> None:
    q0 = np.array([0.1, -0.5, 1.0, 1.2, -1.0, 1.0, 0.3])
    q1 = q0 + np.array([0.4, 0.2, -0.3, 0.1, 0.5, -0.2, 1.0])
    dt = 0.001
    times, q = m.min_jerk(q0, q1, 2.0, dt)
    assert times[0] == 0.0 and times[-1] == 2.0
    assert np.all(np.diff(times) <= dt + 1e-12)
    assert np.array_equal(q[0], q0) and np.array_equal(q[-1], q1)
    vel = np.diff(q, axis=0) / np.diff(times)[:, None]
    peak = 1.875 * np.abs(q1 - q0) / 2.0
    # End velocities vanish (first differences are O(dt^2) there), the middle one peaks.
    assert np.all(np.abs(vel[0]) < 1e-4 * peak.max()) and np.all(np.abs(vel[-1]) < 1e-4)
    assert np.allclose(np.abs(vel).max(axis=0), peak, rtol=1e-3)
    acc = np.diff(vel, axis=0) / dt
    assert np.abs(acc[0]).max() < 1e-2 and np.abs(acc[-1]).max() < 1e-2
    # Monotone from q0 to q1 in every joint: no overshoot.
    assert np.all(np.diff(q, axis=0) * np.sign(q1 - q0) >= -1e-15)


def test_min_jerk_phase_derivatives_vanish_at_the_ends() -> None:
    h = 1e-5
    for t in (0.0, 1.0):
        assert abs(float(m.min_jerk_s(t + h) - m.min_jerk_s(t - h))) / (2 * h) < 1e-8
    assert m.min_jerk_s(0.0) == 0.0 and m.min_jerk_s(1.0) == 1.0
    assert np.isclose(m.min_jerk_s(0.5), 0.5)


def test_min_jerk_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        m.min_jerk(np.zeros(7), np.zeros(6), 1.0, 0.01)
    with pytest.raises(ValueError):
        m.min_jerk(np.zeros(7), np.zeros(7), 0.0, 0.01)
    with pytest.raises(ValueError):
        m.min_jerk(np.full(7, np.nan), np.zeros(7), 1.0, 0.01)


def test_min_jerk_duration_respects_speed_limits() -> None:
    q0, q1 = np.zeros(7), np.array([1.0, 0, 0, 0, 3.0, 0, 0])
    d = m.min_jerk_duration(q0, q1, speed_fraction=0.5)
    times, q = m.min_jerk(q0, q1, d, 0.001)
    vel = np.abs(np.diff(q, axis=0)) / np.diff(times)[:, None]
    assert np.all(vel <= 0.5 * MAX_SPEED + 1e-3)


# --------------------------------------------------------------------------- Cartesian line

Q0 = ik.neutral_down("right")
P0 = forward_kinematics("right", Q0)[:3, 3]
YAW0 = ik.NEUTRAL_DOWN_YAW_RIGHT


def test_cartesian_line_descends_straight_with_gripper_down() -> None:
    p_to = P0 + np.array([0.05, 0.05, -0.22])  # from ~27 cm above the table to ~5 cm
    plan = m.cartesian_line("right", Q0, P0, p_to, YAW0, speed=0.1, dt=0.02)
    assert plan.ok, plan.reason
    assert np.allclose(plan.points[0], P0) and np.allclose(plan.points[-1], p_to)
    direction = (p_to - P0) / np.linalg.norm(p_to - P0)
    for q, p in zip(plan.q, plan.points, strict=True):
        hand = forward_kinematics("right", q)
        assert np.linalg.norm(hand[:3, 3] - p) < 1e-3
        off = hand[:3, 3] - P0
        assert np.linalg.norm(off - (off @ direction) * direction) < 1e-3  # on the line
        assert math.degrees(kinematics.down_angle(hand[:3, :3])) < 0.5
        assert np.all(q >= LOWER) and np.all(q <= UPPER)
    vel = np.abs(np.diff(plan.q, axis=0)) / np.diff(plan.times)[:, None]
    assert np.all(vel <= MAX_SPEED)
    # Minimum-jerk law: peak hand speed is the requested one, and it starts at rest.
    hand_speed = np.linalg.norm(np.diff(plan.points, axis=0), axis=1) / np.diff(plan.times)
    assert hand_speed.max() == pytest.approx(0.1, rel=0.02)
    assert hand_speed[0] < 0.01


def test_cartesian_line_refuses_an_unreachable_point() -> None:
    plan = m.cartesian_line("right", Q0, P0, np.array([1.2, -0.4, -0.1]), YAW0, 0.2, 0.05)
    assert not plan.ok and plan.reason.startswith("unreachable")
    assert plan.q.shape == (0, 7)


def test_cartesian_line_refuses_bad_input() -> None:
    assert not m.cartesian_line("right", Q0, P0, P0 * np.nan, 0.0, 0.1, 0.02).ok
    assert not m.cartesian_line("right", Q0, P0, P0, 0.0, 0.0, 0.02).ok
    assert not m.cartesian_line("right", Q0[:6], P0, P0, 0.0, 0.1, 0.02).ok


def test_cartesian_line_of_zero_length_holds_the_pose() -> None:
    plan = m.cartesian_line("right", Q0, P0, P0, YAW0, 0.1, 0.02)
    assert plan.ok and np.allclose(plan.q, Q0, atol=1e-3)


# --------------------------------------------------------------------------- retarget


def _learned(t: int = 120, n: int = 4) -> np.ndarray:
    s = np.linspace(0.0, 1.0, t)[:, None]
    base = np.array([-0.3, -0.5, 1.0, 1.5])[:n]
    return base + 0.4 * s + 0.25 * np.sin(3 * np.pi * s) * np.arange(1, n + 1) / n


@pytest.mark.parametrize("blend", ["linear", "min_jerk"])
def test_retarget_meets_new_end_points_exactly_and_keeps_the_shape(blend: str) -> None:
    traj = _learned()
    a = traj[0] + np.array([0.05, -0.08, 0.03, 0.1])
    b = traj[-1] + np.array([-0.1, 0.06, 0.12, -0.04])
    out = m.retarget(traj, a, b, blend=blend)
    assert np.array_equal(out[0], a) and np.array_equal(out[-1], b)
    # De-offset curve equals the learned one: only the smooth offset was added.
    s = np.linspace(0, 1, len(traj))[:, None]
    s = s if blend == "linear" else m.min_jerk_s(s)
    offset = (1 - s) * (a - traj[0]) + s * (b - traj[-1])
    rms = float(np.sqrt(np.mean((out - offset - traj) ** 2)))
    assert rms < 1e-12
    # Not a jump: per-sample changes differ from the learned ones by at most the offset's slope.
    d_out, d_traj = np.diff(out, axis=0), np.diff(traj, axis=0)
    bound = 1.875 * np.abs((b - traj[-1]) - (a - traj[0])) / (len(traj) - 1) + 1e-12
    assert np.all(np.abs(d_out - d_traj) <= bound)
    if blend == "min_jerk":
        # The offset is still at both ends: start and end velocities are the learned ones.
        assert np.allclose(d_out[0], d_traj[0], atol=1e-5)
        assert np.allclose(d_out[-1], d_traj[-1], atol=1e-5)


def test_retarget_with_unchanged_end_points_is_the_identity() -> None:
    traj = _learned()
    assert np.allclose(m.retarget(traj, traj[0], traj[-1]), traj, atol=1e-15)


def test_retarget_uses_times_for_uneven_samples() -> None:
    traj = _learned(50)
    times = np.cumsum(np.linspace(0.01, 0.2, 50))
    a, b = traj[0] + 0.1, traj[-1] - 0.1
    out = m.retarget(traj, a, b, blend="linear", times=times)
    tau = ((times - times[0]) / (times[-1] - times[0]))[:, None]
    assert np.allclose(out - traj, (1 - tau) * 0.1 + tau * -0.1)


def test_retarget_rejects_bad_input() -> None:
    traj = _learned()
    with pytest.raises(ValueError):
        m.retarget(traj, traj[0][:3], traj[-1])
    with pytest.raises(ValueError):
        m.retarget(traj, traj[0], traj[-1], blend="cubic")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        m.retarget(traj[:1], traj[0], traj[-1])


# --------------------------------------------------------------------------- transport


def _grasp_and_above_b() -> tuple[np.ndarray, np.ndarray]:
    grasp = ik.solve_down("right", np.array([0.70, -0.45, 0.05]), YAW0, Q0)
    above_b = ik.solve_down("right", np.array([0.60, -0.10, 0.05]), YAW0 - 0.5, Q0)
    assert grasp.ok and above_b.ok
    return grasp.q, above_b.q


def test_transport_keeps_the_gripper_down_and_meets_both_ends() -> None:
    qa, qb = _grasp_and_above_b()
    t = 100
    times = np.linspace(0.0, 6.0, t)
    hump = np.sin(np.linspace(0, np.pi, t))[:, None] * np.array([0.0, -0.3, 0.1, 0.3])
    learned = np.linspace(qa[:4] + 0.05, qb[:4] - 0.05, t) + hump  # demo ends are elsewhere
    plan = m.transport_plan("right", learned, times, qa, qb, YAW0 - 0.5)
    assert plan.ok, plan.reason
    assert plan.q.shape == (t, 7)
    assert np.allclose(plan.q[0], qa, atol=1e-9)
    assert np.allclose(plan.q[-1], qb, atol=2e-3)  # wrist re-solved: within the IK tolerance
    # Arm joints are exactly the retargeted learned ones.
    assert np.allclose(plan.q[:, :4], m.retarget(learned, qa[:4], qb[:4], times=times))
    yaws = []
    for q in plan.q:
        hand = forward_kinematics("right", q)
        assert math.degrees(kinematics.down_angle(hand[:3, :3])) < 1.0
        yaws.append(kinematics.hand_yaw(hand[:3, :3]))
    assert abs(ik.wrap_angle(yaws[-1] - (YAW0 - 0.5))) < math.radians(1.0)
    vel = np.abs(np.diff(plan.q, axis=0)) / np.diff(plan.times)[:, None]
    assert np.all(vel <= MAX_SPEED + 1e-9)


def test_transport_slows_down_a_too_fast_demo() -> None:
    qa, qb = _grasp_and_above_b()
    learned = np.linspace(qa[:4], qb[:4], 30)
    times = np.linspace(0.0, 0.2, 30)  # far too fast for Baxter
    plan = m.transport_plan("right", learned, times, qa, qb, YAW0 - 0.5)
    if plan.ok:
        assert plan.reason.startswith("slowed") and plan.times[-1] > 0.2
        vel = np.abs(np.diff(plan.q, axis=0)) / np.diff(plan.times)[:, None]
        assert np.all(vel <= MAX_SPEED + 1e-9)
    else:
        assert "speed" in plan.reason


def test_transport_refuses_bad_input_and_limit_violations() -> None:
    qa, qb = _grasp_and_above_b()
    times = np.linspace(0, 5, 20)
    learned = np.linspace(qa[:4], qb[:4], 20)
    assert not m.transport_plan("right", learned[:, :3], times, qa, qb, 0.0).ok
    assert not m.transport_plan("right", learned, times[::-1], qa, qb, 0.0).ok
    bad = learned.copy()
    bad[10, 1] = 5.0  # the learned curve swings far past the S1 limit
    plan = m.transport_plan("right", bad, times, qa, qb, 0.0)
    assert not plan.ok and "limits" in plan.reason


# --------------------------------------------------------------------------- guarded insert

# A fixed step of 1 mm per update at any speed (no slow zone, no taper): the guard alone.
FIXED = press.PressSettings(max_step=0.001, speed=1.0, slow_speed=1.0, min_speed_fraction=1.0,
                            max_lead=0.01, max_travel=0.03, timeout_s=10.0)


def test_guarded_insert_descends_in_steps_and_seats_at_threshold() -> None:
    cfg = replace(FIXED, seat_force_n=14.0, abort_force_n=25.0)
    state = press.GuardedInsert.start(0.10, 0.0, cfg)
    z_contact, k = 0.095, 4000.0  # a spring 5 mm below: 4 N per mm of press
    z, t = 0.10, 0.0
    targets = []
    for _ in range(100):
        t += 0.01
        force = k * max(0.0, z_contact - z)
        state, d = state.update(z, force, t)
        if d.terminal:
            break
        targets.append(d.target_z)
        z = d.target_z  # a perfect position servo
    assert d.outcome == "seated" and "14" in d.reason
    assert force >= 14.0 and force < 25.0
    assert np.allclose(np.diff(targets), -0.001)
    assert d.target_z == z  # hold where the hand is


def test_guarded_insert_force_limit_beats_seated() -> None:
    state = press.GuardedInsert.start(0.1, 0.0)
    state, d = state.update(0.099, 30.0, 0.1)
    assert d.outcome == "force_limit"


def test_guarded_insert_timeout_and_travel_limit() -> None:
    cfg = replace(FIXED, timeout_s=1.0, max_travel=0.02)
    state = press.GuardedInsert.start(0.1, 0.0, cfg)
    _, d = state.update(0.1, 0.0, 1.5)
    assert d.outcome == "timeout"
    state = press.GuardedInsert.start(0.1, 0.0, cfg)
    z = 0.1
    for i in range(100):  # nothing under the block: it sinks freely
        state, d = state.update(z, 0.0, 0.01 * i)
        if d.terminal:
            break
        assert d.target_z >= 0.1 - 0.02 - 1e-12  # never commanded below the travel floor
        z = d.target_z
    assert d.outcome == "travel_limit"


def test_guarded_insert_seat_samples_filter_a_spike() -> None:
    state = press.GuardedInsert.start(0.1, 0.0, press.PressSettings(seat_samples=3))
    state, d = state.update(0.1, 15.0, 0.01)
    assert d.outcome == "descend"
    state, d = state.update(0.1, 2.0, 0.02)  # spike over, counter resets
    state, d = state.update(0.1, 15.0, 0.03)
    state, d = state.update(0.1, 15.0, 0.04)
    assert d.outcome == "descend"
    state, d = state.update(0.1, 15.0, 0.05)
    assert d.outcome == "seated"


def test_guarded_insert_target_never_runs_far_ahead_of_the_hand() -> None:
    cfg = replace(FIXED, max_lead=0.003)
    state = press.GuardedInsert.start(0.1, 0.0, cfg)
    for i in range(10):  # the hand is stuck at 0.1 and force stays low
        state, d = state.update(0.1, 1.0, 0.01 * i)
    assert d.outcome == "descend" and d.target_z == pytest.approx(0.097)


def test_guarded_insert_fault_on_nan_and_terminal_is_sticky() -> None:
    state = press.GuardedInsert.start(0.1, 0.0)
    state, d = state.update(0.1, 1.0, 0.01)
    last = d.target_z
    state, d = state.update(0.1, math.nan, 0.02)
    assert d.outcome == "fault" and d.target_z == last
    state, d2 = state.update(0.09, 100.0, 0.03)
    assert d2.outcome == "fault" and d2.target_z == last


def test_guarded_insert_nan_force_after_contact_is_a_fault_not_a_crash() -> None:
    state = press.GuardedInsert.start(0.1, 0.0)
    state, d = state.update(0.1, 5.0, 0.02)  # touching: the tapered speed uses the force
    assert state.touched
    state, d = state.update(0.1, math.nan, 0.04)
    assert d.outcome == "fault"


def test_press_speed_is_fast_in_free_air_slow_near_the_seat_and_tapers_with_force() -> None:
    """The speed policy (the executor's defaults): 5 mm/s in free air, 2.5 mm/s from the
    slow zone above B's stud tops to the seat or once touching, and down to a fifth of that
    as the force nears the seat force; each step is speed x time since the last update,
    capped at max_step after a stall."""
    c = press.PressSettings()
    seated, studs = 0.05, 0.006
    gi = press.GuardedInsert.start(0.08, 0.0, c, seated_z=seated, stud_height=studs)
    assert gi.speed_at(0.08, 0.0, False) == c.speed  # far above: free air
    top = seated + studs + c.slow_zone  # where the slow zone starts, from above
    assert gi.speed_at(top + 1e-4, 0.0, False) == c.speed
    assert gi.speed_at(top - 1e-4, 0.0, False) == c.slow_speed
    assert gi.speed_at(seated - c.slow_zone + 1e-4, 0.0, False) == c.slow_speed
    assert gi.speed_at(seated - c.slow_zone - 1e-4, 0.0, False) == c.speed
    # Touching (anywhere): slow, and slower the nearer the force is to the seat force.
    assert gi.speed_at(0.08, c.contact_force_n, True) == c.slow_speed
    half = (c.contact_force_n + c.seat_force_n) / 2
    assert gi.speed_at(0.08, half, True) == pytest.approx(c.slow_speed / 2)
    assert gi.speed_at(0.08, c.seat_force_n - 0.1, True) == \
        pytest.approx(c.slow_speed * c.min_speed_fraction)
    # Without a known seat only touching slows the press.
    blind = press.GuardedInsert.start(0.08, 0.0, c)
    assert blind.speed_at(seated, 0.0, False) == c.speed
    # Steps: speed x dt in free air; one stalled update moves max_step, not the backlog.
    gi, d = gi.update(0.08, 0.0, 0.02)
    assert 0.08 - d.target_z == pytest.approx(c.speed * 0.02)
    gi, d2 = gi.update(0.08, 0.0, 0.52)
    assert d.target_z - d2.target_z == pytest.approx(c.max_step)
    # Touched once: the state remembers it, the force dropping again does not speed it up.
    gi, d3 = gi.update(0.08, 5.0, 0.54)
    gi, d4 = gi.update(0.08, 0.0, 0.56)
    assert gi.touched and d3.target_z - d4.target_z == pytest.approx(c.slow_speed * 0.02)


@pytest.mark.parametrize("kwargs", [
    {"max_step": 0.0}, {"seat_force_n": -1.0}, {"abort_force_n": 10.0}, {"timeout_s": math.inf},
    {"max_travel": 0.0005, "max_step": 0.001}, {"seat_samples": 0}, {"max_lead": 0.0},
    {"contact_force_n": 20.0}, {"slow_speed": 0.01}, {"search_attempts": -1},
])
def test_press_settings_validation(kwargs: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs)).split("_")[0]):
        press.PressSettings(**kwargs)


def test_press_start_refuses_a_bad_seat() -> None:
    with pytest.raises(ValueError):
        press.GuardedInsert.start(0.1, 0.0, seated_z=math.nan, stud_height=0.006)
    with pytest.raises(ValueError):
        press.GuardedInsert.start(0.1, 0.0, seated_z=0.05, stud_height=-0.001)


# --------------------------------------------------------------------------- align


def test_align_correction_moves_the_target_by_the_offset() -> None:
    c = m.align_correction(np.array([0.60, -0.20]), np.array([0.605, -0.192]),
                           np.array([0.6, -0.2, 0.05]))
    assert c.ok
    assert np.allclose(c.target, [0.605, -0.192, 0.05])
    assert np.allclose(c.offset, [0.005, 0.008])


def test_align_correction_refuses_large_or_bad_offsets() -> None:
    tgt = np.array([0.6, -0.2, 0.05])
    c = m.align_correction(np.array([0.60, -0.20]), np.array([0.65, -0.20]), tgt)
    assert not c.ok and "50.0 mm" in c.reason and np.array_equal(c.target, tgt)
    c = m.align_correction(np.array([np.nan, -0.2]), np.array([0.6, -0.2]), tgt)
    assert not c.ok and np.isfinite(c.target).all()
    c = m.align_correction(np.array([0.6, -0.2]), np.array([0.61, -0.2]), tgt, gain=0.5)
    assert c.ok and np.allclose(c.offset, [0.005, 0.0])


@pytest.mark.parametrize("x, y", [(0.6, -0.45), (0.7, -0.3), (0.75, -0.1), (0.65, 0.0)])
def test_pick_approach_from_38cm_above_the_table_is_plannable(x: float, y: float) -> None:
    table_z = -0.17  # DESIGN.md §7: the table is 0.15-0.2 m below the torso origin
    above = np.array([x, y, table_z + m.APPROACH_HEIGHT])
    grasp = np.array([x, y, table_z + 0.03])
    start = ik.solve_down("right", above, YAW0, Q0)
    assert start.ok, start.reason
    plan = m.cartesian_line("right", start.q, above, grasp, YAW0, speed=0.1, dt=0.05)
    assert plan.ok, plan.reason
    assert np.linalg.norm(forward_kinematics("right", plan.q[-1])[:3, 3] - grasp) < 1e-3


def test_contact_point_recovers_where_a_force_acts_including_its_lateral_part() -> None:
    plane = -0.073  # A's underside below the sensor origin
    rng = np.random.default_rng(4)
    for _ in range(20):
        r = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.015, 0.015), plane])
        f = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(5, 20)])
        at = press.contact_point(f, np.cross(r, f), plane)
        assert at is not None
        np.testing.assert_allclose(at, r[:2], atol=1e-12)
    # Ignoring the lateral force would have been millimetres off: a 1 N push at 7 cm.
    r = np.array([0.002, 0.0, plane])
    f = np.array([1.0, 0.0, 14.0])
    tau = np.cross(r, f)
    assert abs(-tau[1] / f[2] - r[0]) > 0.004
    # Too little press force, or a bad reading: no answer.
    assert press.contact_point(np.array([0.0, 0.0, 0.5]), np.zeros(3), plane) is None
    assert press.contact_point(np.array([0.0, math.nan, 9.0]), np.zeros(3), plane) is None


def test_mean_detection_takes_medians_and_averages_yaw_modulo_half_a_turn() -> None:
    pos = np.array([[0.70, -0.30, -0.16], [0.702, -0.301, -0.16], [0.75, -0.30, -0.16]])
    # 89 deg and -89 deg are 2 deg apart for a brick: their mean is 90, not 0.
    pos_mean, yaw = m.mean_detection(pos, np.radians([89.0, -89.0, 90.0]))
    np.testing.assert_allclose(pos_mean, [0.702, -0.30, -0.16])  # the stray 0.75 counts little
    assert abs(math.remainder(yaw - math.pi / 2, math.pi)) < 1e-9
    with pytest.raises(ValueError, match="at least one"):
        m.mean_detection(np.zeros((0, 3)), np.zeros(0))
