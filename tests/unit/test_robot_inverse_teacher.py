"""The robot-inverse teacher: the inverted mapping maps back exactly, the Kinect looks like the
real recordings (noise, inferred joints, frame timing), the closed loop helps a lagging robot,
the truth is consistent and everything follows from the seed."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from scipy.signal import savgol_filter

from protocol.kinect import (
    INFERRED,
    JOINT_INDEX,
    KINECT_JOINTS,
    NOT_TRACKED,
    PUPPET_JOINTS,
    TRACKED,
)
from protocol.kinematics import fk_hand
from services.mapper.skeleton_map import MapperConfig, map_frame
from services.smoother.holt import HoltFilter
from sim_bridge.robot_inverse_teacher import (
    HEAD_CAMERA_POSITION,
    TEACHER_TARGET,
    FeedbackLog,
    Task,
    Teacher,
    TeacherConfig,
    round_trip_error,
)

J = JOINT_INDEX


@pytest.fixture(scope="module")
def exact() -> tuple[Teacher, list]:
    teacher = Teacher(config=TeacherConfig(noise=False, seed=2), demos=2)
    return teacher, teacher.frames()


@pytest.fixture(scope="module")
def noisy() -> tuple[Teacher, list]:
    teacher = Teacher(config=TeacherConfig(seed=5), demos=3)
    return teacher, teacher.frames()


# --------------------------------------------------------------------------- the mapping


def test_exact_skeleton_maps_back_to_the_intended_angles(exact) -> None:
    teacher, frames = exact
    err = round_trip_error(teacher, frames)
    assert not np.isnan(err).any(), "every frame must be mappable"
    assert np.degrees(err.max()) < 1e-6
    # ... and those angles put Baxter's hand on the planned path (the IK's job).
    hands = np.stack([fk_hand("right", f.q_command)[:3, 3] for f in frames if f.demo >= 0])
    want = np.stack([f.robot_hand_intended for f in frames if f.demo >= 0])
    assert np.abs(hands - want).max() < 2e-3


@pytest.mark.parametrize("arm, mirror", [("left", False), ("right", True), ("left", True)])
def test_inversion_holds_for_the_left_arm_and_mirror_mode(arm: str, mirror: bool) -> None:
    cfg = TeacherConfig(noise=False, mapper=MapperConfig(mirror=mirror), lead_in_s=3.5)
    teacher = Teacher(Task.default(arm), cfg, demos=1)
    frames = teacher.frames()
    err = round_trip_error(teacher, frames)
    assert not np.isnan(err).any()
    assert np.degrees(err.max()) < 1e-6


def test_noisy_skeleton_maps_within_a_few_degrees(noisy) -> None:
    teacher, frames = noisy
    err = np.degrees(round_trip_error(teacher, [f for f in frames if not f.dropped],
                                      use_noisy=True))
    rms = np.sqrt(np.nanmean(err**2, axis=0))
    assert np.all(rms < 3.0), f"S0, S1, E0, E1 RMS {rms} deg"
    assert np.isnan(err).mean() < 0.01


def test_person_stands_across_the_table_about_two_metres_from_the_camera(exact) -> None:
    teacher, frames = exact
    base = frames[0].true_base
    dist = np.linalg.norm(base[J["SpineBase"]] - np.asarray(HEAD_CAMERA_POSITION))
    assert 1.6 < dist < 2.3
    assert base[J["SpineBase"]][0] > 1.55  # behind the table's far edge (x = 1.45)
    assert base[J["Head"]][2] > base[J["SpineMid"]][2] > base[J["SpineBase"]][2]
    # Human proportions: shoulder width, upper arm and forearm lengths.
    assert np.linalg.norm(base[J["ShoulderLeft"]] - base[J["ShoulderRight"]]) == pytest.approx(0.38, abs=0.02)
    for f in frames[::50]:
        b = f.true_base
        assert np.linalg.norm(b[J["ElbowRight"]] - b[J["ShoulderRight"]]) == pytest.approx(0.30, abs=1e-6)
        assert np.linalg.norm(b[J["HandRight"]] - b[J["ElbowRight"]]) == pytest.approx(0.33, abs=1e-6)


def test_kinect_frame_convention(exact) -> None:
    teacher, frames = exact
    p = np.array([[1.5, 0.2, -0.1], [0.3, -0.4, 0.5]])
    np.testing.assert_allclose(teacher.to_base(teacher.to_kinect(p)), p, atol=1e-12)
    k = frames[0].true_kinect
    assert np.all(k[:, 2] > 1.0)  # in front of the sensor
    up = teacher.to_kinect(np.array([1.5, 0.0, 0.1])) - teacher.to_kinect(np.array([1.5, 0.0, 0.0]))
    assert up[1] > 0.05  # y up (tilted: the head camera looks 50 deg down)
    # x to the sensor's left: the person's right hand (base +y side) has the larger x.
    assert k[J["HandRight"], 0] > k[J["HandLeft"], 0]


# --------------------------------------------------------------------------- the Kinect


def _sg_residual_mm(frames: list, joint: str) -> float:
    pos = np.stack([f.positions[J[joint]] for f in frames if not f.dropped])
    res = pos - savgol_filter(pos, 9, 2, axis=0)
    return float(np.sqrt(np.mean(res**2)) * 1000)


def test_noise_matches_the_measured_levels(noisy) -> None:
    _, frames = noisy
    for joint in ("Head", "SpineMid", "SpineShoulder"):
        assert 0.1 <= _sg_residual_mm(frames, joint) <= 0.35, joint
    for joint in ("ShoulderLeft", "ShoulderRight"):
        assert 0.4 <= _sg_residual_mm(frames, joint) <= 1.2, joint
    for joint in ("ElbowRight", "WristRight", "HandRight", "ElbowLeft", "HandLeft"):
        assert 2.0 <= _sg_residual_mm(frames, joint) <= 6.0, joint


def test_inferred_joints_at_the_measured_rates() -> None:
    frames = Teacher(config=TeacherConfig(seed=6), demos=0).frames(until=200.0)
    states = np.stack([f.states for f in frames if not f.dropped])
    assert set(np.unique(states)) <= {INFERRED, TRACKED}  # nothing lost by default
    share = (states == INFERRED).mean(axis=0)
    for hand in ("HandRight", "HandLeft"):
        assert 0.07 <= share[J[hand]] <= 0.15, (hand, share[J[hand]])
    for wrist in ("WristRight", "WristLeft"):
        assert 0.02 <= share[J[wrist]] <= 0.08, (wrist, share[J[wrist]])
    for joint in ("SpineBase", "SpineMid", "SpineShoulder", "HipLeft"):
        assert share[J[joint]] == 0.0


def test_lost_hands_are_nan_and_not_tracked() -> None:
    teacher = Teacher(config=TeacherConfig(seed=1, lost_rate=0.2), demos=0)
    frames = teacher.frames(until=10.0)
    states = np.stack([f.states for f in frames])
    pos = np.stack([f.positions for f in frames])
    lost = states == NOT_TRACKED
    assert 0.1 < lost[:, J["HandRight"]].mean() < 0.3
    assert np.isnan(pos[lost]).all() and np.isfinite(pos[~lost]).all()
    assert {KINECT_JOINTS[j] for j in np.flatnonzero(lost.any(axis=0))} == {"HandLeft", "HandRight"}


def test_frames_every_33_ms_with_an_occasional_dropped_frame() -> None:
    teacher = Teacher(config=TeacherConfig(seed=3), demos=0)
    frames = teacher.frames(until=120.0)
    t = np.array([f.t for f in frames])
    assert np.all(np.diff(t) > 0.03) and np.all(np.diff(t) < 0.037)
    dropped = np.array([f.dropped for f in frames])
    assert not np.any(dropped[1:] & dropped[:-1]), "never two in a row: gaps are 67 ms"
    assert 0.008 < dropped.mean() < 0.025
    gaps = np.diff(t[~dropped]) * 1000
    assert set(np.round(gaps[gaps > 50])) <= {66.0, 67.0, 68.0}
    assert np.median(gaps) == pytest.approx(33.3, abs=0.5)


# --------------------------------------------------------------------------- truth


def test_block_sits_then_moves_with_the_hand_and_ends_on_the_target(exact) -> None:
    teacher, frames = exact
    for truth in teacher.truth:
        demo = [f for f in frames if f.demo == truth.index]
        assert truth.t_start < truth.contact < truth.grasp < truth.lift < truth.placed < truth.release < truth.t_end
        before = [f for f in demo if f.t < truth.grasp]
        assert np.ptp(np.stack([f.block_base for f in before]), axis=0).max() < 1e-12
        assert before[0].block_base[2] == pytest.approx(teacher.config.table_z + 0.0125)
        carried = [f for f in demo if truth.lift < f.t < truth.placed]
        moves = np.linalg.norm(np.diff(np.stack([f.block_base for f in carried]), axis=0), axis=1)
        hand_moves = np.linalg.norm(np.diff(np.stack([f.hand_base for f in carried]), axis=0), axis=1)
        assert moves.sum() > 0.08 and moves.sum() == pytest.approx(hand_moves.sum(), rel=0.2)
        assert all(f.grasping for f in carried)
        target = np.asarray(TEACHER_TARGET)
        np.testing.assert_allclose(truth.block_placed[:2], target[:2], atol=0.012)
        assert truth.block_placed[2] == pytest.approx(target[2] + teacher.config.stack_height, abs=0.005)
        # Contact: the first frame with the hand within contact_distance of the block.
        first = min((f for f in demo if f.t >= truth.contact), key=lambda f: f.t)
        assert np.linalg.norm(first.hand_base - first.block_base) < teacher.config.contact_distance
        # The same points in the Kinect frame.
        np.testing.assert_allclose(teacher.to_base(first.block_kinect), first.block_base, atol=1e-9)
        np.testing.assert_allclose(teacher.to_base(first.hand_kinect), first.hand_base, atol=1e-9)


def test_puppet_points_are_the_simulators_names(exact) -> None:
    _, frames = exact
    pts = frames[100].puppet_points()
    assert set(pts) == set(PUPPET_JOINTS)
    assert {"head", "hand_right", "spine_base"} <= set(pts)


# --------------------------------------------------------------------------- seeds


def test_seeded_determinism() -> None:
    a = Teacher(config=TeacherConfig(seed=7), demos=1).frames()
    b = Teacher(config=TeacherConfig(seed=7), demos=1).frames()
    assert len(a) == len(b)
    for fa, fb in zip(a, b, strict=True):
        assert fa.t == fb.t and fa.dropped == fb.dropped
        np.testing.assert_array_equal(fa.positions, fb.positions)
        np.testing.assert_array_equal(fa.states, fb.states)
    c = Teacher(config=TeacherConfig(seed=8), demos=1)
    assert c.plan(0).variation != Teacher(config=TeacherConfig(seed=7), demos=1).plan(0).variation


def test_demonstrations_vary_with_the_seed() -> None:
    teacher = Teacher(config=TeacherConfig(noise=False, seed=4), demos=3)
    plans = [teacher.plan(k) for k in range(3)]
    speeds = {round(p.variation["speed"], 6) for p in plans}
    arcs = {round(p.variation["arc_height"], 6) for p in plans}
    assert len(speeds) == 3 and len(arcs) == 3
    assert len({round(p.duration, 6) for p in plans}) == 3
    offsets = np.array([[p.variation["grasp_dx"], p.variation["grasp_dy"]] for p in plans])
    assert np.abs(offsets).max() <= 2 * teacher.config.offset_sigma + 1e-12


# --------------------------------------------------------------------------- closed loop


def _follow(closed: bool, delay: float = 0.2, lag: float = 0.08, s1_offset: float = 0.04,
            noise: bool = False) -> tuple[float, Teacher]:
    """A lagging robot that lands off: it follows the mapped (Holt-smoothed) skeleton after
    ``delay`` s through a first-order lag, with its S1 off by ``s1_offset`` rad; the teacher
    gets its hand at 100 Hz. Returns the RMS hand error during the demonstration (m)."""
    teacher = Teacher(config=TeacherConfig(seed=3, noise=noise, closed_loop=closed), demos=1)
    smoother = HoltFilter()
    queue: deque = deque()
    bias = np.array([0.0, s1_offset, 0.0, 0.0, 0.0, 0.0, 0.0])
    q_robot = target = None
    t, dt, errors = 0.0, 0.01, []
    frame = teacher.step()
    while not teacher.finished:
        while frame.t <= t:
            if not frame.dropped:
                res = map_frame(smoother.update(frame.t, frame.positions, frame.states), frame.states)
                if res.right.ok:
                    queue.append((frame.t, res.right.angles))
            frame = teacher.step()
        while queue and queue[0][0] <= t - delay:
            target = queue.popleft()[1]
        if target is not None:
            q_robot = target.copy() if q_robot is None else q_robot + (target - q_robot) * dt / lag
            err = teacher.feedback(t, fk_hand("right", q_robot + bias)[:3, 3])
            if teacher.active(t)[0] >= 0:
                errors.append(err)
        t += dt
    return float(np.sqrt(np.mean(np.square(errors)))), teacher


def test_closed_loop_reduces_the_error_of_a_lagging_robot() -> None:
    open_rms, _ = _follow(closed=False)
    closed_rms, teacher = _follow(closed=True)
    print(f"lagging robot: hand error RMS {open_rms * 1000:.1f} mm open loop, "
          f"{closed_rms * 1000:.1f} mm closed loop (lag estimated {teacher.lag_estimate:.2f} s)")
    assert closed_rms < 0.6 * open_rms
    assert 0.15 <= teacher.lag_estimate <= 0.4  # 0.2 s delay + 0.08 s lag + the smoother
    assert np.abs(teacher.correction(0.0)).max() <= teacher.config.max_correction + 1e-12


def test_closed_loop_ignores_a_robot_that_does_not_follow() -> None:
    teacher = Teacher(config=TeacherConfig(noise=False), demos=1)
    t0 = teacher.demo_start(0) + 1.0
    for k in range(200):
        teacher.feedback(t0 + 0.01 * k, np.array([0.0, -1.0, 1.0]))  # far away: not following
    assert np.all(teacher.correction(t0 + 2.0) == 0.0)
    assert math.isnan(teacher.feedback(t0, np.array([np.nan, 0.0, 0.0])))


# --------------------------------------------------------------------------- config


@pytest.mark.parametrize("bad", [dict(rate_hz=0.0), dict(drop_rate=0.7), dict(ki=-1.0),
                                 dict(speed_range=(1.2, 0.8)), dict(person_height=3.0),
                                 dict(lead_in_s=1.0)])
def test_bad_config_is_refused(bad: dict) -> None:
    with pytest.raises(ValueError):
        TeacherConfig(**bad)


def test_bad_task_is_refused() -> None:
    with pytest.raises(ValueError):
        Task(arm="middle")
    with pytest.raises(ValueError):
        Task(block_a=(0.6, math.nan, 0.0))


# --------------------------------------------------------------------------- simulator


def test_robot_path_keeps_the_gripper_off_the_table() -> None:
    """The whole run, lead-in from the simulator's home included, through MuJoCo's geometry:
    the gripper never comes within 1 cm of the table (scene_teach has no block under it)."""
    mujoco = pytest.importorskip("mujoco")
    from sim_bridge.sim import Simulator

    sim = Simulator("teach")
    m, d = sim.model, sim.data
    home = sim.arm_positions("right")
    teacher = Teacher(config=TeacherConfig(noise=False), demos=1)
    assert np.allclose(home[:4], teacher.config.start_posture, atol=1e-6)
    table = m.geom("table_top").id
    geoms = [g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name.startswith("right")
             and (m.geom_contype[g] or m.geom_conaffinity[g])]
    fromto = np.zeros(6)
    worst = math.inf
    for t in np.arange(0.0, teacher.end_time, 0.05):
        d.qpos[sim._q_adr[:7]] = np.concatenate([teacher.intended(t)[0], teacher.wrist])
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        worst = min(worst, *(mujoco.mj_geomDistance(m, d, g, table, 0.5, fromto) for g in geoms))
    print(f"closest approach of the gripper to the table: {worst * 1000:.1f} mm")
    assert worst > 0.06, f"gripper {worst * 1000:.1f} mm from the table"


def test_scene_constants_match_scene_teach() -> None:
    """The teacher's Kinect is the head camera, its target the scene's blue block."""
    pytest.importorskip("mujoco")
    from sim_bridge.robot_inverse_teacher import HEAD_CAMERA_ORIENTATION, TABLE_Z
    from sim_bridge.sim import Simulator

    sim = Simulator("teach")
    cam = sim.camera_info("head_camera")
    np.testing.assert_allclose(cam.position, HEAD_CAMERA_POSITION, atol=1e-6)
    q = np.asarray(HEAD_CAMERA_ORIENTATION)
    assert abs(abs(float(cam.quaternion @ q)) - 1.0) < 1e-6  # same rotation (q or -q)
    np.testing.assert_allclose(sim.object_poses()["teacher_target"].position, TEACHER_TARGET,
                               atol=1e-3)
    assert sim.world_to_base(np.array([0.0, 0.0, 0.75]))[0][2] == pytest.approx(TABLE_Z, abs=1e-6)


# --------------------------------------------------------------------------- long runs


def test_a_looping_teacher_keeps_only_the_plans_around_the_current_demo(noisy) -> None:
    teacher, frames = noisy
    assert teacher.planned == 3
    assert teacher.planner.kept == [1, 2]  # demo 0 was dropped once demo 2 began
    table = teacher.plan(2).hand_table
    assert table is not None and table.base is None  # owns its (N, 3), no (N, 4, 4) behind it
    # A dropped plan is made again the same (it follows from the seed and the index).
    again = teacher.plan(0)
    fresh = Teacher(config=TeacherConfig(seed=5), demos=3).plan(0)
    assert again.variation == fresh.variation
    np.testing.assert_array_equal(again.hand_table, fresh.hand_table)
    # Time lookups need only the durations kept, in every demo and pause.
    for k in range(3):
        start = teacher.demo_start(k)
        assert teacher.active(start + 0.1) == (k, pytest.approx(0.1))
        assert teacher.active(start - 0.01)[0] == -1
    with pytest.raises(IndexError, match="demonstration 3 out of range"):
        teacher.plan(3)


def test_feedback_log_keeps_the_newest_pairs_in_order() -> None:
    log = FeedbackLog(4)
    assert len(log) == 0 and log.arrays()[0].size == 0
    for i in range(3):
        log.append(float(i), 10.0 * i)
    np.testing.assert_array_equal(log.arrays()[0], [0.0, 1.0, 2.0])
    for i in range(3, 10):
        log.append(float(i), 10.0 * i)
    t, e = log.arrays()
    assert len(log) == 4
    np.testing.assert_array_equal(t, [6.0, 7.0, 8.0, 9.0])
    np.testing.assert_array_equal(e, [60.0, 70.0, 80.0, 90.0])
    with pytest.raises(ValueError, match="capacity"):
        FeedbackLog(0)


def test_planning_runs_in_small_steps_and_a_half_made_plan_is_finished() -> None:
    teacher = Teacher(config=TeacherConfig(seed=5), demos=3)
    steps = teacher.plan_steps(1)  # demo 0 first: plans are made in order
    n = sum(1 for _ in zip(range(200), steps, strict=False))
    assert n == 200 and teacher.planned == 1  # demo 0 done, demo 1 under way
    plan = teacher.plan(1)  # finishes the half-made plan instead of starting again
    assert teacher.planned == 2 and list(steps) == []
    fresh = Teacher(config=TeacherConfig(seed=5), demos=3)
    np.testing.assert_array_equal(plan.hand_table, fresh.plan(1).hand_table)
    # One IK solve per step: a demonstration takes well over a hundred of them.
    assert sum(1 for _ in fresh.plan_steps(2)) > 100
