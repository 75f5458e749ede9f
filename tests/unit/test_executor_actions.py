"""Executor actions against a fake robot (pure: no Zenoh, no physics engine) and, once, against
the in-process MuJoCo simulator.

The fake world integrates commands perfectly (the arm is where it was last sent one joint
state later), grasps block A when the fingers close around it, carries it, and presses it on
block B with a stiff spring: enough to check the sequencing, the safety of every command,
and each failure cause without the cost of physics."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable

import numpy as np
import pytest

from protocol import kinematics
from protocol.arrays import NDArray
from protocol.baxter import LOWER, MAX_SPEED, UPPER
from protocol.messages import EndpointState, ExecutorGoal, ObjectDetection, Trajectory
from services.executor import ik, motions
from services.executor.actions import A, ActionResult, B, RobotFault, RobotIO
from services.executor.goals import Actions
from services.executor.insert import PRESS_IK
from services.executor.place import (
    BASELINE_REASON,
    LEARNED,
    LEARNED_REASON,
    MIN_JERK,
    MIN_JERK_REFUSED,
    NO_TRAJECTORY,
    OVER_THE_TOP,
    REFUSED,
)
from services.executor.press import PressSettings, next_press
from services.executor.safety import table_margin
from services.executor.settings import ActionSettings

STATE_DT = 0.01  # the fake publishes joint states at 100 Hz of its own clock
SEATED_DZ = 0.025


class FakeWorld(RobotIO):
    """A perfect servo, a two-finger gripper and two blocks, in the base frame."""

    def __init__(self, settings: ActionSettings, *, a_xy=(0.66, -0.22), a_yaw=0.15,
                 b_xy=(0.64, -0.40), b_yaw=-0.1, stiffness: float = 10_000.0) -> None:
        super().__init__(settings)
        z = settings.block_on_table_z
        self.t = 0.0
        self.qm = ik.neutral_down(settings.arm)
        self.cmd: np.ndarray | None = None
        self.grip = "open"
        self.gap = 0.088
        self.a = np.array([a_xy[0], a_xy[1], z])
        self.b = np.array([b_xy[0], b_xy[1], z])
        self.a_yaw, self.b_yaw = a_yaw, b_yaw
        self.held: np.ndarray | None = None  # A's offset from the TCP while held
        self.stiffness = stiffness
        self.force = 0.0
        self.torque = np.zeros(3)
        self.bump = 0.0
        self.peak = 0.0
        self.alive = True
        self.a_bias = np.zeros(3)  # perception error on A
        self.see = {A, B}
        self.others: list[ObjectDetection] = []  # other objects perception reports (obstacles)
        self.traj: Trajectory | None = None
        self.sent: list[tuple[float, np.ndarray]] = []
        self.states = 0

    # ---- RobotIO
    def now(self) -> float:
        return self.t

    def joints(self) -> np.ndarray:
        return self.qm.copy()

    def endpoint(self) -> EndpointState:
        return EndpointState(arm=self.arm, position=[0.0, 0.0, 0.0], orientation=[1.0, 0, 0, 0],
                             force=[0.0, 0.0, self.force], torque=self.torque.tolist(),
                             gripper_opening=self.gap)

    def detections(self):
        objs = {}
        if A in self.see:
            objs[A] = ObjectDetection(label=A, position=(self.a + self.a_bias).tolist(), yaw=self.a_yaw)
        if B in self.see:
            objs[B] = ObjectDetection(label=B, position=self.b.tolist(), yaw=self.b_yaw)
        objs.update((o.label, o) for o in self.others)
        return self.t, objs

    def trajectory(self):
        return self.traj

    async def wait_state(self) -> None:
        await asyncio.sleep(0)
        if not self.alive:
            raise RobotFault("joint states lost (fake)")
        self.t += STATE_DT
        self.states += 1
        if self.cmd is not None:
            self.qm = self.cmd.copy()
        self._physics()

    def write_joints(self, q: np.ndarray) -> None:
        # After a fault only the hold (the last command again) may go out.
        assert self.alive or np.array_equal(q, self.sent[-1][1]), "a move after the fault"
        self.sent.append((self.t, q.copy()))
        self.cmd = q.copy()

    def write_gripper(self, command: str, force: float, opening: float = 0.0) -> None:
        self.grip = "open" if command == "position" and opening > 0.05 else (
            "closing" if command == "position" else command)

    # ---- the world
    def _physics(self) -> None:
        s = self.settings
        tcp = self.tcp(self.qm)
        if self.grip == "close" and self.held is None:
            d = self.a - tcp
            between = np.linalg.norm(d[:2]) < 0.01 and abs(d[2] + s.grasp_offset_z) < 0.008
            if between:
                self.held = d
            self.gap = 0.030 if between else 0.008
        if self.grip == "open":
            self.gap = 0.088
            if self.held is not None:
                self.held = None
                off = np.linalg.norm(self.a[:2] - self.b[:2])
                on_b = off < 0.001 and abs(self.a[2] - (self.b[2] + SEATED_DZ)) < 0.002
                self.a[2] = self.b[2] + SEATED_DZ if on_b else s.block_on_table_z
        self.force = 0.0
        self.torque = np.zeros(3)
        if self.held is not None:
            want = tcp + self.held
            d = want[:2] - self.b[:2]
            off = np.linalg.norm(d)
            # Aligned within the 1 mm stud clearance: A seats; overlapping: it lands on the studs.
            floor = (self.b[2] + SEATED_DZ if off < 0.001 else
                     self.b[2] + SEATED_DZ + s.stud_height if off < 0.03 else s.block_on_table_z)
            if want[2] < floor:
                self.force = self.stiffness * (floor - want[2])
                want[2] = floor
                if 0.001 <= off < 0.03:
                    # On the studs: A's rim on the side away from its offset carries the press.
                    c, si = math.cos(self.b_yaw), math.sin(self.b_yaw)
                    d_b = np.array([c * d[0] + si * d[1], -si * d[0] + c * d[1]])
                    axis = int(np.argmax(np.abs(d_b) / [0.03, 0.015]))
                    rim_b = np.zeros(2)
                    rim_b[axis] = -math.copysign([0.027, 0.013][axis], d_b[axis])
                    rim = want[:2] + [c * rim_b[0] - si * rim_b[1], si * rim_b[0] + c * rim_b[1]]
                    lever = rim - tcp[:2]  # the hand axis passes through the TCP
                    self.torque = np.array([lever[1] * self.force, -lever[0] * self.force, 0.0])
            self.a = want
        self.force += self.bump  # an unexpected collision, for tests
        self.peak = max(self.peak, self.force)


def settings(insert: dict | None = None, **kw) -> ActionSettings:
    """Action settings with ``kw`` changed, and ``insert`` the press settings changed."""
    return ActionSettings(insert=PressSettings(**(insert or {})), **kw)


def goal(action: str, timeout_s: float = 30.0, **params: float) -> ExecutorGoal:
    return ExecutorGoal(goal_id=action, action=action, params=params, timeout_s=timeout_s)


async def run_sequence(world: FakeWorld, actions: Actions, names: list[str]) -> dict[str, object]:
    results = {}
    for name in names:
        res = await actions.run(goal(name))
        results[name] = res
        if not res.success:
            break
    return results


PICK_AND_PLACE = ["locate", "approach", "descend", "grasp", "lift", "transport", "align",
                  "insert", "hold", "release", "retreat", "home"]


def assert_every_command_safe(world: FakeWorld, s: ActionSettings) -> None:
    """Finite, inside the limits, no faster than the safety layer allows between commands."""
    times = np.array([t for t, _ in world.sent])
    q = np.stack([q for _, q in world.sent])
    assert np.isfinite(q).all()
    assert (q >= LOWER - 1e-12).all() and (q <= UPPER + 1e-12).all()
    dt = np.diff(times)
    speed = np.abs(np.diff(q, axis=0)) / np.maximum(dt, 1e-9)[:, None]
    moving = dt > 0
    assert (speed[moving] <= MAX_SPEED * s.speed_scale * (1 + 1e-6)).all()


async def test_pick_transport_align_insert_release_seats_a_on_b() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    results = await run_sequence(world, actions, PICK_AND_PLACE)
    failed = {k: (r.cause, r.detail) for k, r in results.items() if not r.success}
    assert not failed and len(results) == len(PICK_AND_PLACE)
    # A ended on B, seated, the press stopped at the threshold and never beyond +5 N.
    assert np.linalg.norm(world.a[:2] - world.b[:2]) < 1e-3
    assert world.a[2] - world.b[2] == pytest.approx(SEATED_DZ, abs=1e-6)
    assert s.insert.seat_force_n <= results["insert"].detail["peak_force_n"] <= s.insert.seat_force_n + 5
    assert world.peak <= s.insert.seat_force_n + 5
    assert results["transport"].detail["used_learned_trajectory"] == 0.0
    assert (results["transport"].path, results["transport"].path_reason) == \
        (MIN_JERK, NO_TRAJECTORY)
    assert all(r.path == "" for name, r in results.items() if name != "transport")
    assert results["grasp"].detail["opening_mm"] == pytest.approx(30.0)
    # The fake's spring lets the hand sink force / stiffness (1.4 mm at 14 N) below the seat.
    assert -2.0 < results["insert"].detail["seat_height_error_mm"] < 0.0
    for name, r in results.items():
        print(f"{name:9s} {r.detail.get('duration_s', 0):6.2f} s  {r.detail}")
    assert_every_command_safe(world, s)
    # Home is the neutral down posture.
    np.testing.assert_allclose(world.qm, ik.neutral_down("right"), atol=s.settle_tolerance)


async def test_align_corrects_a_perceived_offset_of_the_held_block() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    # A was grasped 4 mm off (x): after transport it is 4 mm off B; align must see and fix it.
    world.held[:2] += [0.004, 0.0]
    results = await run_sequence(world, actions, ["transport", "align", "insert"])
    align = results["align"]
    assert align.success, align.cause
    assert align.detail["initial_offset_mm"] == pytest.approx(4.0, abs=0.3)
    assert align.detail["alignment_error_mm"] <= s.align_tolerance * 1e3
    assert results["insert"].success, results["insert"].cause
    assert world.a[2] - world.b[2] == pytest.approx(SEATED_DZ, abs=1e-6)


def carry(world: FakeWorld, actions: Actions, s: ActionSettings) -> Trajectory:
    """A learned carry from the arm to above B with an arc in S1, 50 samples over 4 s."""
    q0 = world.joints()
    qb = actions._solve(actions._above_b_tcp(actions.memory.b, s.place_clearance),
                        actions._place_yaw(actions.memory.b), seed=q0)
    t = np.linspace(0.0, 4.0, 50)
    means = q0 + (qb - q0) * (t / 4.0)[:, None]
    means[:, 1] -= 0.15 * np.sin(np.pi * t / 4.0)
    return Trajectory(skill="assembly", arm="right", joint_names=list(world.joint_names),
                      times=NDArray.of(t), means=NDArray.of(means))


async def test_transport_follows_a_learned_trajectory_when_one_was_received() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    world.traj = carry(world, actions, s)  # with a bump in S1 (a demonstrated arc)
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    assert res.detail["used_learned_trajectory"] == 1.0
    assert (res.path, res.path_reason) == (LEARNED, LEARNED_REASON)
    assert res.detail["move_s"] >= 4.0 - 1e-9
    # It arrives where the min-jerk move would: above B.
    assert res.detail["tcp_error_mm"] < 2.0
    assert_every_command_safe(world, s)


def out_of_limits(traj: Trajectory) -> Trajectory:
    """The carry with S1 swinging far past its limit half-way (the planner refuses it)."""
    means = traj.means.numpy().copy()
    means[20:30, 1] = 5.0
    return Trajectory(skill=traj.skill, arm=traj.arm, joint_names=traj.joint_names,
                      times=traj.times, means=NDArray.of(means))


def without_elbow(traj: Trajectory) -> Trajectory:
    """The carry without the E1 column (a model learned on other joints)."""
    keep = [i for i, n in enumerate(traj.joint_names) if n != "right_e1"]
    return Trajectory(skill=traj.skill, arm=traj.arm,
                      joint_names=[traj.joint_names[i] for i in keep], times=traj.times,
                      means=NDArray.of(traj.means.numpy()[:, keep]))


def other_arm(traj: Trajectory) -> Trajectory:
    return Trajectory(skill=traj.skill, arm="left",
                      joint_names=[n.replace("right_", "left_") for n in traj.joint_names],
                      times=traj.times, means=traj.means)


@pytest.mark.parametrize("make, path, reason", [
    (carry, LEARNED, LEARNED_REASON),
    (None, MIN_JERK, NO_TRAJECTORY),
    (without_elbow, MIN_JERK, "trajectory lacks right_e1"),
    (other_arm, MIN_JERK, "trajectory is for the left arm, not the right"),
    (out_of_limits, MIN_JERK, REFUSED + ": refused: retargeted trajectory leaves the joint limits"),
], ids=["learned", "none_received", "lacks_joints", "other_arm", "refused"])
async def test_transport_result_names_the_path_it_took_and_why(make, path, reason) -> None:
    """The result says which way the carry went and why, in fields a program reads (the
    node copies them into ExecutorResult.path and path_reason); the log says it too."""
    s = settings()
    world = FakeWorld(s)
    logged: list[str] = []
    actions = Actions(world, s, log=logged.append)
    await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    world.traj = None if make is None else (
        carry(world, actions, s) if make is carry else make(carry(world, actions, s)))
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    assert res.path == path
    assert res.path_reason.startswith(reason), res.path_reason
    assert res.detail["used_learned_trajectory"] == float(path == LEARNED)
    assert res.detail.get("learned_refused", 0.0) == float(reason.startswith(REFUSED))
    fell_back = [m for m in logged if m.startswith("transport:")]
    assert fell_back == ([] if path == LEARNED else [f"transport: {res.path_reason}; a min-jerk "
                                                      "joint move instead"])
    assert res.detail["tcp_error_mm"] < 2.0  # either way it arrives above B
    # The next goal reports no path of its own.
    assert (await actions.run(goal("align"))).path == ""


def through_the_table(traj: Trajectory) -> Trajectory:
    """The carry with S1 lowered by up to 0.6 rad half-way: the hand dips through the table."""
    means = traj.means.numpy().copy()
    t = traj.times.numpy()
    means[:, 1] += 0.6 * np.sin(np.pi * t / t[-1])
    return Trajectory(skill=traj.skill, arm=traj.arm, joint_names=traj.joint_names,
                      times=traj.times, means=NDArray.of(means))


def lowest_point(s: ActionSettings, q: np.ndarray) -> np.ndarray:
    """Height (m, base frame) of the lowest of the fingertips and a held brick's underside,
    per command (N, 7), for a gripper pointing down (the transport keeps it so)."""
    tcp_z = kinematics.fk_hand(s.arm, q)[:, 2, 3] - s.tcp_offset
    fingertips = tcp_z - (0.068 - s.tcp_offset)
    return np.minimum(fingertips, tcp_z - s.grasp_offset_z - s.block_height / 2)


async def test_a_learned_path_through_the_table_is_refused_before_any_command_is_sent() -> None:
    """The acceptance test of issue 20, item 3: the planner accepts the learned carry (it is
    within the joint limits), the world check refuses it before its first command, and the
    min-jerk move that runs instead never goes near the table."""
    s = settings()
    world = FakeWorld(s)
    logged: list[str] = []
    actions = Actions(world, s, log=logged.append)
    await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    learned = carry(world, actions, s)
    world.traj = through_the_table(learned)
    # What the learned plan would command: deep below the table top half-way.
    means = world.traj.means.numpy()
    plan = motions.transport_plan(s.arm, means[:, :4], world.traj.times.numpy(), world.joints(),
                                  learned.means.numpy()[-1], actions._place_yaw(actions.memory.b),
                                  speed_fraction=s.joint_speed_fraction * s.speed_scale)
    assert plan.ok, plan.reason
    assert lowest_point(s, plan.q).min() < s.table_z - 0.05
    before = len(world.sent)
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    sent = np.stack([q for _, q in world.sent[before:]])
    assert lowest_point(s, sent).min() > s.table_z + 0.05  # none of its commands went out
    assert res.path == MIN_JERK and res.path != LEARNED
    assert res.path_reason.startswith(REFUSED + ": ") and "below the table top at t=" in \
        res.path_reason, res.path_reason
    assert res.detail["learned_refused"] == 1.0 and res.detail["used_learned_trajectory"] == 0.0
    assert res.detail["learned_clearance_mm"] < -50.0
    assert res.detail["min_clearance_mm"] > s.plan_margin * 1e3  # what ran: clear
    assert [m for m in logged if m.startswith("transport:")] == \
        [f"transport: {res.path_reason}; a min-jerk joint move instead"]


def wall_between_a_and_b(world: FakeWorld, height: float = 0.14) -> ObjectDetection:
    """A wall (the default obstacle size, 16 x 3 cm) across the A-B line, half-way."""
    mid = (world.a + world.b) / 2
    return ObjectDetection(label="obstacle", position=[mid[0], mid[1], mid[2] + height / 2],
                           yaw=0.0)


def flat_carry(world: FakeWorld, actions: Actions, s: ActionSettings) -> Trajectory:
    """A learned carry without its arc: through the wall at the lift height."""
    traj = carry(world, actions, s)
    t = traj.times.numpy()
    means = traj.means.numpy().copy()
    means[:, 1] += 0.15 * np.sin(np.pi * t / t[-1])
    return Trajectory(skill=traj.skill, arm=traj.arm, joint_names=traj.joint_names,
                      times=traj.times, means=NDArray.of(means))


async def holding_a_before_a_wall(s: ActionSettings
                                  ) -> tuple[FakeWorld, ObjectDetection, Actions, list[str]]:
    """A fake world with a wall between A and B, A picked and lifted: the world, the wall,
    the actions and their log."""
    world = FakeWorld(s)
    wall = wall_between_a_and_b(world)
    world.others = [wall]
    logged: list[str] = []
    actions = Actions(world, s, log=logged.append)
    await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    return world, wall, actions, logged


@pytest.mark.parametrize("learned", [True, False], ids=["learned_hits", "none_received"])
async def test_a_carry_into_an_obstacle_goes_over_the_top(learned: bool) -> None:
    """The learned carry and the min-jerk move both go through a wall between A and B: both
    refused, the over-the-top path runs, every command keeps the held brick over the wall,
    and the task still ends with A seated on B."""
    s = settings()
    world, wall, actions, logged = await holding_a_before_a_wall(s)
    world.traj = flat_carry(world, actions, s) if learned else None
    before = len(world.sent)
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    assert res.path == OVER_THE_TOP
    first = REFUSED + ": " if learned else NO_TRAJECTORY + "; "
    assert res.path_reason.startswith(first), res.path_reason
    assert f"; {MIN_JERK_REFUSED}: " in res.path_reason and "inside obstacle" in res.path_reason
    assert res.detail["min_jerk_refused"] == 1.0 and res.detail["min_jerk_clearance_mm"] < 0
    assert res.detail.get("learned_refused", 0.0) == float(learned)
    assert res.detail["min_clearance_mm"] >= s.plan_margin * 1e3
    assert res.detail["tcp_error_mm"] < 2.0
    # Independently of the world model: over the wall's footprint (grown by the brick's and
    # the fingers' reach), the lowest point is above its top.
    sent = np.stack([q for _, q in world.sent[before:]])
    tcp = kinematics.fk_hand(s.arm, sent)[:, :3, 3]
    over = (np.abs(tcp[:, 0] - wall.position[0]) < 0.08 + 0.06) & \
        (np.abs(tcp[:, 1] - wall.position[1]) < 0.015 + 0.06)
    assert over.sum() > 5
    assert lowest_point(s, sent)[over].min() > s.table_z + 0.14
    assert [m for m in logged if m.startswith("transport:")] == [
        f"transport: {res.path_reason.rsplit('; over the top', 1)[0]}; over the top "
        f"({res.path_reason.rsplit('(', 1)[1]} instead"]
    rest = await run_sequence(world, actions, ["align", "insert", "release", "retreat", "home"])
    assert all(r.success for r in rest.values()), {k: r.cause for k, r in rest.items()}
    assert world.a[2] - world.b[2] == pytest.approx(SEATED_DZ, abs=1e-6)


async def test_the_min_jerk_baseline_runs_through_the_wall_and_says_so() -> None:
    """transport = min_jerk (lfd eval --transport min-jerk): the min-jerk move runs even
    though a learned carry was received and the world check finds the wall in its way; the
    result names the baseline, reports what the check found (not enforced) and the log says
    it. The commands do go through the wall: that is what the baseline measures."""
    s = settings(transport="min_jerk")
    world, wall, actions, logged = await holding_a_before_a_wall(s)
    world.traj = carry(world, actions, s)
    before = len(world.sent)
    res = await actions.run(goal("transport"))
    assert res.success, res.cause
    assert res.path == MIN_JERK and res.detail["used_learned_trajectory"] == 0.0
    assert res.path_reason.startswith(BASELINE_REASON + "; the world check would refuse it "
                                      "(not enforced): "), res.path_reason
    assert res.detail["baseline_would_touch"] == 1.0 and res.detail["min_clearance_mm"] < 0
    assert res.detail["path_length_mm"] > 50.0
    assert f"transport: {res.path_reason}" in logged
    sent = np.stack([q for _, q in world.sent[before:]])
    tcp = kinematics.fk_hand(s.arm, sent)[:, :3, 3]
    over = (np.abs(tcp[:, 0] - wall.position[0]) < 0.08) & \
        (np.abs(tcp[:, 1] - wall.position[1]) < 0.015)
    assert over.any() and lowest_point(s, sent)[over].min() < s.table_z + 0.14


def test_transport_setting_is_validated() -> None:
    with pytest.raises(ValueError, match="transport must be learned or min_jerk"):
        settings(transport="straight")


async def test_transport_refuses_when_not_even_over_the_top_is_clear() -> None:
    """A wall seen after the lift, too tall to carry over: refused with every reason, and
    the arm does not move."""
    s = settings(obstacle_sizes={"obstacle": [0.16, 0.03, 1.5]})
    world = FakeWorld(s)
    logged: list[str] = []
    actions = Actions(world, s, log=logged.append)
    await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    world.others = [wall_between_a_and_b(world, 1.5)]
    world.traj = flat_carry(world, actions, s)
    before = len(world.sent)
    res = await actions.run(goal("transport"))
    assert not res.success
    assert res.cause.startswith(f"transport refused: {REFUSED}: ")
    assert f"; {MIN_JERK_REFUSED}: " in res.cause and "; over the top unreachable: " in res.cause
    assert res.detail["learned_refused"] == res.detail["min_jerk_refused"] == 1.0
    held = world.sent[before - 1][1]
    assert all(np.array_equal(q, held) for _, q in world.sent[before:])  # holds only
    assert any("over the top unreachable" in m for m in logged)


async def test_a_descent_into_an_obstacle_is_refused_before_it_moves() -> None:
    """An obstacle where the open fingers would come down beside A: the descent is refused
    with what it would hit; the arm stays at the approach height."""
    s = settings()
    world = FakeWorld(s)
    logged: list[str] = []
    actions = Actions(world, s, log=logged.append)
    await run_sequence(world, actions, ["locate", "approach"])
    yaw = world.hand_yaw()
    side = np.array([math.sin(yaw), -math.cos(yaw)])  # the hand's y axis: across the fingers
    xy = world.a[:2] + 0.048 * side
    world.others = [ObjectDetection(label="obstacle", position=[xy[0], xy[1], s.table_z + 0.07],
                                    yaw=yaw)]
    before = len(world.sent)
    res = await actions.run(goal("descend"))
    assert not res.success and res.cause.startswith("path refused: descent: fingers ")
    assert "inside obstacle" in res.cause and res.detail["min_clearance_mm"] < 0
    held = world.sent[before - 1][1]
    assert all(np.array_equal(q, held) for _, q in world.sent[before:])  # holds only
    assert any(m.startswith("descent refused: fingers ") for m in logged)


def test_executor_result_carries_the_path_and_old_payloads_still_decode() -> None:
    import msgspec

    from protocol import codec
    from protocol.messages import ExecutorResult

    msg = ExecutorResult(goal_id="g", action="transport", success=True, path=MIN_JERK,
                         path_reason=NO_TRAJECTORY)
    back = codec.decode(codec.encode(msg), ExecutorResult)
    assert (back.path, back.path_reason) == (MIN_JERK, NO_TRAJECTORY)
    old = msgspec.msgpack.encode({"goal_id": "g", "action": "transport", "success": True,
                                  "cause": "", "detail": {"move_s": 1.0}})
    back = codec.decode(old, ExecutorResult)
    assert (back.path, back.path_reason) == ("", "") and back.detail == {"move_s": 1.0}


async def test_locate_names_the_missing_block() -> None:
    s = settings(locate_wait_s=0.3)
    world = FakeWorld(s)
    world.see = {A}
    res = await Actions(world, s).run(goal("locate"))
    assert not res.success and res.cause == "object not found: block_b"


class NoisyWorld(FakeWorld):
    """Every frame's detections off by fresh noise: 1 mm per axis, 2 deg of yaw."""

    def __init__(self, settings: ActionSettings, seed: int = 0) -> None:
        super().__init__(settings)
        self.rng = np.random.default_rng(seed)

    def detections(self):
        t, objs = super().detections()
        noisy = {}
        for label, d in objs.items():
            noisy[label] = ObjectDetection(
                label=label, position=(np.array(d.position) + self.rng.normal(0, 0.001, 3)).tolist(),
                yaw=d.yaw + self.rng.normal(0, math.radians(2.0)))
        return t, noisy


