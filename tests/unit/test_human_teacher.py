"""The human teacher (sim_bridge.human): measured body, human arm, human motion, the teacher,
and that none of it comes from the robot (no IK, no mapper imported)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import grimp
import numpy as np
import pytest

from protocol.kinect import JOINT_INDEX, N_JOINTS
from sim_bridge.human import (
    HUMAN_LIMITS,
    MEASURED,
    ArmAngles,
    ArmFrame,
    ArmLengths,
    HumanTeacher,
    HumanTeacherConfig,
    Person,
    Segment,
    fitts_duration,
    forward_kinematics,
    measure_segments,
    solve_arm,
)
from sim_bridge.human.body import load_recordings
from sim_bridge.human.scene import STACK_HEIGHT

J = JOINT_INDEX
FORBIDDEN = ("services.executor", "services.mapper")


@pytest.fixture(scope="module")
def run3() -> tuple[HumanTeacher, list]:
    teacher = HumanTeacher(HumanTeacherConfig(seed=4), demos=3)
    return teacher, teacher.frames()


def test_package_imports_neither_ik_nor_mapper() -> None:
    graph = grimp.build_graph("sim_bridge", "services", "protocol")
    ours = {m for m in graph.modules if m == "sim_bridge.human" or m.startswith("sim_bridge.human.")}
    assert "sim_bridge.human.teacher" in ours
    for forbidden in FORBIDDEN:
        chains = graph.find_shortest_chains(importer="sim_bridge.human", imported=forbidden)
        assert not chains, f"sim_bridge.human imports {forbidden}: {sorted(chains)}"
    # The check itself can fail: the robot-inverse teacher does import both.
    assert graph.find_shortest_chains(importer="sim_bridge.robot_inverse_teacher",
                                      imported="services.mapper")


def test_importing_the_package_loads_neither_at_run_time() -> None:
    code = ("import sys, sim_bridge.human; "
            "print(sorted(m for m in sys.modules if m.startswith(('services.mapper', "
            "'services.executor'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[2], timeout=60)
    assert out.stdout.strip() == "[]", out.stdout


def test_measured_segments_match_the_data_and_are_plausible() -> None:
    recs = load_recordings()
    if recs is None:
        pytest.skip("shared Kinect data absent (protocol.kinect_csv.shared_data_dir() is None)")
    table = measure_segments(recs)
    print({k: (round(v.median, 3), round(v.iqr, 3)) for k, v in table.items()})
    for name, (median, iqr) in MEASURED.items():
        assert table[name].median == pytest.approx(median, abs=0.001), name
        assert table[name].iqr == pytest.approx(iqr, abs=0.001), name
        assert len(table[name].per_recording) == len(recs)
    # Kinect v2 lengths of an adult (its joints sit inside the body).
    assert 0.30 < table["shoulder_width"].median < 0.42
    assert 0.20 < table["upper_arm"].median < 0.32
    assert 0.18 < table["forearm"].median < 0.28
    assert 0.45 < table["torso"].median < 0.60


def test_sampled_people_differ_by_seed_and_repeat_with_it() -> None:
    people = [Person.sample(np.random.default_rng(s)) for s in range(10)]
    keys = {(round(p.segments["upper_arm"], 6), round(p.swivel, 6), round(p.speed, 6))
            for p in people}
    assert len(keys) == 10
    again = Person.sample(np.random.default_rng(3))
    assert again == people[3]
    for p in people:
        for name, (median, _) in MEASURED.items():
            assert 0.8 * median < p.segments[name] < 1.2 * median
        assert math.radians(20) <= p.swivel <= math.radians(40)
    assert Person.sample(np.random.default_rng(0), arm="left").arm == "left"


def _frame() -> tuple[ArmFrame, ArmLengths]:
    f, left, up = np.array([-1.0, 0, 0]), np.array([0, -1.0, 0]), np.array([0, 0, 1.0])
    return ArmFrame.of(f, left, up, "right"), ArmLengths.of(Person.nominal().segments)


def test_arm_fk_ik_round_trip_within_limits() -> None:
    frame, lengths = _frame()
    shoulder = np.array([1.5, 0.17, 0.25])
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = ArmAngles(rng.uniform(0.0, 1.4), rng.uniform(-0.3, 0.6), rng.uniform(-0.5, 0.8),
                      rng.uniform(0.4, 2.0), rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.3))
        pts = forward_kinematics(shoulder, frame, lengths, q)
        hand_dir = (pts[3] - pts[2]) / lengths.hand
        sol = solve_arm(shoulder, frame, lengths, pts[3], hand_dir, math.radians(30))
        assert not sol.angles.violations(HUMAN_LIMITS)
        # The elbow does not move for the wrist: a wrist past its range stops at the limit
        # (the note says so), which puts the hand up to a few centimetres off (here: 2.3 cm
        # at most, 8 of the 50 postures).
        exact = "wrist" not in sol.note
        np.testing.assert_allclose(sol.points[3], pts[3], atol=1e-9 if exact else 0.025)
        # The same elbow comes back when the swivel is the one that produced it.
        back = solve_arm(shoulder, frame, lengths, pts[3], hand_dir, sol.swivel)
        np.testing.assert_allclose(back.points, sol.points, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(sol.points[1] - shoulder), lengths.upper_arm)


def test_ik_keeps_joint_limits_and_reports_out_of_reach() -> None:
    frame, lengths = _frame()
    shoulder = np.array([1.5, 0.17, 0.25])
    far = shoulder + np.array([-1.0, 0.0, -0.2])
    sol = solve_arm(shoulder, frame, lengths, far, np.array([-1.0, 0, 0]), math.radians(30))
    assert sol.shortfall > 0.3 and "out of reach" in sol.note
    assert sol.angles.elbow <= HUMAN_LIMITS.elbow[1]


def test_fitts_durations_grow_with_distance() -> None:
    d = [fitts_duration(x, 0.03) for x in (0.05, 0.1, 0.2, 0.4, 0.8)]
    assert all(b > a for a, b in zip(d, d[1:], strict=False))
    assert fitts_duration(0.3, 0.03, speed=2.0) == pytest.approx(fitts_duration(0.3, 0.03) / 2)
    assert 0.6 < fitts_duration(0.3, 0.03) < 1.2  # a human reach to a block


def test_speed_profile_is_bell_shaped() -> None:
    seg = Segment("carry", 0.0, 0.8, np.zeros(3), np.array([0.0, 0.12, 0.0]), arc=0.06)
    t = np.linspace(0.0, 0.8, 161)
    v = np.array([seg.at(x)[1] for x in t])
    assert v[0] == 0.0 and v[-1] == 0.0
    assert v[1] < 0.05 * v.max() and v[-2] < 0.05 * v.max()
    peak = int(np.argmax(v))
    assert np.all(np.diff(v[: peak + 1]) >= -1e-12) and np.all(np.diff(v[peak:]) <= 1e-12)
    assert 0.3 < t[peak] / 0.8 < 0.7


def test_hand_reaches_block_and_block_lands_on_target(run3) -> None:
    teacher, frames = run3
    target = teacher.target + np.array([0, 0, STACK_HEIGHT])
    for truth in teacher.truth:
        at_grasp = min(frames, key=lambda f: abs(f.t - (truth.grasp + 0.05)))
        assert at_grasp.grasping
        assert np.linalg.norm(at_grasp.hand_base - truth.block_start) < 0.06
        at_release = min(frames, key=lambda f: abs(f.t - (truth.release - 0.02)))
        assert np.linalg.norm(at_release.block_base - target) < 0.015
        assert np.linalg.norm(truth.block_placed - target) < 0.015


def test_full_run_frames_and_truth(run3) -> None:
    teacher, frames = run3
    assert len(teacher.truth) == 3 and teacher.planned == 3
    for f in frames:
        assert f.true_base.shape == (N_JOINTS, 3) and np.isfinite(f.true_base).all()
        assert set(f.puppet_points()) >= {"head", "hand_right", "spine_base"}
        assert np.isnan(f.q_command).all()  # no robot angles: the mapper makes them
    for tr in teacher.truth:
        assert tr.t_start < tr.contact <= tr.grasp < tr.lift < tr.placed < tr.release < tr.t_end
        during = [f for f in frames if f.demo == tr.index]
        assert during[0].t >= tr.t_start and during[-1].t < tr.t_end
        assert all(f.grasping == (tr.grasp <= f.t < tr.release) for f in during
                   if abs(f.t - tr.grasp) > 1e-6 and abs(f.t - tr.release) > 1e-6)
    assert all(not f.arm_angles.violations() for f in frames)
    # Facing the robot across the table (x > the table edge), upright-ish.
    spine = np.stack([f.true_base[J["SpineBase"]] for f in frames])
    assert (spine[:, 0] > 1.45).all()
    assert teacher.active(teacher.truth[1].t_start + 0.1)[0] == 1
    assert teacher.active(teacher.truth[0].t_end + 0.1) == (-1, 0.0)


def test_mapper_maps_the_human_arm(run3) -> None:
    from services.mapper.skeleton_map import map_batch  # the test may; the package may not

    teacher, frames = run3
    during = [f for f in frames if f.demo >= 0]
    res = map_batch(np.stack([f.true_kinect for f in during]))
    ok = res.ok[:, 0]
    assert ok.mean() > 0.9
    q = res.angles[ok, 0, :4]
    lo, hi = q.min(axis=0), q.max(axis=0)
    print("S0 S1 E0 E1 ranges over 3 demonstrations:",
          [f"{a:+.2f}..{b:+.2f}" for a, b in zip(lo, hi, strict=True)])
    assert (hi - lo)[[0, 2, 3]].min() > 0.2  # the person's arm moves more than one joint


def test_feedback_adapts_and_can_be_switched_off() -> None:
    for enabled in (True, False):
        teacher = HumanTeacher(HumanTeacherConfig(seed=1, noise=False, feedback=enabled), demos=2)
        while not teacher.finished:
            f = teacher.step()
            # A robot that stays in the table: the person must notice (or not, when off).
            teacher.feedback(f.t, np.array([0.6, -0.2, -0.25]))
        assert bool(teacher.adaptations) == enabled
        if enabled:
            assert all(a.cause.startswith(("table", "lag")) and a.change
                       for a in teacher.adaptations)
        assert len(teacher.feedback_log) > 0


TABLE_REASON = "gripper 9.8 cm into the table at t=0.40 s (limit +0.0 cm from the table top)"
S1_REASON = "right_s1 at its limit +1.05 rad in 64% of the samples (at most 10%)"
FAST_REASON = ("right_e1 moves at 2.32 rad/s (99th percentile; fastest at t=1.17 s), over the "
               "2.00 rad/s limit")


def _through_first_demo(teacher: HumanTeacher) -> float:
    """Step until the first demonstration is over; the teacher time then."""
    while not teacher.truth or teacher.next_time <= teacher.truth[0].t_end:
        teacher.step()
    return teacher.next_time


def test_a_refusal_is_read_as_a_person_would_and_each_change_logged_with_its_cause() -> None:
    teacher = HumanTeacher(HumanTeacherConfig(seed=1, noise=False), demos=1)
    t = _through_first_demo(teacher)
    before = teacher.watcher.person
    changes = teacher.demonstrate_again(t, [S1_REASON, TABLE_REASON, FAST_REASON,
                                            "could not be checked: times must increase"])
    causes = [a.cause.split(":")[1] for a in changes]
    assert causes == ["s1_limit", "table", "fast", "None"]
    assert all(a.t == t for a in changes) and changes == teacher.adaptations
    after = teacher.watcher.person
    # Arm hanging too low (table, S1): the elbow higher and a step back, each time.
    assert math.isclose(after.swivel - before.swivel, math.radians(20))
    back = -np.array([math.cos(teacher.config.scene.facing_yaw),
                      math.sin(teacher.config.scene.facing_yaw)])
    assert np.allclose(teacher.watcher.stance_shift, 0.12 * back)
    assert after.bow == before.bow  # bowing less would lower the robot's gripper
    assert teacher.watcher.speed_gain == pytest.approx(0.8)  # too fast: slower
    assert "nothing to change" in changes[-1].change  # unread reasons are logged, not acted on
    # The extra demonstration: planned with the new habits, after the person read the screen.
    assert teacher.demos == 2
    plan = teacher.plan(1)
    assert plan.t_start >= t + teacher.person.reaction
    stance0 = teacher.plan(0).stance
    assert np.dot(np.asarray(plan.stance.xy) - np.asarray(stance0.xy), back) > 0.1
    assert plan.duration > teacher.plan(0).duration  # slower
    frames = teacher.frames()
    assert len(teacher.truth) == 2 and teacher.finished
    assert {f.demo for f in frames} >= {1}


def test_without_feedback_the_person_demonstrates_again_with_the_same_habits() -> None:
    teacher = HumanTeacher(HumanTeacherConfig(seed=1, noise=False, feedback=False), demos=1)
    t = _through_first_demo(teacher)
    person = teacher.watcher.person
    assert teacher.demonstrate_again(t, [TABLE_REASON, FAST_REASON]) == []
    assert teacher.adaptations == [] and teacher.watcher.person == person
    assert teacher.demos == 2 and not teacher.finished
    teacher.frames()
    assert len(teacher.truth) == 2


def test_a_demonstration_not_begun_is_planned_again_with_what_the_person_read() -> None:
    teacher = HumanTeacher(HumanTeacherConfig(seed=2, noise=False), demos=2)
    t = _through_first_demo(teacher)
    early = teacher.plan(1)  # planned ahead, as the node does, with the old habits
    assert early.t_start > t
    teacher.demonstrate_again(t, [TABLE_REASON])
    assert teacher.plan(1) is not early and teacher.demos == 3
    assert teacher.plan(1).stance.xy != early.stance.xy


def test_the_elbow_does_not_flip_for_the_wrist() -> None:
    # A person whose habitual posture runs the wrist into its radial-deviation limit: the
    # wrist stops there; the elbow does not jump to the other side of the arm (which sent the
    # mapped joints past 10 rad/s before).
    base = HumanTeacher(HumanTeacherConfig(seed=4), demos=1).person
    person = base.with_habits(swivel=math.radians(30), bow=math.radians(10),
                              stance_offset=(0.15, 0.0))
    teacher = HumanTeacher(HumanTeacherConfig(seed=4, noise=False, person=person,
                                              table_gap=0.22), demos=1)
    swivels, notes = [], []
    while not teacher.finished:
        frame = teacher.step()
        if frame.demo >= 0:
            swivels.append(teacher._last_solution.swivel)
            notes.append(teacher._last_solution.note)
    assert any("wrist" in n for n in notes)  # the case arises ...
    assert np.abs(np.diff(swivels)).max() < math.radians(12)  # ... and the elbow moves smoothly


def test_people_teaching_a_robot_move_at_a_teaching_pace() -> None:
    paces = [Person.sample(np.random.default_rng([s, 2])).pace for s in range(20)]
    assert 0.55 <= min(paces) < max(paces) <= 0.75
    everyday = HumanTeacher(HumanTeacherConfig(
        seed=3, noise=False, person=Person.sample(np.random.default_rng([3, 2])).with_habits(
            pace=1.0)), demos=1)
    teaching = HumanTeacher(HumanTeacherConfig(seed=3, noise=False), demos=1)
    ratio = teaching.duration(0) / everyday.duration(0)
    assert ratio > 1.2  # pauses aside, every movement lasts 1/pace as long
    with pytest.raises(ValueError, match="pace"):
        teaching.person.with_habits(pace=1.5)
