"""Keeping a learned carry the demonstrated clearance above an obstacle (issue 20, item 2):
the vertical clearance over a box (world.height_over, world.overpass), the bump that raises
a hand path (services/executor/clearance.py), and the transport that raises a learned carry
passing too low over the wall, against the fake robot of test_executor_actions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import kinematics
from protocol.arrays import NDArray
from protocol.messages import ObjectDetection, Trajectory
from services.executor import clearance, motions
from services.executor import world as w
from services.executor.goals import Actions
from services.executor.motions import min_jerk_s
from services.executor.place import LEARNED, LEARNED_REASON, NOT_RAISED, RAISED, TP_REASON
from tests.unit.test_executor_actions import (
    SEATED_DZ,
    FakeWorld,
    assert_every_command_safe,
    goal,
    run_sequence,
    settings,
    wall_between_a_and_b,
)
from tests.unit.test_skill_plan import TPWorld
from tests.unit.test_world import ARM, TIP, line

WALL = w.standing_box("obstacle", (0.70, -0.30), 0.0, (0.16, 0.03, 0.10), -0.18)  # top -0.08


# --------------------------------------------------------------------------- pure geometry


def test_height_over_a_box_counts_only_points_over_its_footprint_and_follows_its_yaw() -> None:
    box = w.standing_box("wall", (1.0, 0.0), math.pi / 2, (0.16, 0.03, 0.1), 0.0)  # along y
    pts = np.array([[1.0, 0.07, 0.15],  # over it, near its end: 5 cm above the top
                    [1.0, 0.09, 0.15],  # past its end (8 cm): not over it
                    [1.014, 0.0, 0.02],  # over it, 8 cm below the top (inside)
                    [1.02, 0.0, 0.15]])  # beside it (1.5 cm half-width)
    np.testing.assert_allclose(w.height_over(pts, box), [0.05, np.inf, -0.08, np.inf],
                               atol=1e-12)


def test_overpass_gives_the_lowest_hand_point_over_each_box_and_where_it_is_over() -> None:
    """A straight tool-point line across the wall 5 cm above its top: the fingertips (the
    lowest hand points, open gripper) pass 5 cm - TIP over it, only while they are over
    its 3 cm thickness; a box the line never passes over gives +inf and no span."""
    top = WALL.top
    times, q = line([0.70, -0.20, top + 0.05], [0.70, -0.40, top + 0.05], yaw=0.0)
    aside = w.standing_box("aside", (0.90, -0.30), 0.0, (0.05, 0.05, 0.05), -0.18)
    over = w.overpass(ARM, q, w.World((WALL, aside)), w.body((0.088, 0.088)))
    least = over.least()
    assert least[0] == pytest.approx(0.05 - TIP, abs=5e-4)
    assert least[1] == math.inf and over.span(1) is None
    first, last = over.span(0)
    tcp_y = kinematics.fk_hand(ARM, q)[:, 1, 3]
    y_first, y_last = (np.interp(u, np.arange(len(q)), tcp_y) for u in (first, last))
    # Over it from when the pads' far side (8 + 8 mm beyond the TCP along the hand y axis at
    # yaw 0) reaches the wall's near face until the other pads leave its far face.
    reach = 0.088 / 2 + 0.008
    assert y_first == pytest.approx(-0.30 + 0.015 + reach, abs=0.004)
    assert y_last == pytest.approx(-0.30 - 0.015 - reach, abs=0.004)


def test_raise_profile_is_one_over_the_span_ramps_smoothly_and_is_zero_at_the_ends() -> None:
    s = np.linspace(0.0, 0.30, 301)
    wt = clearance.raise_profile(s, 0.12, 0.16, lead=0.06)
    assert (wt[(s >= 0.12) & (s <= 0.16)] == 1.0).all()
    assert (wt[(s <= 0.06) | (s >= 0.22)] == 0.0).all()
    assert wt[np.isclose(s, 0.09)] == pytest.approx(0.5)  # half-way up the ramp
    assert (np.diff(wt[(s >= 0.06) & (s <= 0.12)]) >= 0).all()
    assert (np.diff(wt[(s >= 0.16) & (s <= 0.22)]) <= 0).all()
    assert np.abs(np.diff(wt)).max() < 0.03  # no step: pi/2 per lead at most
    # A span near the start: the ramp in is shortened to fit, still 0 at the start.
    near = clearance.raise_profile(s, 0.03, 0.05, lead=0.06)
    assert near[0] == 0.0 and near[15] == pytest.approx(0.5) and near[30] == 1.0


@pytest.mark.parametrize("args, message", [
    ((np.array([0.0, 0.2, 0.1]), 0.05, 0.06, 0.06), "non-decreasing"),
    ((np.linspace(0, 0.3, 10), 0.2, 0.1, 0.06), "start <= end"),
    ((np.linspace(0, 0.3, 10), 0.1, 0.2, 0.0), "lead must be"),
])
def test_raise_profile_rejects_bad_input(args, message) -> None:
    with pytest.raises(ValueError, match=message):
        clearance.raise_profile(*args)


def test_raises_needed_lifts_what_is_too_low_by_what_is_missing_within_the_cap() -> None:
    inf = math.inf
    height = np.array([[inf, inf, 0.2], [0.012, inf, 0.2], [0.015, 0.05, 0.2], [inf, inf, 0.2]])
    over = w.Overpass(np.array([0.0, 1.5, 2.5, 3.0]), height)
    raises = clearance.raises_needed(over, ["low", "high", "never"], 0.04, cap=0.08)
    assert len(raises) == 1  # "high" clears 40 mm, "never" is passed over at no sample
    r = raises[0]
    assert (r.obstacle, r.start, r.end, r.capped) == ("low", 1, 3, False)
    assert r.height == pytest.approx(0.04 - 0.012 + clearance.RAISE_EXTRA)
    assert r.clearance == pytest.approx(0.012)
    capped = clearance.raises_needed(over, ["low", "high", "never"], 0.04, cap=0.01)[0]
    assert capped.height == 0.01 and capped.capped
    with pytest.raises(ValueError, match="names"):
        clearance.raises_needed(over, ["low"], 0.04, cap=0.08)


def test_raise_plan_lifts_the_crossing_by_the_raise_and_keeps_the_ends() -> None:
    top = WALL.top
    times, q = line([0.70, -0.20, top + 0.02], [0.70, -0.40, top + 0.02], yaw=0.3)
    body = w.body((0.088, 0.088))
    before = w.overpass(ARM, q, w.World((WALL,)), body)
    raises = clearance.raises_needed(before, ["obstacle"], 0.04, cap=0.08)
    plan = clearance.raise_plan(ARM, times, q, raises, speed_fraction=0.4)
    assert plan.ok, plan.reason
    after = w.overpass(ARM, plan.q, w.World((WALL,)), body).least()[0]
    assert after == pytest.approx(0.04 + clearance.RAISE_EXTRA, abs=5e-4)
    np.testing.assert_array_equal(plan.q[[0, -1]], q[[0, -1]])  # starts and ends as planned
    hands = kinematics.fk_hand(ARM, plan.q)
    assert max(kinematics.down_angle(h[:3, :3]) for h in hands) < 3e-3  # gripper down
    yaws = [kinematics.hand_yaw(h[:3, :3]) for h in hands]
    np.testing.assert_allclose(yaws, 0.3, atol=3e-3)  # the plan's own yaw
    np.testing.assert_allclose(hands[:, :2, 3], kinematics.fk_hand(ARM, q)[:, :2, 3], atol=5e-4)
    assert plan.times[-1] >= times[-1] - 1e-12


def test_raise_plan_refuses_a_raise_that_reaches_the_carry_s_start() -> None:
    times, q = line([0.70, -0.30, WALL.top + 0.03], [0.70, -0.45, WALL.top + 0.03])
    raises = [clearance.Raise("obstacle", 0, 5, 0.02, 0.015)]
    plan = clearance.raise_plan(ARM, times, q, raises)
    assert not plan.ok and "over obstacle at the carry's start" in plan.reason


# --------------------------------------------------------------------------- the transport


def over_carry(world: FakeWorld, actions: Actions, s) -> Trajectory:
    """A learned carry as the person makes it: up, across and down (a plateau in S1, 0.2 rad
    above the straight line over the middle 40 %), 80 samples over 4 s."""
    q0 = world.joints()
    qb = actions._solve(actions._above_b_tcp(actions.memory.b, s.place_clearance),
                        actions._place_yaw(actions.memory.b), seed=q0)
    t = np.linspace(0.0, 4.0, 80)
    u = t / 4.0
    means = q0 + (qb - q0) * min_jerk_s(u)[:, None]
    means[:, 1] -= 0.2 * np.minimum(min_jerk_s(u / 0.3), min_jerk_s((1 - u) / 0.3))
    return Trajectory(skill="assembly", arm="right", joint_names=list(world.joint_names),
                      times=NDArray.of(t), means=NDArray.of(means))


async def carrying_over_a_wall(s, height: float, demo: float | None
                               ) -> tuple[FakeWorld, ObjectDetection, Actions, list[str]]:
    """A and B with a wall of ``height`` between them, A lifted, and the learned carry
    (with ``demo_clearance_m`` = ``demo``) received: ready for transport. With
    ``skill_kind = "tp"`` the fake learner answers with a hand path over a 12 cm bump."""
    world = TPWorld(s) if s.skill_kind == "tp" else FakeWorld(s)
    wall = wall_between_a_and_b(world, height)
    world.others = [wall]
    logged: list[str] = []
    actions = Actions(world, s, log=logged.append)
    results = await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    assert all(r.success for r in results.values()), {k: r.cause for k, r in results.items()}
    world.traj = over_carry(world, actions, s)
    world.traj.demo_clearance_m = demo
    return world, wall, actions, logged


async def wall_height_for(clearance_m: float, skill: str = "joint") -> tuple[float, str]:
    """The wall height (m) the fixture's learned carry passes ``clearance_m`` over (its
    clearance over a 5 cm wall, unraised, moved) and the reason that carry runs with."""
    low = 0.05
    s = settings(obstacle_sizes={"obstacle": [0.16, 0.03, low]}, skill_kind=skill)
    world, _, actions, _ = await carrying_over_a_wall(s, low, None)
    res = await actions.run(goal("transport"))
    assert res.success and res.path == LEARNED, res.path_reason
    assert res.path_reason.startswith(TP_REASON if skill == "tp" else LEARNED_REASON)
    return low + res.detail["obstacle_clearance_mm"] / 1e3 - clearance_m, res.path_reason


def block_clearance(world: FakeWorld, wall: ObjectDetection, height: float, s, since: int
                    ) -> float:
    """Independently of the world model: the least height of the held brick's underside
    above the wall's top, over the commands since ``since`` at which the brick's centre is
    within its half-width (15 mm) of the wall's footprint, so surely partly over it."""
    sent = np.stack([q for _, q in world.sent[since:]])
    centre = kinematics.fk_hand(s.arm, sent)[:, :3, 3] - [0.0, 0.0, s.tcp_offset] + world.held
    length, width, _ = s.obstacle_sizes["obstacle"]
    dx = np.maximum(np.abs(centre[:, 0] - wall.position[0]) - length / 2, 0.0)
    dy = np.maximum(np.abs(centre[:, 1] - wall.position[1]) - width / 2, 0.0)
    over = np.hypot(dx, dy) <= s.block_width / 2
    assert over.sum() > 5
    return float((centre[over, 2] - s.block_height / 2).min() - (s.table_z + height))