async def test_locate_averages_a_second_of_frames() -> None:
    s = settings()
    world = NoisyWorld(s)
    actions = Actions(world, s)
    res = await actions.run(goal("locate"))
    assert res.success and res.detail["a_frames"] >= 50 and res.detail["b_frames"] >= 50
    a, b = actions.memory.a, actions.memory.b
    err_a = np.linalg.norm(np.array(a.position[:2]) - world.a[:2])
    err_b = np.linalg.norm(np.array(b.position[:2]) - world.b[:2])
    print(f"averaged over {res.detail['a_frames']:.0f} frames: A {err_a * 1e3:.2f} mm, "
          f"B {err_b * 1e3:.2f} mm off; yaw {math.degrees(a.yaw - world.a_yaw):+.2f} deg")
    assert err_a < 0.0006 and err_b < 0.0006  # one frame: 1.4 mm rms
    assert abs(a.yaw - world.a_yaw) < math.radians(0.7)
    # Without averaging the estimate is one frame's.
    one = Actions(NoisyWorld(settings(locate_average_s=0.0)), settings(locate_average_s=0.0))
    res = await one.run(goal("locate"))
    assert res.success and res.detail["a_frames"] == 1.0


async def test_unreachable_block_is_refused_with_the_reason() -> None:
    s = settings()
    world = FakeWorld(s, a_xy=(1.6, -0.2))
    actions = Actions(world, s)
    assert (await actions.run(goal("locate"))).success
    res = await actions.run(goal("approach"))
    assert not res.success and res.cause.startswith("unreachable:"), res.cause
    assert world.sent == [] or np.allclose(world.sent[-1][1], world.sent[0][1])  # never moved


