"""The executor's TP skill: the hand path turned into a joint plan (services/executor/
skill_plan.py), the layout checked against the demonstrated range, and transport using both
(against the fake robot of test_executor_actions)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import kinematics
from protocol.arrays import NDArray
from protocol.baxter import MAX_SPEED
from protocol.messages import SkillRange, SkillReproduction, Trajectory
from services.executor import ik, skill_plan
from services.executor.goals import Actions
from services.executor.motions import min_jerk_s
from services.executor.place import (
    LEARNED,
    LEARNED_REASON,
    OUT_OF_RANGE,
    TP_REASON,
    TP_UNAVAILABLE,
)
from services.learner.tp_skill import parse_layout
from tests.unit.test_executor_actions import (
    FakeWorld,
    assert_every_command_safe,
    carry,
    goal,
    run_sequence,
    settings,
)

ARM = "right"
BUMP = 0.12


def hand_of(q: np.ndarray) -> np.ndarray:
    return kinematics.fk_hand(ARM, q)[:3, 3]


def down_at(p, yaw: float = math.pi) -> np.ndarray:
    r = ik.solve_down(ARM, np.asarray(p, dtype=float), yaw)
    assert r.ok, r.reason
    return r.q


def bump_path(g, p, duration: float = 3.0, n: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Times and hand points of a carry from ``g`` to ``p`` over a bump."""
    g, p = np.asarray(g, dtype=float), np.asarray(p, dtype=float)
    s = min_jerk_s(np.linspace(0.0, 1.0, n))
    points = g + s[:, None] * (p - g)
    points[:, 2] += BUMP * np.sin(np.pi * s)
    return np.linspace(0.0, duration, n), points


def speeds(plan) -> np.ndarray:
    return np.abs(np.diff(plan.q, axis=0)) / np.diff(plan.times)[:, None]


def test_tp_plan_reaches_start_and_goal_gripper_down_within_the_speed_limits() -> None:
    q_start = down_at((0.68, -0.20, 0.05))
    q_goal = down_at((0.62, -0.42, 0.0), yaw=math.pi - 0.3)
    # The reproduced path starts and ends a few cm from where the arm is and must go.
    times, points = bump_path((0.67, -0.22, 0.0), (0.63, -0.40, 0.02))
    plan = skill_plan.tp_plan(ARM, times, points, q_start, q_goal, math.pi - 0.3,
                              speed_fraction=0.4)
    assert plan.ok, plan.reason
    np.testing.assert_allclose(plan.points[0], hand_of(q_start), atol=1e-3)
    np.testing.assert_allclose(plan.points[-1], hand_of(q_goal), atol=1e-3)
    hands = kinematics.fk_hand(ARM, plan.q)
    assert max(kinematics.down_angle(h[:3, :3]) for h in hands) < 0.01
    assert kinematics.hand_yaw(hands[-1][:3, :3]) == pytest.approx(math.pi - 0.3, abs=0.01)
    # The bump is kept: half-way the hand is high above both ends.
    assert plan.points[50, 2] > max(plan.points[0, 2], plan.points[-1, 2]) + 0.08
    assert (speeds(plan) <= 0.4 * MAX_SPEED * (1 + 1e-9)).all()
    assert plan.times[-1] >= times[-1] - 1e-9


def test_tp_plan_slows_a_fast_path_and_says_so() -> None:
    q_start, q_goal = down_at((0.68, -0.20, 0.05)), down_at((0.62, -0.42, 0.0))
    times, points = bump_path(hand_of(q_start), hand_of(q_goal), duration=0.8)
    plan = skill_plan.tp_plan(ARM, times, points, q_start, q_goal, math.pi, speed_fraction=0.4)
    assert plan.ok and plan.reason.startswith("slowed"), plan.reason
    assert plan.times[-1] > 0.8
    assert (speeds(plan) <= 0.4 * MAX_SPEED * (1 + 1e-9)).all()
    refused = skill_plan.tp_plan(ARM, times / 20, points, q_start, q_goal, math.pi,
                                 speed_fraction=0.4)
    assert not refused.ok and "needs joint speeds" in refused.reason


def test_tp_plan_refuses_an_unreachable_point_naming_it() -> None:
    q_start, q_goal = down_at((0.68, -0.20, 0.05)), down_at((0.62, -0.42, 0.0))
    times, points = bump_path(hand_of(q_start), hand_of(q_goal))
    points[40:60] += [1.5, 0.0, 0.0]  # far out of reach
    plan = skill_plan.tp_plan(ARM, times, points, q_start, q_goal, math.pi)
    assert not plan.ok and plan.reason.startswith("unreachable: hand path point ")
    assert len(plan.q) == 0


