"""The executor node over real Zenoh, against a fake robot node.

The fake robot integrates joint commands (each joint moves towards the last command at
Baxter's speed limit), publishes joint states and the wrist endpoint at 100 Hz stamped with
the wall clock, and can be frozen to simulate a robot whose states stop arriving."""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from protocol import codec
from protocol.arrays import NDArray
from protocol.baxter import MAX_SPEED, arm_joint_names
from protocol.messages import (
    EndpointState,
    ExecutorGoal,
    Header,
    JointCommand,
    JointState,
    MappedJoints,
    ObjectDetection,
    ObjectDetections,
    Trajectory,
)
from services.executor import ik
from services.executor.node import ExecutorConfig, ExecutorNode
from services.runtime import Node
from tests.helpers import running, until

ARM = "right"
NAMES = list(arm_joint_names("right")) + list(arm_joint_names("left"))
TABLE_Z = ExecutorConfig().block_on_table_z


class FakeRobot(Node):
    """Joint states and endpoint at 100 Hz; commands move the joints at Baxter's speed."""

    kind = "fake_robot"
    inputs = ("cmd_joints", "cmd_gripper")
    outputs = ("joint_states", "endpoint")

    async def setup(self) -> None:
        self.q = np.concatenate([ik.neutral_down("right"), ik.neutral_down("left")])
        self.goal = self.q[:7].copy()
        self.frozen = False
        self.commands: list[tuple[float, np.ndarray]] = []  # (wall s, positions)
        self.gripper: list[str] = []
        self.js = self.publisher(self.keys.joint_states)
        self.ep = self.publisher(self.keys.endpoint(ARM))
        self.subscribe(self.keys.cmd_joints(ARM), self.on_cmd, delivery="fifo")
        self.subscribe(self.keys.cmd_gripper(ARM), lambda k, m: self.gripper.append(m.command),
                       delivery="fifo")

    def on_cmd(self, key: str, msg: JointCommand) -> None:
        q = msg.positions.numpy().astype(float)
        self.commands.append((time.monotonic(), q))
        self.goal = q

    async def main(self) -> None:
        dt = 0.01
        while True:
            await asyncio.sleep(dt)
            if self.frozen:
                continue
            step = np.clip(self.goal - self.q[:7], -MAX_SPEED * dt, MAX_SPEED * dt)
            self.q[:7] += step
            n = len(NAMES)
            self.js.put(JointState(names=NAMES, position=NDArray.of(self.q),
                                   velocity=NDArray.of(np.zeros(n)),
                                   effort=NDArray.of(np.zeros(n))))
            self.ep.put(EndpointState(arm=ARM, position=[0.6, -0.4, 0.1],
                                      orientation=[0.0, 1.0, 0.0, 0.0], gripper_opening=0.088))


class Probe(Node):
    """Plays sequencer, mapper and perception; records results and faults."""

    kind = "probe"
    inputs = ("executor_result", "fault")
    outputs = ("executor_goal", "mapped", "objects", "trajectory")

    async def setup(self) -> None:
        self.goals = self.publisher(self.keys.executor_goal)
        self.mapped = self.publisher(self.keys.mapped(ARM))
        self.objects = self.publisher(self.keys.objects)
        self.trajectory = self.publisher(self.keys.trajectory)
        self.results = self.subscribe(self.keys.executor_result, delivery="fifo")
        self.faults = self.subscribe(self.keys.fault("executor"), delivery="fifo")

    def goal(self, action: str, goal_id: str | None = None, timeout_s: float = 30.0,
             **params: float) -> None:
        self.goals.put(ExecutorGoal(goal_id=goal_id or action, action=action, arm=ARM,
                                    params=params, timeout_s=timeout_s))

    async def result(self, timeout: float = 10.0):
        _, res = await asyncio.wait_for(self.results.get(), timeout)
        return res

    def target(self, q: np.ndarray, stamp_ns: int = 0) -> None:
        self.mapped.put(MappedJoints(header=Header(stamp_ns=stamp_ns), arm=ARM,
                                     names=list(arm_joint_names(ARM)), positions=NDArray.of(q)))


def nodes(bus):
    return ExecutorNode(ExecutorConfig(), bus), FakeRobot(bus=bus), Probe(bus=bus)