async def test_grasp_on_nothing_fails_and_a_retry_from_above_works() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    await run_sequence(world, actions, ["locate", "approach", "descend"])
    real_a = world.a.copy()
    world.a = world.a + [0.0, 0.05, 0.0]  # A slid away before the fingers closed
    res = await actions.run(goal("grasp"))
    assert not res.success and res.cause == "grasp failed: fingers closed on nothing"
    assert res.detail["opening_mm"] == pytest.approx(8.0)
    # The sequencer retries from approach: A is back where perception now sees it.
    world.a = real_a
    results = await run_sequence(world, actions, ["approach", "descend", "grasp", "lift"])
    assert all(r.success for r in results.values()), {k: r.cause for k, r in results.items()}
    assert world.held is not None


async def test_losing_the_block_during_lift_is_a_grasp_failure() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    await run_sequence(world, actions, ["locate", "approach", "descend", "grasp"])
    world.grip = "open"  # the fingers slip open
    world.held = None
    world.grip = "close"
    world.gap = 0.008
    world.a = world.a + [0.0, 0.2, 0.0]
    res = await actions.run(goal("lift"))
    assert not res.success and res.cause == "grasp failed: lost the block during lift"


async def test_press_above_the_abort_limit_is_a_force_limit() -> None:
    # A stiff contact and a coarse step (no slowing down with the force): one step goes
    # from below 14 N to above 25 N.
    s = settings(insert={"speed": 0.1, "slow_speed": 0.1, "max_step": 0.001, "max_lead": 0.002,
                         "min_speed_fraction": 1.0})
    world = FakeWorld(s, stiffness=200_000.0)
    actions = Actions(world, s)
    results = await run_sequence(world, actions, PICK_AND_PLACE[:8])
    res = results["insert"]
    assert not res.success and res.cause == "force limit"
    assert res.detail["peak_force_n"] >= s.insert.abort_force_n