@pytest.mark.parametrize("change, message", [
    (lambda t, p: (t, p[:, :2]), "must be (T, 3)"),
    (lambda t, p: (t[::-1], p), "strictly increasing"),
    (lambda t, p: (t, np.where(np.arange(len(p))[:, None] == 3, np.nan, p)), "non-finite"),
])
def test_tp_plan_refuses_invalid_input(change, message) -> None:
    q = down_at((0.68, -0.20, 0.05))
    times, points = change(*bump_path((0.68, -0.2, 0.0), (0.6, -0.4, 0.0)))
    plan = skill_plan.tp_plan(ARM, times, points, q, q, math.pi)
    assert not plan.ok and message in plan.reason


def hand_trajectory(times, points, arm: str = ARM) -> Trajectory:
    return Trajectory(skill="assembly", arm=arm, joint_names=["hand_x", "hand_y", "hand_z"],
                      times=NDArray.of(times), means=NDArray.of(points))


def test_reply_path_says_why_a_reply_cannot_be_used() -> None:
    times, points = bump_path((0.6, -0.2, 0.0), (0.6, -0.4, 0.0))
    good = SkillReproduction(skill="assembly", ok=True, path=hand_trajectory(times, points))
    t, p = skill_plan.reply_path(good, ARM)
    np.testing.assert_allclose(p, points)
    assert skill_plan.reply_path(None, ARM) == "no reply"
    refused = SkillReproduction(skill="assembly", ok=False, reason="no TP model")
    assert skill_plan.reply_path(refused, ARM) == "learner refused: no TP model"
    left = SkillReproduction(skill="a", ok=True, path=hand_trajectory(times, points, "left"))
    assert "left arm" in skill_plan.reply_path(left, ARM)
    joints = SkillReproduction(skill="a", ok=True, path=carry_like(times))
    assert "not a hand path" in skill_plan.reply_path(joints, ARM)


def carry_like(times) -> Trajectory:
    return Trajectory(skill="a", arm=ARM, joint_names=["right_s0"], times=NDArray.of(times),
                      means=NDArray.of(np.zeros((len(times), 1))))


def test_layout_parameters_are_what_the_learner_parses() -> None:
    grasp, place = np.array([0.61234, -0.2, 0.013]), np.array([0.6, -0.45678, -0.01])
    layout = parse_layout(skill_plan.layout_parameters(grasp, place, 1.25))
    np.testing.assert_allclose(layout.grasp, grasp, atol=1e-4)
    np.testing.assert_allclose(layout.place, place, atol=1e-4)
    assert layout.yaw == pytest.approx(1.25)


RANGE = SkillRange(n_demos=4, distance_min_m=0.15, distance_max_m=0.30,
                   direction_min_rad=math.radians(160), direction_max_rad=math.radians(200),
                   height_min_m=-0.02, height_max_m=0.02)


@pytest.mark.parametrize("place, outside", [
    ((-0.2, 0.0, 0.0), ()),  # 0.2 m at 180 deg, level: inside
    ((-0.34, 0.0, 0.0), ()),  # 0.34 m: beyond 0.30 but within the 5 cm margin
    ((-0.2 * math.cos(math.radians(15)), -0.2 * math.sin(math.radians(15)), 0.0), ()),  # -165 deg = 195
    ((-0.40, 0.0, 0.0), ("distance",)),
    ((0.0, -0.2, 0.0), ("direction",)),  # -90 deg: 70 deg beyond the spread
    ((-0.2, 0.0, 0.09), ("height change",)),
    ((0.08, 0.0, -0.1), ("distance", "direction", "height change")),
])
def test_range_check_names_what_lies_outside(place, outside) -> None:
    check = skill_plan.check_range(RANGE, np.zeros(3), np.array(place), 0.05, math.radians(20))
    assert check.inside == (not outside)
    assert [r.split(" ")[0] if not r.startswith("height") else "height change"
            for r in check.reasons] == list(outside)
    assert check.figures["out_of_range"] == float(bool(outside))
    if outside:
        assert "outside the demonstrated" in check.reason and "4 demos" in check.reason


# --------------------------------------------------------------------------- transport


class TPWorld(FakeWorld):
    """The fake robot with a learner to ask: it answers with a carry over a bump between the
    layout's frames, or with ``answer`` (None: no reply)."""

    answer: object = "bump"
    asked: list[str]

    async def reproduce_skill(self, skill, parameters, timeout_s):
        self.asked = [*getattr(self, "asked", []), parameters]
        if self.answer != "bump":
            return self.answer
        lay = parse_layout(parameters)
        times, points = bump_path(lay.grasp, lay.place)
        return SkillReproduction(skill=skill, ok=True, path=hand_trajectory(times, points))