async def taken(executor: ExecutorNode) -> None:
    """Until the executor runs the goal just sent (a loaded machine delays it)."""
    assert await until(lambda: executor._goal is not None, 10), "the goal never came"


def landed(executor: ExecutorNode, robot: FakeRobot) -> bool:
    """Every joint command the executor sent has reached the robot."""
    sent = executor.counters.msgs_out.get(executor.keys.cmd_joints(ARM), 0)
    return sent > 0 and len(robot.commands) == sent


async def test_follow_tracks_targets_and_holds_within_the_deadman(bus) -> None:
    executor, robot, probe = nodes(bus)
    async with running(executor, robot, probe):
        q0 = ik.neutral_down(ARM)
        probe.goal("follow", timeout_s=5.0)
        await taken(executor)
        amp = np.array([0.25, 0.15, 0.0, 0.2, 0.0, 0.0, 0.3])
        t_start = time.monotonic()
        sent: list[tuple[float, np.ndarray]] = []
        while (t := time.monotonic() - t_start) < 1.5:  # 30 Hz like the Kinect chain
            q = q0 + amp * math.sin(2.0 * t)
            probe.target(q)
            sent.append((time.monotonic(), q))
            await asyncio.sleep(1 / 30)
        t_last = sent[-1][0]
        res = await probe.result(3.0)
        t_result = time.monotonic()
        _, fault = await asyncio.wait_for(probe.faults.get(), 1.0)
        await asyncio.sleep(0.3)  # waits on purpose: a command after the result would come
    assert res.action == "follow" and not res.success
    assert res.cause == "deadman: teach targets stale"
    assert fault.code == "deadman"
    cmds = robot.commands
    times = np.array([t for t, _ in cmds])
    qs = np.stack([q for _, q in cmds])
    # Tracking: in the last half second of following, commands are the targets of a few
    # tens of ms before (the targets move at most 0.6 rad/s; safety allows 1 rad/s).
    late = (times > t_last - 0.5) & (times <= t_last)
    target_q = np.stack([q for _, q in sent])
    target_t = np.array([t for t, _ in sent])
    errs = [np.abs(q - target_q[max(np.searchsorted(target_t, t) - 1, 0)]).max()
            for t, q in zip(times[late], qs[late], strict=True)]
    assert max(errs) < 0.05, f"tracking error {max(errs):.3f} rad"
    # Hold: once the last target is in, nothing new is commanded (the last target is resent).
    after = qs[times > t_last + 0.1]
    moving = [t for t, q, q_prev in zip(times[1:], qs[1:], qs[:-1], strict=True)
              if t > t_last and np.abs(q - q_prev).max() > 1e-9]
    settle_ms = ((moving[-1] if moving else t_last) - t_last) * 1e3
    deadman_ms = (t_result - t_last) * 1e3
    print(f"\nfollow: {len(cmds)} commands, tracking error <= {max(errs):.4f} rad; after the "
          f"last target the commands stopped changing within {settle_ms:.0f} ms; deadman hold "
          f"declared (result received) {deadman_ms:.0f} ms after it")
    assert np.abs(qs[-1] - target_q[-1]).max() < 1e-9
    assert np.abs(after - target_q[-1]).max() < 1e-9
    # In order, whatever the machine's speed (how soon is bench/teach_latency.py's figure):
    # the commands stopped changing before the hold, which came after the deadman's age.
    assert (moving[-1] if moving else t_last) < t_result
    # speed-independent: the deadman cannot trip before its age (a slow machine only adds)
    assert deadman_ms >= ExecutorConfig().deadman_s * 1e3
    assert res.detail["age_s"] > ExecutorConfig().deadman_s
    # Nothing more was sent after the deadman result (the hold may still be in flight).
    assert (times > t_result + 0.1).sum() == 0