async def test_press_on_the_stud_tops_is_not_called_seated() -> None:
    # align_tolerance: the 5 mm error is not corrected; no search: the first press decides.
    s = settings(align_tolerance=0.006, insert={"search_attempts": 0})
    world = FakeWorld(s)
    actions = Actions(world, s)
    await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    world.held[:2] += [0.005, 0.0]
    results = await run_sequence(world, actions, ["transport", "align"])
    assert results["align"].detail["alignment_error_mm"] == pytest.approx(5.0, abs=0.3)
    res = await actions.run(goal("insert"))
    assert not res.success and res.cause == "not seated: stopped high (misaligned?)"
    # 6 mm stud height less the 1.4 mm the fake spring gives at 14 N.
    assert res.detail["seat_height_error_mm"] == pytest.approx(4.6, abs=0.5)


async def test_press_on_the_studs_searches_towards_the_touching_rim_and_seats() -> None:
    s = settings(align_tolerance=0.006)  # align leaves the offset alone: the press must find it
    world = FakeWorld(s)
    actions = Actions(world, s)
    await run_sequence(world, actions, ["locate", "approach", "descend", "grasp", "lift"])
    c, si = math.cos(world.b_yaw), math.sin(world.b_yaw)
    world.held[:2] += 0.0016 * np.array([c, si])  # 1.6 mm along B's long axis
    results = await run_sequence(world, actions, ["transport", "align", "insert"])
    res = results["insert"]
    assert res.success, (res.cause, res.detail)
    assert res.detail["attempts"] == 2.0
    shift = np.array([res.detail["search_x_mm"], res.detail["search_y_mm"]])
    np.testing.assert_allclose(shift, -1.8 * np.array([c, si]), atol=1e-3)  # mm, rounded
    assert world.a[2] - world.b[2] == pytest.approx(SEATED_DZ, abs=1e-6)
    assert res.detail["peak_force_n"] <= s.insert.seat_force_n + 5


def test_search_shifts_then_turns_within_bounds_and_never_repeats_a_place() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    actions.memory.b = ObjectDetection(label=B, position=world.b.tolist(), yaw=0.0)
    xy0, yaw0 = np.array([0.6, -0.4]), 0.5
    tried = [(xy0.copy(), yaw0)]

    def next_(xy, yaw, lever, twist):
        nxt = next_press(xy, yaw, yaw0, np.asarray(lever), twist, tried, actions.memory.b.yaw,
                         s.insert)
        if nxt is not None:
            tried.append(nxt)
        return nxt

    # A contact at A's +x end wall: shift +x by one step, yaw kept.
    xy1, yaw1 = next_(xy0, yaw0, [0.025, 0.0], 0.0)
    np.testing.assert_allclose(xy1 - xy0, [s.insert.search_step, 0.0])
    assert yaw1 == yaw0
    # The contact flips to the -x wall: going back is no news, so across the other axis.
    xy2, yaw2 = next_(xy1, yaw1, [-0.025, 0.0], 0.0)
    np.testing.assert_allclose(xy2 - xy1, [0.0, s.insert.search_step])
    # A central contact: turn the way it twists A, again (two steps add up, no more), then
    # one step the other way from the aligned yaw.
    th = s.insert.search_yaw
    xy3, yaw3 = next_(xy2, yaw2, [0.0, 0.0], -0.01)
    np.testing.assert_allclose(xy3, xy2)
    assert yaw3 == pytest.approx(yaw0 - th)
    xy4, yaw4 = next_(xy3, yaw3, [0.0, 0.0], -0.01)
    assert yaw4 == pytest.approx(yaw0 - 2 * th)
    xy5, yaw5 = next_(xy4, yaw4, [0.0, 0.0], -0.01)
    assert yaw5 == pytest.approx(yaw0 + th)
    # Nothing left at this place: no candidate.
    assert next_(xy5, yaw5, [0.0, 0.0], -0.01) is None