async def lifted(s, **kw) -> tuple[TPWorld, Actions, list[str]]:
    world = TPWorld(s, **kw)
    logged: list[str] = []
    actions = Actions(world, s, log=logged.append)
    results = await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    assert all(r.success for r in results.values())
    world.traj = carry(world, actions, s)
    return world, actions, logged


async def test_transport_runs_the_tp_skill_and_says_so() -> None:
    s = settings(skill_kind="tp")
    world, actions, logged = await lifted(s)
    n_sent = len(world.sent)
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    assert res.path == LEARNED and res.path_reason.startswith(TP_REASON), res.path_reason
    assert world.asked and world.asked[0].startswith("grasp=")
    # The carry went over the bump (the joint carry of the fixture has none this high).
    tcp_z = [kinematics.fk_hand(s.arm, q)[2, 3] for _, q in world.sent[n_sent:]]
    assert max(tcp_z) > max(tcp_z[0], tcp_z[-1]) + 0.05
    assert res.detail["tcp_error_mm"] < 2.0
    assert_every_command_safe(world, s)


@pytest.mark.parametrize("answer, why", [
    (None, "no reply from the learner to the reproduce query of skill 'assembly'"),
    (SkillReproduction(skill="assembly", ok=False, reason="no TP model of skill 'assembly'"),
     "learner refused: no TP model"),
], ids=["no-reply", "refused"])
async def test_transport_falls_back_to_the_joint_skill_and_says_why(answer, why) -> None:
    s = settings(skill_kind="tp")
    world, actions, logged = await lifted(s)
    world.answer = answer
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    assert res.path == LEARNED and res.path_reason.startswith(LEARNED_REASON), res.path_reason
    assert f"{TP_UNAVAILABLE}: {why}" in res.path_reason
    assert res.path_reason.endswith("joint skill instead")
    assert any(m.startswith(f"transport: {TP_UNAVAILABLE}: {why}") for m in logged)


def ranged(traj: Trajectory, r: SkillRange | None) -> Trajectory:
    traj.demo_range = r
    return traj


async def test_transport_inside_the_range_says_so_in_its_detail() -> None:
    s = settings()
    world, actions, logged = await lifted(s)
    res = await actions.run(goal("transport"))
    assert "out_of_range" not in res.detail  # no range known: nothing claimed
    world, actions, logged = await lifted(s)
    d = world.b - world.a
    angle = math.atan2(d[1], d[0])
    wide = SkillRange(n_demos=3, distance_min_m=0.0, distance_max_m=1.0,
                      direction_min_rad=angle - 1, direction_max_rad=angle + 1,
                      height_min_m=-0.5, height_max_m=0.5)
    world.traj = ranged(world.traj, wide)
    res = await actions.run(goal("transport"))
    assert res.success and res.detail["out_of_range"] == 0.0
    assert OUT_OF_RANGE not in res.path_reason
    assert res.detail["layout_distance_m"] == pytest.approx(np.hypot(*d[:2]), abs=0.01)


NARROW = SkillRange(n_demos=3, distance_min_m=0.5, distance_max_m=0.6, direction_min_rad=0.0,
                    direction_max_rad=0.1, height_min_m=0.0, height_max_m=0.01)


async def test_transport_out_of_range_proceeds_and_says_so() -> None:
    s = settings(out_of_range="proceed")
    world, actions, logged = await lifted(s)
    world.traj = ranged(world.traj, NARROW)
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    assert res.detail["out_of_range"] == 1.0
    assert res.path == LEARNED and f"{OUT_OF_RANGE}: distance" in res.path_reason
    assert any(m.startswith(f"transport: {OUT_OF_RANGE}") and m.endswith("proceeding")
               for m in logged)


async def test_transport_out_of_range_refuses_before_moving() -> None:
    s = settings(out_of_range="refuse")
    world, actions, logged = await lifted(s)
    world.traj = ranged(world.traj, NARROW)
    q_before = world.joints()
    res = await actions.run(goal("transport"))
    assert not res.success
    assert res.cause.startswith(f"transport refused: {OUT_OF_RANGE}: distance"), res.cause
    assert res.detail["out_of_range"] == 1.0
    np.testing.assert_allclose(world.joints(), q_before, atol=1e-9)  # nothing moved
    assert any(m.startswith(f"transport refused: {OUT_OF_RANGE}") for m in logged)


def test_settings_validate_the_skill_fields() -> None:
    for bad in ({"skill_kind": "both"}, {"out_of_range": "maybe"}, {"range_margin_m": -0.1},
                {"skill_query_timeout_s": 0.0}, {"range_margin_deg": math.nan}):
        with pytest.raises(ValueError):
            settings(**bad)