# The fake learner's TP path comes down steeply past the wall: 12 mm over its top puts the
# palm's edge within the plan margin of it, so the check refuses it (a refused plan is not
# raised); 30 mm over it passes.
@pytest.mark.parametrize("skill, passes, demo", [("joint", 0.012, 0.04), ("tp", 0.03, 0.06)],
                         ids=["joint", "tp"])
async def test_a_learned_carry_low_over_the_wall_is_raised_to_the_demonstrated_clearance(
        skill: str, passes: float, demo: float) -> None:
    """The joint carry passing 12 mm over the wall with 40 mm demonstrated (the tp one 30 mm
    with 60 mm) is raised to at least that, says so, and the task still seats A on B."""
    height, learned_reason = await wall_height_for(passes, skill)
    s = settings(obstacle_sizes={"obstacle": [0.16, 0.03, height]}, skill_kind=skill)
    world, wall, actions, logged = await carrying_over_a_wall(s, height, demo)
    before = len(world.sent)
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    assert res.path == LEARNED and res.detail["used_learned_trajectory"] == 1.0
    d = res.detail
    assert d["learned_obstacle_clearance_mm"] == pytest.approx(passes * 1e3, abs=0.1)
    assert d["demo_clearance_mm"] == demo * 1e3
    assert d["raised_mm"] == pytest.approx((demo - passes + clearance.RAISE_EXTRA) * 1e3, abs=0.1)
    assert d["obstacle_clearance_mm"] >= demo * 1e3
    note = (f"{RAISED} {d['raised_mm']:.0f} mm over the obstacle to keep the demonstrated "
            f"{demo * 1e3:.0f} mm clearance (it passed {passes * 1e3:.0f} mm over it)")
    assert res.path_reason == f"{learned_reason}; {note}", res.path_reason
    assert f"transport: {note}" in logged
    assert block_clearance(world, wall, height, s, before) >= demo
    assert d["min_clearance_mm"] >= s.plan_margin * 1e3 and d["tcp_error_mm"] < 2.0
    assert_every_command_safe(world, s)
    rest = await run_sequence(world, actions, ["align", "insert", "release", "retreat", "home"])
    assert all(r.success for r in rest.values()), {k: r.cause for k, r in rest.items()}
    assert world.a[2] - world.b[2] == pytest.approx(SEATED_DZ, abs=1e-6)