def test_search_turns_first_when_a_central_contact_twists_a_hard() -> None:
    # A central contact (two opposite corners on the studs) says nothing about xy: the twist
    # decides. (A side contact, [0, -12] mm, used to turn first too: it now shifts, see
    # tests/unit/test_press_search.py.)
    s = settings()
    actions = Actions(FakeWorld(s), s)
    actions.memory.b = ObjectDetection(label=B, position=[0.6, -0.4, -0.16], yaw=0.0)
    xy0, yaw0 = np.array([0.6, -0.4]), 0.2
    twist = -1.5 * s.insert.search_twist_nm  # as a block turned +3 deg on B's studs reads
    xy, yaw = next_press(xy0, yaw0, yaw0, np.array([0.004, -0.005]), twist, [(xy0, yaw0)],
                         actions.memory.b.yaw, s.insert)
    np.testing.assert_allclose(xy, xy0)
    assert yaw == pytest.approx(yaw0 - s.insert.search_yaw)


class CompliantWorld(FakeWorld):
    """A servo that gives under load, as the simulated Baxter's does: the hand stays
    force / servo_k above the command (at 14 N the press target runs 1.75 mm below the
    hand), the contact spring and the servo in series. Records (t, press force)."""

    def __init__(self, settings: ActionSettings, servo_k: float = 8000.0, **kw) -> None:
        super().__init__(settings, **kw)
        self.servo_k = servo_k
        self.forces: list[tuple[float, float]] = []

    def _physics(self) -> None:
        super()._physics()  # the contact spring's force with the hand at the command
        self.force *= self.servo_k / (self.servo_k + self.stiffness)
        self.torque *= self.servo_k / (self.servo_k + self.stiffness)
        if self.force > 0:
            s = self.settings
            hand = kinematics.fk_hand(s.arm, self.qm)
            res = ik.solve_down(s.arm, hand[:3, 3] + [0.0, 0.0, self.force / self.servo_k],
                                kinematics.hand_yaw(hand[:3, :3]), self.qm, q_rest=self.qm,
                                config=PRESS_IK)
            assert res.ok, res.reason
            self.qm = res.q
        self.forces.append((self.t, self.force))


async def test_press_eases_off_smoothly_to_the_measured_height_after_the_seat_decision(
        ) -> None:
    # The last target is 1.75 mm below the hand at the decision: the ease-off brings the
    # command up to the measured height within relax_s, so the force is gone once it is
    # over and never rises past the decision, and without a step (a jump to the measured
    # joints rings the wrist sensor).
    s = settings()
    world = CompliantWorld(s, stiffness=200_000.0)  # A seats on B's top face: stiff
    actions = Actions(world, s)
    results = await run_sequence(world, actions, PICK_AND_PLACE[:8])
    res = results["insert"]
    assert res.success, (res.cause, res.detail)
    assert res.detail["lead_mm"] > 1.0  # the servo really gave
    p = s.insert
    t_seat = next(t for t, f in world.forces if f >= p.seat_force_n)
    after = [(t, f) for t, f in world.forces if t >= t_seat]
    assert max(f for _, f in after) <= p.seat_force_n + 0.5
    settled = [f for t, f in after if t > t_seat + p.relax_s + 0.05]
    assert settled and max(settled) < 0.1 * p.seat_force_n, settled
    # Smooth: from the last press command on, no command steps by more than the mean rate
    # over relax_s (with 10 % for the IK), the lead being what is eased off.
    first = max(i for i, (t, _) in enumerate(world.sent) if t < t_seat)
    z = np.array([world.tcp(q)[2] for _, q in world.sent[first:]])
    assert np.abs(np.diff(z)).max() <= 1.1 * res.detail["lead_mm"] * 1e-3 * \
        world.period / p.relax_s


async def test_press_that_never_meets_resistance_is_a_miss() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    await run_sequence(world, actions, PICK_AND_PLACE[:7])
    world.b = world.b + [0.0, 0.0, -0.05]  # B is not where the press expects it
    res = await actions.run(goal("insert"))
    assert not res.success and res.cause == "insert missed: no contact force"
    assert res.detail["travel_mm"] == pytest.approx(s.insert.max_travel * 1e3, abs=0.5)


async def test_a_collision_during_any_motion_stops_it_as_a_force_limit() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    assert (await actions.run(goal("locate"))).success
    task = asyncio.ensure_future(actions.run(goal("approach")))
    while world.t < 0.5:
        await asyncio.sleep(0)
    world.bump = 45.0
    res = await task
    assert not res.success and res.cause == "force limit"
    assert res.detail["force_n"] >= s.collision_force_n
    np.testing.assert_array_equal(world.sent[-1][1], world.sent[-2][1])  # held


async def test_goal_timeout_holds_and_reports_timeout() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    assert (await actions.run(goal("locate"))).success
    res = await actions.run(goal("approach", timeout_s=0.5))
    assert not res.success and res.cause == "timeout"
    assert res.detail["duration_s"] == pytest.approx(0.5, abs=0.05)
    # Held: the last two commands are the same position.
    np.testing.assert_allclose(world.sent[-1][1], world.sent[-2][1], atol=1e-3)


async def test_joint_states_lost_mid_motion_holds_and_never_resumes() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    assert (await actions.run(goal("locate"))).success
    task = asyncio.ensure_future(actions.run(goal("approach")))
    while world.t < 0.5:
        await asyncio.sleep(0)
    world.alive = False  # write_joints asserts nothing is sent from now on
    res = await task
    assert not res.success and res.cause.startswith("fault: joint states lost")
    held = world.sent[-1][1]
    # A new goal while the states are still missing fails at once, without moving.
    res = await actions.run(goal("approach"))
    assert not res.success and res.cause.startswith("fault:")
    assert np.array_equal(world.sent[-1][1], held)