async def test_nan_stale_and_unmappable_targets_never_reach_cmd(bus) -> None:
    executor, robot, probe = nodes(bus)
    async with running(executor, robot, probe):
        q0 = ik.neutral_down(ARM)
        far = q0 + 0.5
        probe.goal("follow", timeout_s=1.0)
        await taken(executor)
        for _ in range(10):
            # NaN with ok=True: the struct refuses it on construction, so craft the bytes.
            bad = MappedJoints(arm=ARM, names=list(arm_joint_names(ARM)),
                               positions=NDArray.of(np.zeros(7)))
            bad.positions = NDArray.of(np.full(7, np.nan))
            bad.header = Header(stamp_ns=time.time_ns())
            probe.session.put(probe.keys.mapped(ARM), codec.encode(bad))
            # Stale: stamped half a second ago.
            probe.target(far, stamp_ns=time.time_ns() - 500_000_000)
            # "Cannot map this frame": ok=False, no angles, only the reason.
            probe.mapped.put(MappedJoints(arm=ARM, names=[], positions=NDArray.of(np.empty(0)),
                                          ok=False, reason="test"))
            await asyncio.sleep(0.05)
        res = await probe.result(3.0)
        key = probe.keys.mapped(ARM)
        assert executor.counters.decode_errors.get(key, 0) >= 10
    assert res.action == "follow" and res.cause == "timeout"  # no usable target ever came
    qs = [q for _, q in robot.commands]
    assert qs, "the executor held the arm (resent its position)"
    assert all(np.isfinite(q).all() and np.abs(q - q0).max() < 1e-6 for q in qs)


async def test_targets_stamped_on_another_clock_are_timed_by_arrival(bus) -> None:
    executor, robot, probe = nodes(bus)
    async with running(executor, robot, probe):
        q = ik.neutral_down(ARM) + np.array([0.1, 0, 0, 0, 0, 0, 0])
        probe.goal("follow", timeout_s=2.0)
        await taken(executor)
        for _ in range(20):  # a replay stamped an hour off the robot's clock
            probe.target(q, stamp_ns=time.time_ns() + 3600 * 10**9)
            await asyncio.sleep(1 / 30)
        res = await probe.result(2.0)
    assert res.cause == "deadman: teach targets stale"  # followed, then held when they stopped
    assert np.abs(robot.commands[-1][1] - q).max() < 1e-9


async def test_goal_result_round_trip_preemption_and_stop(bus) -> None:
    executor, robot, probe = nodes(bus)
    async with running(executor, robot, probe):
        # locate: the detections come from "perception".
        probe.objects.put(ObjectDetections(camera="head_camera", objects=[
            ObjectDetection(label="block_a", position=[0.66, -0.2, TABLE_Z], yaw=0.1),
            ObjectDetection(label="block_b", position=[0.64, -0.4, TABLE_Z], yaw=-0.1)]))
        assert await until(lambda: executor.robot.objects is not None, 10)
        probe.goal("locate", "g1")
        res = await probe.result()
        assert (res.goal_id, res.action, res.success) == ("g1", "locate", True)
        assert res.detail["a_x"] == pytest.approx(0.66) and res.detail["b_y"] == pytest.approx(-0.4)
        # approach, preempted by stop: both answered, the arm holds.
        probe.goal("approach", "g2")
        assert await until(lambda: robot.gripper == ["open"], 10)  # approach under way
        probe.goal("stop", "g3")
        first, second = await probe.result(), await probe.result()
        assert (first.goal_id, first.success, first.cause) == ("g2", False, "preempted by stop")
        assert (second.goal_id, second.success) == ("g3", True)
        # Commands sent before the stop travel on another key: they may land after the results.
        assert await until(lambda: landed(executor, robot), 10)
        t_stop = time.monotonic()
        assert robot.gripper == ["open"]  # approach opens the gripper first
        q_stop = robot.q[:7].copy()
        await asyncio.sleep(0.3)  # waits on purpose: the arm must stand through it
        # Nothing but the hold (the last command, resent) after the stop; the arm stands.
        held = [q for t, q in robot.commands if t > t_stop]
        assert all(np.array_equal(q, robot.commands[-1][1]) for q in held), "moved after stop"
        assert np.abs(robot.q[:7] - q_stop).max() < 0.02
        # A goal for the other arm is not this executor's business.
        probe.goals.put(ExecutorGoal(goal_id="g4", action="home", arm="left"))
        # A goal that cannot finish in time.
        probe.goal("home", "g5", timeout_s=0.3)
        res = await probe.result()
        assert (res.goal_id, res.success, res.cause) == ("g5", False, "timeout")
        # A learned trajectory is kept for transport.
        probe.trajectory.put(Trajectory(skill="assembly", arm=ARM, joint_names=list(NAMES[:7]),
                                        times=NDArray.of(np.linspace(0, 1, 5)),
                                        means=NDArray.of(np.zeros((5, 7)))))
        # A short hold reports success.
        probe.goal("hold", "g6", duration_s=0.2)
        res = await probe.result()
        assert (res.goal_id, res.success) == ("g6", True)
        assert (res.path, res.path_reason) == ("", "")  # only transport has two ways to go
        assert executor.robot.traj is not None and executor.robot.traj.skill == "assembly"
        assert executor.counters.decode_errors == {}