@pytest.mark.parametrize("demo, keep", [(None, True), (0.04, False)],
                         ids=["no_demo_clearance", "turned_off"])
async def test_without_a_demonstrated_clearance_the_learned_carry_runs_unchanged(demo, keep
                                                                                 ) -> None:
    height, _ = await wall_height_for(0.012)
    s = settings(obstacle_sizes={"obstacle": [0.16, 0.03, height]}, keep_demo_clearance=keep)
    world, wall, actions, logged = await carrying_over_a_wall(s, height, demo)
    before = len(world.sent)
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    assert (res.path, res.path_reason) == (LEARNED, LEARNED_REASON)
    assert res.detail["obstacle_clearance_mm"] == pytest.approx(12.0, abs=0.1)
    assert not {"raised_mm", "demo_clearance_mm"} & set(res.detail)
    assert not [m for m in logged if m.startswith("transport:")]
    assert 0.010 < block_clearance(world, wall, height, s, before) < 0.040  # as learned: low


async def test_a_raise_that_cannot_be_planned_runs_the_learned_carry_and_says_so(monkeypatch
                                                                                ) -> None:
    height, _ = await wall_height_for(0.012)
    s = settings(obstacle_sizes={"obstacle": [0.16, 0.03, height]})
    world, wall, actions, logged = await carrying_over_a_wall(s, height, 0.04)
    monkeypatch.setattr(clearance, "raise_plan",
                        lambda *a, **k: motions.Plan.refused("unreachable: raised point 9"))
    res = await actions.run(goal("transport"))
    assert res.success and res.path == LEARNED, res.cause
    note = (f"{NOT_RAISED} (12 mm over the obstacle, under the demonstrated 40 mm): "
            "unreachable: raised point 9")
    assert res.path_reason == f"{LEARNED_REASON}; {note}", res.path_reason
    assert res.detail["clearance_raise_failed"] == 1.0 and res.detail["raised_mm"] == 0.0
    assert res.detail["obstacle_clearance_mm"] == pytest.approx(12.0, abs=0.1)
    assert f"transport: {note}; the learned plan runs unraised" in logged


async def test_a_raise_over_the_cap_is_capped_and_says_it_falls_short() -> None:
    height, _ = await wall_height_for(0.012)
    s = settings(obstacle_sizes={"obstacle": [0.16, 0.03, height]}, max_clearance_raise_m=0.01)
    world, wall, actions, logged = await carrying_over_a_wall(s, height, 0.04)
    res = await actions.run(goal("transport"))
    assert res.success and res.path == LEARNED, res.cause
    assert res.detail["raised_mm"] == 10.0 and res.detail["raise_capped"] == 1.0
    assert res.detail["obstacle_clearance_mm"] == pytest.approx(22.0, abs=0.5)
    assert "(capped by max_clearance_raise_m): 22 mm over it, short of the demonstrated 40 mm" \
        in res.path_reason, res.path_reason


def test_the_clearance_settings_are_validated() -> None:
    for bad, name in (({"keep_demo_clearance": "yes"}, "keep_demo_clearance"),
                      ({"max_clearance_raise_m": 0.0}, "max_clearance_raise_m"),
                      ({"max_clearance_raise_m": math.nan}, "max_clearance_raise_m")):
        with pytest.raises(ValueError, match=name):
            settings(**bad)