async def test_cancelling_an_action_holds_the_arm() -> None:
    s = settings()
    world = FakeWorld(s)
    actions = Actions(world, s)
    assert (await actions.run(goal("locate"))).success
    task = asyncio.ensure_future(actions.run(goal("approach")))
    while world.t < 0.5:
        await asyncio.sleep(0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert world.last_command is not None and world.last_command.held


# --------------------------------------------------------------------------- follow mode


class Teacher:
    """A stream of mapped targets: a slow sine on S0 and E1, stamped on the fake's clock."""

    def __init__(self, world: FakeWorld) -> None:
        self.world = world
        self.q0 = world.joints()
        self.until = math.inf
        self.nan_at = math.inf
        self.latest: tuple[np.ndarray, float] | None = None
        self.last_t = -math.inf
        self.period = 1 / 30  # s between targets: 30 Hz like the Kinect chain
        self.count = 0  # targets made

    def __call__(self) -> tuple[np.ndarray, float] | None:
        t = self.world.now()
        # New targets at the period, while the teacher is "seen".
        if t < self.until and t - self.last_t >= self.period - 1e-9:
            q = self.q0 + np.array([0.3, 0, 0, 0.2, 0, 0, 0]) * math.sin(t)
            if t >= self.nan_at:
                q[2] = math.nan
            self.latest = (q, t)
            self.last_t = t
            self.count += 1
        return self.latest


async def test_follow_tracks_targets_and_holds_when_they_go_stale() -> None:
    s = settings()
    world = FakeWorld(s)
    teacher = Teacher(world)
    teacher.until = 2.0
    actions = Actions(world, s)
    res = await actions.run(goal("follow"), teacher)
    assert not res.success and res.cause == "deadman: teach targets stale"
    # Tracked while fed: the command equals the latest target within the rate limit.
    t_sent = np.array([t for t, _ in world.sent])
    q_sent = np.stack([q for _, q in world.sent])
    k = int(np.searchsorted(t_sent, 1.9))
    expected = teacher.q0 + np.array([0.3, 0, 0, 0.2, 0, 0, 0]) * math.sin(teacher.last_t)
    assert np.abs(q_sent[-1] - expected).max() < 1e-9  # the last command is the last target
    assert np.abs(q_sent[k] - teacher.q0).max() > 0.1  # it really moved
    # Held within the deadman time (plus one command period) after the last target.
    reaction = world.now() - teacher.last_t
    print(f"deadman reaction (fake clock): {reaction * 1e3:.0f} ms")
    assert s.deadman_s < reaction <= s.deadman_s + 1 / s.command_rate_hz + 1e-9
    assert_every_command_safe(world, s)


@pytest.mark.parametrize("hz", [30.0, 12.0])
async def test_follow_repeats_a_reached_target_only_to_keep_the_robot_fed(hz: float) -> None:
    """A target the arm can follow exactly goes out once: repeating it moves nothing and
    would use up the joint state that the next fresh target could leave on at once. When
    targets come further apart than follow_keepalive_s, the last one is repeated, so the
    robot still gets a command at least that often."""
    s = settings()
    world = FakeWorld(s)
    teacher = Teacher(world)
    teacher.period, teacher.until = 1 / hz, 1.5
    res = await Actions(world, s).run(goal("follow"), teacher)
    assert not res.success and res.cause == "deadman: teach targets stale"
    streaming = [(t, q) for t, q in world.sent if t <= teacher.last_t]
    times = np.array([t for t, _ in streaming])
    repeats = sum(np.array_equal(a, b) for (_, a), (_, b) in zip(streaming[:-1], streaming[1:], strict=True))
    gaps = np.diff(times)
    print(f"{hz:g} Hz targets: {len(streaming)} commands for {teacher.count}, {repeats} "
          f"repeats, longest gap {gaps.max() * 1e3:.0f} ms")
    assert gaps.max() <= s.follow_keepalive_s + STATE_DT + 1e-9
    if 1 / hz < s.follow_keepalive_s:
        assert repeats == 0 and len(streaming) == teacher.count
    else:
        assert repeats >= teacher.count - 2  # one keep-alive between each two targets
    assert_every_command_safe(world, s)


async def test_follow_never_sends_a_nan_target() -> None:
    s = settings()
    world = FakeWorld(s)
    teacher = Teacher(world)
    teacher.nan_at = 1.0
    res = await Actions(world, s).run(goal("follow"), teacher)
    assert not res.success and res.cause.startswith("target refused: refused: non-finite")
    assert all(np.isfinite(q).all() for _, q in world.sent)
    # Held where the last good target put it.
    before = [q for t, q in world.sent if t < 1.0]
    np.testing.assert_array_equal(world.sent[-1][1], before[-1])


class BlockedWorld(FakeWorld):
    """The fake arm with S1 stopped at ``wall`` (the hand on the table); the wrist feels
    ``contact_stiffness`` N per rad that the command lies beyond it (the servo's push)."""

    wall = math.inf
    contact_stiffness = 0.0

    async def wait_state(self) -> None:
        await super().wait_state()
        self.qm[1] = min(self.qm[1], self.wall)
        if self.cmd is not None:
            self.force += self.contact_stiffness * max(0.0, self.cmd[1] - self.wall)


async def test_a_collision_holds_the_arm_where_it_is_not_at_the_command_inside_the_obstacle(
        ) -> None:
    """Following into the table: the collision net stops the goal, and the hold is the
    measured position, so the arm stops pushing (an ordinary hold would resend the last
    command, which lies inside the table, and keep pressing with the servo's error)."""
    s = settings()
    world = BlockedWorld(s)
    world.contact_stiffness = 400.0  # 40 N (the net) once the command is 0.1 rad in
    teacher = Teacher(world)
    teacher.q0 = teacher.q0 + np.array([0.0, 0.3, 0, 0, 0, 0, 0])
    world.wall = teacher.q0[1] - 0.25
    res = await Actions(world, s).run(goal("follow"), teacher)
    assert res.cause == "force limit" and res.detail["force_n"] >= s.collision_force_n
    assert world.sent[-1][1][1] == pytest.approx(world.wall)
    await world.wait_state()
    assert world.force < 1.0, f"still pressing with {world.force:.1f} N after the stop"
    # Up to the stop every command kept the limits; the hold itself steps the command back
    # onto the arm, which does not move it.
    stop = next(i for i, (_, q) in enumerate(world.sent) if q[1] == world.wall)
    assert stop > 10 and all(q[1] == world.wall for _, q in world.sent[stop:])
    world.sent = world.sent[:stop]
    assert_every_command_safe(world, s)


async def test_follow_catches_up_by_its_commands_when_contact_holds_the_arm_off() -> None:
    """A teacher whose pose reaches into the table: S1 stops 0.3 rad short of its target, so
    the arm never comes within follow_engage_rad; once the goal's own commands are on the
    target the follower counts as caught up and tracks at full speed, not at the catch-up
    fraction for the rest of the demonstration."""
    s = settings()
    world = BlockedWorld(s)
    teacher = Teacher(world)
    teacher.q0 = teacher.q0 + np.array([0.0, 0.5, 0, 0, 0, 0, 0])
    world.wall = teacher.q0[1] - 0.3
    teacher.until = 6.0
    res = await Actions(world, s).run(goal("follow"), teacher)
    assert res.cause == "deadman: teach targets stale"
    caught_up = res.detail["caught_up_s"]
    assert math.isfinite(caught_up) and caught_up < 3.0, res.detail
    assert world.qm[1] == pytest.approx(world.wall)  # still held off by the contact
    t_sent = np.array([t for t, _ in world.sent])
    q_sent = np.stack([q for _, q in world.sent])
    speed = np.abs(np.diff(q_sent, axis=0)) / np.maximum(np.diff(t_sent), 1e-9)[:, None]
    after = t_sent[1:] > caught_up + 0.05
    limit = MAX_SPEED * s.speed_scale
    assert (speed[after] / limit).max() > s.follow_catch_up_fraction * 1.05
    assert_every_command_safe(world, s)


async def test_follow_stops_the_gripper_at_the_table_and_moves_on_when_the_target_rises(
        ) -> None:
    """A teacher whose pose maps to a hand inside the table (a gesture made with no table in
    front): the commands stop the gripper at the keep-out above the table top, and follow
    again when the target comes back up."""
    s = settings(follow_table_clearance=0.02)
    world = FakeWorld(s)
    guard = s.table_guard()
    q_high = ik.solve_down("right", np.array([0.65, -0.4, s.table_z + 0.15]), math.pi).q
    q_low = ik.solve_down("right", np.array([0.65, -0.4, s.table_z - 0.05]), math.pi, q_high).q
    world.qm = q_high.copy()
    last: list[tuple[np.ndarray, float]] = []

    def mapped() -> tuple[np.ndarray, float] | None:
        t = world.now()
        if t > 4.5:
            return last[-1] if last else None  # then stale: the deadman ends the goal
        q = q_low if 1.0 <= t < 3.0 else q_high
        last.append((q, t))
        return q, t

    res = await Actions(world, s).run(goal("follow"), mapped)
    assert res.cause == "deadman: teach targets stale"
    margins = np.array([table_margin(kinematics.fk_all("right", q), guard) for _, q in world.sent])
    t_sent = np.array([t for t, _ in world.sent])
    assert margins.min() >= -1e-9, f"the gripper went {-1e3 * margins.min():.1f} mm into the keep-out"
    low = (t_sent > 2.0) & (t_sent < 3.0)
    assert margins[low].max() < 0.005, "the arm did not go down to the table while asked to"
    np.testing.assert_allclose(world.sent[-1][1], q_high, atol=1e-9)  # back up afterwards
    # Within 15 cm of the keep-out the arm goes at follow_near_table_fraction of the limit.
    q_sent = np.stack([q for _, q in world.sent])
    speed = np.abs(np.diff(q_sent, axis=0)) / np.maximum(np.diff(t_sent), 1e-9)[:, None]
    near = margins[:-1] < 0.15
    assert near.sum() > 20
    limit = MAX_SPEED * s.speed_scale * s.follow_near_table_fraction
    assert (speed[near] <= limit * (1 + 1e-6)).all()
    assert_every_command_safe(world, s)


async def test_follow_closes_a_large_gap_slowly_then_tracks_at_full_speed() -> None:
    """A teacher far from the arm (a restarted executor, a teacher standing elsewhere): the
    arm catches up at follow_catch_up_fraction of the speed limit, then tracks as usual."""
    s = settings()
    world = FakeWorld(s)
    teacher = Teacher(world)
    teacher.q0 = teacher.q0 + np.array([0.6, 0, 0, -0.4, 0, 0, 0])  # 0.6 rad away
    teacher.until = 6.0
    res = await Actions(world, s).run(goal("follow"), teacher)
    assert not res.success and res.cause == "deadman: teach targets stale"
    caught_up = res.detail["caught_up_s"]
    t_sent = np.array([t for t, _ in world.sent])
    q_sent = np.stack([q for _, q in world.sent])
    speed = np.abs(np.diff(q_sent, axis=0)) / np.maximum(np.diff(t_sent), 1e-9)[:, None]
    limit = MAX_SPEED * s.speed_scale
    before = t_sent[1:] < caught_up - 0.05
    after = t_sent[1:] > caught_up + 0.05
    print(f"caught up after {caught_up:.2f} s; peak speed before "
          f"{(speed[before] / limit).max():.2f}, after {(speed[after] / limit).max():.2f} "
          "of the limit")
    # 0.6 rad at a quarter of 1 rad/s takes over 2 s; the sine moves the goal meanwhile.
    assert 1.5 < caught_up < 5.0
    assert (speed[before] <= limit * s.follow_catch_up_fraction * (1 + 1e-6)).all()
    assert (speed[after] / limit).max() <= 1 + 1e-6
    # A target the rate limit cut short is repeated at the command rate (it moves the arm
    # on), not only when a fresh one comes.
    assert np.diff(t_sent)[before].max() <= 1 / s.command_rate_hz + 1e-9
    # Tracking afterwards: the last command is the last target.
    expected = teacher.q0 + np.array([0.3, 0, 0, 0.2, 0, 0, 0]) * math.sin(teacher.last_t)
    assert np.abs(q_sent[-1] - expected).max() < 1e-9
    assert_every_command_safe(world, s)


async def test_follow_asked_for_before_the_robot_publishes_waits_for_it() -> None:
    """The sequencer asks for follow as soon as the executor is up, maybe before the robot
    bridge publishes: follow waits for joint states instead of faulting, then follows."""
    s = settings()
    world = FakeWorld(s)
    world.alive = False
    teacher = Teacher(world)
    teacher.until = 1.0
    task = asyncio.ensure_future(Actions(world, s).run(goal("follow"), teacher))
    for _ in range(50):
        await asyncio.sleep(0)
    assert not task.done() and world.sent == []
    world.alive = True
    res = await task
    assert not res.success and res.cause == "deadman: teach targets stale"
    assert res.detail["commands"] > 10  # it followed once the states came


class HookedWorld(FakeWorld):
    """The fake with its joint states pushed, as the node takes them: :meth:`feed` advances
    it one state per loop turn and runs the state hook as each is taken; ``wait_state``
    only waits for the next one."""

    def __init__(self, settings: ActionSettings) -> None:
        super().__init__(settings)
        self.in_hook = False
        self.sent_in_hook = 0
        self.fed = asyncio.Event()

    async def push_state(self) -> None:
        await FakeWorld.wait_state(self)  # one state of the fake's world
        self.in_hook = True
        try:
            self.took_state()
        finally:
            self.in_hook = False
        self.fed.set()

    async def feed(self, until: Callable[[], bool]) -> None:
        while not until():
            await self.push_state()

    async def wait_state(self) -> None:
        self.fed.clear()
        try:
            async with asyncio.timeout(self.settings.state_timeout_s):
                await self.fed.wait()
        except TimeoutError:
            raise self.states_lost() from None

    def write_joints(self, q: np.ndarray) -> None:
        super().write_joints(q)
        self.sent_in_hook += self.in_hook


async def run_hooked(world: HookedWorld, *args) -> ActionResult:
    task = asyncio.ensure_future(Actions(world, world.settings).run(*args))
    await world.feed(task.done)
    return await task


@pytest.mark.parametrize("end", ["stale", "nan"])
async def test_follow_from_the_state_hook_sends_what_the_coroutine_would(end: str) -> None:
    """Stepped from the robot's state hook or from the follow coroutine, follow sends the same
    commands at the same times and ends the same way; with the hook, every command before
    run()'s final hold goes out from the hook."""
    runs = []
    for world_type in (FakeWorld, HookedWorld):
        s = settings()
        world = world_type(s)
        teacher = Teacher(world)
        if end == "stale":
            teacher.until = 1.5
        else:
            teacher.nan_at = 1.0
        if isinstance(world, HookedWorld):
            res = await run_hooked(world, goal("follow"), teacher)
        else:
            res = await Actions(world, s).run(goal("follow"), teacher)
        assert world.state_hook is None  # removed when follow ends
        runs.append((res, world))
    (res0, plain), (res1, hooked) = runs

    def outcome(res: ActionResult) -> tuple[str, dict[str, float]]:
        return res.cause, {k: v for k, v in res.detail.items() if k not in ("wall_s", "duration_s")}

    assert not res1.success and outcome(res0) == outcome(res1)
    assert len(plain.sent) == len(hooked.sent) > 20
    for (t0, q0), (t1, q1) in zip(plain.sent[:-1], hooked.sent[:-1], strict=True):
        assert t0 == t1
        np.testing.assert_array_equal(q0, q1)
    np.testing.assert_array_equal(plain.sent[-1][1], hooked.sent[-1][1])  # the same hold
    assert hooked.sent_in_hook == len(hooked.sent) - 1


async def test_follow_from_the_state_hook_faults_when_states_stop() -> None:
    """With the hook stepping, the follow coroutine sleeps; joint states that stop once
    following are still a fault after state_timeout_s (wall), and the arm holds."""
    s = settings(state_timeout_s=0.2)
    world = HookedWorld(s)
    teacher = Teacher(world)
    task = asyncio.ensure_future(Actions(world, s).run(goal("follow"), teacher))
    await world.feed(lambda: world.now() >= 1.0 or task.done())
    t_stop = time.monotonic()
    res = await task
    waited = time.monotonic() - t_stop
    assert not res.success and res.cause == "fault: joint states lost (none for 0.2 s)"
    # speed-independent: not before state_timeout_s (a slow machine only adds); its cause says
    # which timeout tripped
    assert waited > 0.15
    assert world.sent_in_hook > 20 and world.sent_in_hook == len(world.sent) - 1


async def test_follow_sends_a_new_target_at_once_if_the_latest_state_carried_no_command() -> None:
    """Targets arriving between joint states (30 Hz against 100 Hz) go out as they arrive
    when the latest state carried no command, else on the next state, and unchanged (small
    steps: no limit applies). Reached targets are repeated at every tick here
    (follow_keepalive_s 0), so that many states carry a command."""
    s = settings(follow_keepalive_s=0.0)
    world = HookedWorld(s)
    q0 = world.joints()
    latest: list[tuple[np.ndarray, float] | None] = [None]
    actions = Actions(world, s)
    task = asyncio.ensure_future(actions.run(goal("follow"), lambda: latest[0]))
    outcomes = {True: 0, False: 0}  # the state carried a command -> count
    for i in range(150):
        await world.push_state()
        used = bool(world.sent) and world.sent[-1][0] == world.now()
        # About 30 Hz, plus some right after a state that carried a (tick) command.
        if i < 10 or not (i % 3 == 0 or (used and i % 2 == 0)):
            continue
        q = q0 + 0.002 * (i // 3) * np.array([1.0, 0, 0, 1.0, 0, 0, 0])
        latest[0] = (q, world.now())
        n = len(world.sent)
        actions.target_arrived()
        if used:
            assert len(world.sent) == n, f"state {i}: a second command on one state"
            await world.push_state()  # it goes out with the next one
            assert len(world.sent) == n + 1
        else:
            assert len(world.sent) == n + 1, f"state {i}: the target waited for a state"
            assert world.sent[-1][0] == world.now()  # on the latest state's time
        np.testing.assert_allclose(world.sent[-1][1], q, atol=1e-12)
        outcomes[used] += 1
    print(f"targets sent at once {outcomes[False]}, with the next state {outcomes[True]}")
    assert outcomes[True] >= 5 and outcomes[False] >= 5, outcomes
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert actions._follower is None and world.state_hook is None


async def test_follow_waits_for_the_first_target_then_times_out() -> None:
    s = settings()
    world = FakeWorld(s)
    res = await Actions(world, s).run(goal("follow", timeout_s=0.4), lambda: None)
    assert not res.success and res.cause == "timeout"


def test_settings_are_validated() -> None:
    for bad in ({"arm": "middle"}, {"command_rate_hz": 5.0}, {"speed_scale": 0.0},
                {"insert": {"speed": 1.0}},
                {"grasp_min_opening": 0.08}, {"deadman_s": -1.0},
                {"home": [0.0] * 6}, {"press_axis_sign": 0.5}, {"line_speed": math.nan},
                {"follow_keepalive_s": 0.1}, {"follow_keepalive_s": -0.01}):
        with pytest.raises(ValueError):
            ActionSettings(**bad)
    # The world model's settings, each error naming the field.
    for bad, field in (({"plan_margin": -0.01}, "plan_margin"),
                       ({"plan_contact_zone": math.nan}, "plan_contact_zone"),
                       ({"plan_contact_depth": -1.0}, "plan_contact_depth"),
                       ({"over_top_clearance": 0.005}, "over_top_clearance"),
                       ({"obstacle_sizes": {"wall": [0.1, 0.1]}}, "obstacle_sizes"),
                       ({"obstacle_sizes": {"wall": [0.1, 0.0, 0.1]}}, "obstacle_sizes"),
                       ({"block_width": 0.0}, "block_width")):
        with pytest.raises(ValueError, match=field):
            ActionSettings(**bad)
    lim = ActionSettings(speed_scale=0.4).safety_limits()
    assert lim.deadman_timeout == 0.2 and lim.speed_scale == 0.4
    for bad in ({"abort_force_n": 10.0}, {"contact_force_n": 14.0}, {"slow_speed": 0.01},
                {"max_step": 0.03}, {"seat_samples": 0}, {"search_attempts": -1},
                {"timeout_s": math.inf}):
        with pytest.raises(ValueError):
            PressSettings(**bad)
    from services.executor.node import ExecutorConfig

    for bad in ({"target_clock": "sundial"}, {"wall_timeout_factor": 0.5},
                {"health_period_s": 0.0}):
        with pytest.raises(ValueError):
            ExecutorConfig(**bad)
    c = ExecutorConfig()
    assert (c.approach_height, c.insert.seat_force_n, c.insert.abort_force_n, c.deadman_s) == \
        (0.38, 14, 25, 0.2)


async def test_the_press_runs_with_the_insert_core_defaults(monkeypatch) -> None:
    """One definition of every insert parameter: the press the executor runs is configured
    by exactly the pure core's defaults (PressSettings()), nothing rewritten on the way."""
    from services.executor import press
    from services.executor.node import ExecutorConfig

    assert ExecutorConfig().insert == ActionSettings().insert == PressSettings()
    started: list[press.PressSettings] = []
    updates: list[press.GuardedInsert] = []
    start, update = press.GuardedInsert.start, press.GuardedInsert.update

    def spy_start(*args, **kw):
        gi = start(*args, **kw)
        started.append(gi.config)
        return gi

    def spy_update(self, *args):
        updates.append(self)
        return update(self, *args)

    monkeypatch.setattr(press.GuardedInsert, "start", spy_start)
    monkeypatch.setattr(press.GuardedInsert, "update", spy_update)
    s = ExecutorConfig()
    world = FakeWorld(s)
    results = await run_sequence(world, Actions(world, s), PICK_AND_PLACE[:8])
    assert results["insert"].success, results["insert"].cause
    assert started == [PressSettings()]
    assert updates and all(gi.config is s.insert for gi in updates)
    # What the defaults are (thesis F_0 and the press speeds the demo seats with).
    d = PressSettings()
    assert (d.seat_force_n, d.abort_force_n, d.speed, d.slow_speed, d.max_step, d.max_lead,
            d.max_travel, d.timeout_s) == (14.0, 25.0, 0.005, 0.0025, 0.0002, 0.003, 0.02, 15.0)


def test_the_insert_section_is_set_from_toml_and_dotted_flags() -> None:
    """``[executor.insert]`` and ``--insert.NAME`` set the press; unknown or bad ones are
    errors naming the field; ``lfd run executor --help`` lists every press field."""
    import argparse

    from services.executor.node import ExecutorConfig
    from services.runtime import config as cfg

    c = cfg.build(ExecutorConfig, {"insert": {"seat_force_n": 12.0}},
                  {"insert.search_attempts": "2"})
    assert (c.insert.seat_force_n, c.insert.search_attempts) == (12.0, 2)
    assert c.insert.abort_force_n == PressSettings().abort_force_n
    with pytest.raises(cfg.ConfigError, match="seat_forse_n"):
        cfg.build(ExecutorConfig, {}, {"insert.seat_forse_n": "12"})
    with pytest.raises(cfg.ConfigError, match="abort_force_n"):
        cfg.build(ExecutorConfig, {"insert": {"seat_force_n": 30.0}})
    parser = argparse.ArgumentParser()
    cfg.add_config_flags(parser, ExecutorConfig)
    text = parser.format_help()
    for name in PressSettings.__dataclass_fields__:
        assert f"--insert.{name.replace('_', '-')}" in text
    assert "means seated (thesis F_0) [default: 14.0]" in " ".join(text.split())


# --------------------------------------------------------------------------- with physics


class SimIO(RobotIO):
    """The actions on the MuJoCo simulator in-process: every state is 10 ms of physics."""

    def __init__(self, settings: ActionSettings, sim) -> None:
        super().__init__(settings)
        self.sim = sim
        self.peak = 0.0

    def now(self) -> float:
        return self.sim.time

    def joints(self) -> np.ndarray:
        return self.sim.arm_positions(self.arm)

    def endpoint(self) -> EndpointState:
        w = self.sim.wrist_wrench(self.arm, "base")
        gap = 0.008 + 2 * self.sim.gripper_opening(self.arm)  # the wire's pad gap
        return EndpointState(arm=self.arm, position=[0.0] * 3, orientation=[1.0, 0, 0, 0],
                             force=w.force.tolist(), torque=w.torque.tolist(),
                             gripper_opening=gap)

    def detections(self):
        objs = {}
        for name, pose in self.sim.object_poses().items():
            if name in (A, B):
                w, x, y, z = pose.quaternion
                yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
                objs[name] = ObjectDetection(label=name, position=pose.position.tolist(), yaw=yaw)
        return self.sim.time, objs

    def trajectory(self):
        return None

    async def wait_state(self) -> None:
        await asyncio.sleep(0)
        self.sim.step(10)
        self.peak = max(self.peak, float(self.sim.wrist_wrench(self.arm, "base").force[2]))

    def write_joints(self, q: np.ndarray) -> None:
        self.sim.set_joint_targets(self.arm, q)

    def write_gripper(self, command: str, force: float, opening: float = 0.0) -> None:
        # The wire's opening is the pad gap: 8 mm + twice the per-finger travel.
        self.sim.set_gripper(self.arm, max(opening - 0.008, 0.0) / 2 if command == "position"
                             else command)


@pytest.mark.parametrize("seed", [0, 3])
async def test_actions_seat_a_on_b_in_the_mujoco_simulator(seed: int) -> None:
    from sim_bridge.sim import Simulator

    s = settings()
    with Simulator("assembly", seed=seed) as sim:
        io = SimIO(s, sim)
        actions = Actions(io, s)
        results = await run_sequence(io, actions, PICK_AND_PLACE[:11])
        failed = {k: (r.cause, r.detail) for k, r in results.items() if not r.success}
        assert not failed
        p = sim.object_poses()
        dz = p[A].position[2] - p[B].position[2]
        print(f"seed {seed}: A over B {dz * 1e3:.2f} mm, peak {io.peak:.1f} N, "
              f"insert {results['insert'].detail}")
        assert dz == pytest.approx(SEATED_DZ, abs=0.002)
        assert io.peak <= s.insert.seat_force_n + 5
        assert sim.warnings() == {}