async def test_obstacles_perception_sees_are_kept_clear_of(bus) -> None:
    """Every obstacle in the detections (two share a label) reaches the world model, and a
    move into one is refused with what it would hit, before the arm moves."""
    config = ExecutorConfig(obstacle_sizes={"obstacle": [0.16, 0.03, 0.14],
                                            "pillar": [0.1, 0.1, 0.8]})
    executor, robot, probe = ExecutorNode(config, bus), FakeRobot(bus=bus), Probe(bus=bus)
    async with running(executor, robot, probe):
        probe.objects.put(ObjectDetections(camera="head_camera", objects=[
            ObjectDetection(label="block_a", position=[0.66, -0.2, TABLE_Z], yaw=0.1),
            ObjectDetection(label="block_b", position=[0.64, -0.4, TABLE_Z], yaw=-0.1),
            ObjectDetection(label="obstacle", position=[0.9, 0.2, TABLE_Z], yaw=0.3),
            ObjectDetection(label="obstacle", position=[0.9, -0.5, TABLE_Z], yaw=0.0),
            # Standing over A, taller than the approach height.
            ObjectDetection(label="pillar", position=[0.66, -0.2, TABLE_Z], yaw=0.0)]))
        assert await until(lambda: executor.robot.obstacle_objects is not None, 10)
        probe.goal("locate", "g1")
        res = await probe.result()
        assert res.success, res.cause
        names = executor.actions.plan_world().names()
        assert names.count("obstacle") == 2 and "pillar" in names and "block_a" in names
        before = len(robot.commands)
        q_before = robot.q[:7].copy()
        probe.goal("approach", "g2")
        res = await probe.result()
        assert not res.success
        assert res.cause.startswith("path refused: approach: ") and "inside pillar" in res.cause
        assert res.detail["min_clearance_mm"] < 0
        assert await until(lambda: landed(executor, robot), 10)
        # Holds only: nothing of the approach was sent.
        assert all(np.abs(q - q_before).max() < 1e-3 for _, q in robot.commands[before:])


async def test_joint_states_stopping_mid_motion_faults_and_holds(bus) -> None:
    executor, robot, probe = nodes(bus)
    async with running(executor, robot, probe):
        probe.goal("home", "g1")  # neutral down already: a minimal move
        assert (await probe.result()).success
        # Away from home, then back with the states frozen half-way.
        robot.q[0] += 0.6
        robot.goal = robot.q[:7].copy()
        probe.goal("home", "g2")
        away = robot.q[0]
        assert await until(lambda: robot.q[0] < away - 0.1, 10)  # on its way home
        robot.frozen = True
        t_freeze = time.monotonic()
        res = await probe.result(3.0)
        t_res = time.monotonic()
        _, fault = await asyncio.wait_for(probe.faults.get(), 1.0)
        # The hold written at the fault precedes the result on another key and another
        # subscriber: the result can be here first, so let the hold land before counting.
        assert await until(lambda: landed(executor, robot), 10)
        n = len(robot.commands)
        robot.frozen = False  # states come back: the arm must not move by itself
        await asyncio.sleep(0.5)  # waits on purpose: a command meanwhile would move it
    assert not res.success and res.cause.startswith("fault: joint states lost")
    assert fault.code == "fault"
    print(f"\njoint states lost: fault {1e3 * (t_res - t_freeze):.0f} ms after the freeze")
    assert len(robot.commands) == n
