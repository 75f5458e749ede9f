"""Executor node: the only writer of cmd/{arm}/joints and cmd/{arm}/gripper.

Goals arrive on ``executor/goal`` and run one at a time as a task the node owns (a new goal,
``stop`` or ``hold`` preempts the running one, which is answered "preempted"); every goal is
answered on ``executor/result``. The actions themselves live in ``goals.py`` and the
modules it brings together (``actions.py`` the shared part, ``follow.py``, ``pick.py``,
``place.py``, ``insert.py``; settings in ``settings.py``); this file
only keeps the latest robot state and turns commands into messages. Every joint command
passes ``safety.make_safe_command`` inside :class:`actions.RobotIO`.

Time is robot time: the stamp of the latest joint state (the sim clock in simulation), so a
simulation running faster than real time is commanded at the same rate per simulated
second and timeouts count simulated seconds. Only the joint-state watchdog is wall time
(a stopped clock must still stop the arm).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass

import numpy as np

from protocol.arrays import NDArray
from protocol.baxter import joint_columns
from protocol.messages import (
    EndpointState,
    ExecutorGoal,
    ExecutorResult,
    Fault,
    GripperCommand,
    Header,
    JointCommand,
    JointState,
    MappedJoints,
    ObjectDetection,
    ObjectDetections,
    SkillReproduction,
    Trajectory,
)
from services.executor.actions import ActionResult, RobotFault, RobotIO
from services.executor.goals import Actions
from services.executor.settings import ActionSettings
from services.runtime import Node, NodeConfig
from services.runtime.clock import stamp_order


@dataclass
class ExecutorConfig(NodeConfig, ActionSettings):
    """Node fields plus every action setting (services/executor/settings.py ActionSettings;
    the press's own section ``insert``: services/executor/press.py PressSettings)."""

    wall_timeout_factor: float = 3.0  # backstop: a goal also ends after this x timeout_s of wall time
    target_clock: str = "auto"  # teach target age from: stamp, arrival, or auto (stamp if on the robot's clock)
    clock_mismatch_s: float = 5.0  # auto: a target stamp further than this from robot time is on another clock

    def __post_init__(self) -> None:
        NodeConfig.__post_init__(self)
        ActionSettings.__post_init__(self)
        if not self.wall_timeout_factor >= 1.0:
            raise ValueError("wall_timeout_factor must be >= 1")
        if self.target_clock not in ("auto", "stamp", "arrival"):
            raise ValueError("target_clock must be auto, stamp or arrival")
        if not self.clock_mismatch_s > self.deadman_s:
            raise ValueError("clock_mismatch_s must exceed deadman_s")


class BusRobot(RobotIO):
    """The arm as seen over Zenoh: the node's handlers fill the latest state in."""

    def __init__(self, node: ExecutorNode, settings: ActionSettings) -> None:
        super().__init__(settings)
        self.node = node
        self._q: np.ndarray | None = None
        self._stamp = 0.0  # s, robot time of the latest joint state
        self._stamp_ns: int | None = None  # the same, as stamped (None before the first)
        self._count = 0  # joint states received
        self._consumed = 0  # joint states seen by wait_state
        self._arrived = asyncio.Event()
        self._index: tuple[list[str], np.ndarray | None] = ([], None)
        self.ep: EndpointState | None = None
        self.objects: tuple[float, dict[str, ObjectDetection]] | None = None
        # Every obstacle in the latest detections (several may share a label), for the
        # world model every plan is checked against (world.py).
        self.obstacle_objects: tuple[float, list[ObjectDetection]] | None = None
        self.traj: Trajectory | None = None
        self._wall = time.monotonic()
        self.max_state_gap_s = 0.0  # longest wall-clock gap between joint states (diagnostics)

    # ---- fed by the node
    def on_joint_state(self, msg: JointState) -> bool:
        """Take the arm's seven joints; False if the message does not carry them."""
        if msg.names != self._index[0]:
            self._index = (list(msg.names), joint_columns(msg.names, self.joint_names))
        idx = self._index[1]
        if idx is None:
            return False
        stamp_ns = msg.header.stamp_ns
        if stamp_order(self._stamp_ns, stamp_ns) == "stale":
            return True  # a duplicate or out of order: keep the newer one
        # (a stamp far back is a new robot clock, a restarted simulator: taken)
        self._stamp_ns = stamp_ns
        stamp = stamp_ns * 1e-9
        self._q = msg.position.numpy()[idx].astype(float)
        self._stamp = stamp
        self._count += 1
        self.took_state()  # follow mode commands now, before the loop wakes
        self._arrived.set()
        now = time.monotonic()
        self.max_state_gap_s = max(self.max_state_gap_s, now - self._wall)
        self._wall = now
        return True

    @property
    def has_state(self) -> bool:
        return self._count > 0

    # ---- RobotIO
    def now(self) -> float:
        return self._stamp

    def joints(self) -> np.ndarray | None:
        return self._q

    def endpoint(self) -> EndpointState | None:
        return self.ep

    def detections(self) -> tuple[float, dict[str, ObjectDetection]] | None:
        return self.objects

    def obstacles(self) -> tuple[float, list[ObjectDetection]] | None:
        return self.obstacle_objects

    def trajectory(self) -> Trajectory | None:
        return self.traj

    async def reproduce_skill(self, skill: str, parameters: str,
                              timeout_s: float) -> SkillReproduction | None:
        replies = await self.node.query(f"{self.node.keys.reproduce(skill)}?{parameters}",
                                        timeout=timeout_s)
        return next((m for _, m in replies if isinstance(m, SkillReproduction)), None)

    async def wait_state(self) -> None:
        deadline = time.monotonic() + self.settings.state_timeout_s
        while self._count == self._consumed:
            self._arrived.clear()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                # A starved process wakes up with its timer and the states that did arrive in
                # the same batch of callbacks: let those run before calling it a loss.
                for _ in range(3):
                    await asyncio.sleep(0)
                if self._count != self._consumed:
                    break
                raise self.states_lost()
            # asyncio.timeout, not wait_for: wait_for (3.11) wraps the wait in a new task, an
            # extra loop turn per joint state on the follow path.
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await self._arrived.wait()
        self._consumed = self._count

    def write_joints(self, q: np.ndarray) -> None:
        self.node.joints_pub.put(JointCommand(
            header=Header(stamp_ns=self.node.now_ns()), arm=self.arm,
            names=list(self.joint_names), positions=NDArray.of(q)))

    def write_gripper(self, command: str, force: float, opening: float = 0.0) -> None:
        self.node.gripper_pub.put(GripperCommand(
            header=Header(stamp_ns=self.node.now_ns()), arm=self.arm, command=command,
            position=opening, max_force=force))


class ExecutorNode(Node):
    """The only writer of the robot's joint and gripper commands, all through the safety
    layer: follows the mapper's targets in follow mode (deadman 0.2 s) and runs the
    reproduction actions (locate, approach, descend, grasp, lift, transport, align, insert,
    release, retreat, home) as goals, answering each on executor/result."""

    kind = "executor"
    Config = ExecutorConfig
    inputs = ("executor_goal", "mapped", "trajectory", "joint_states", "endpoint", "objects",
              "reproduce")
    outputs = ("cmd_joints", "cmd_gripper", "executor_result", "fault")
    config: ExecutorConfig

    def now_ns(self) -> int:
        """Robot time once a joint state arrived (outputs share the robot's clock)."""
        robot = getattr(self, "robot", None)
        if robot is not None and robot.has_state:
            return int(round(robot.now() * 1e9))
        return time.time_ns()

    async def setup(self) -> None:
        c = self.config
        k = self.keys
        self.robot = BusRobot(self, c)
        self.actions = Actions(self.robot, c, log=self.log.info)
        self.joints_pub = self.publisher(k.cmd_joints(c.arm), express=True)
        self.gripper_pub = self.publisher(k.cmd_gripper(c.arm))
        self.result_pub = self.publisher(k.executor_result)
        self.fault_pub = self.publisher(k.fault(self.name))
        self._mapped: tuple[np.ndarray, float] | None = None
        self._warned_clock = False
        self._task: asyncio.Task[None] | None = None
        self._goal: ExecutorGoal | None = None
        self.results: list[ExecutorResult] = []  # answered goals, newest last (tests, logs)
        # Inline: in follow mode the state hook sends the command from Zenoh's thread when
        # the loop is idle (the joint state is the follow tick).
        self.subscribe(k.joint_states, self.on_joint_state, inline=True)
        # FIFO: every wrench sample counts towards the peak force, even between commands.
        self.subscribe(k.endpoint(c.arm), self.on_endpoint, delivery="fifo", maxsize=1000)
        self.subscribe(k.objects, self.on_objects)
        # Inline: a target is stored on Zenoh's thread when the loop is idle, so the next
        # follow tick has it without waiting for a loop turn.
        self.subscribe(k.mapped(c.arm), self.on_mapped, inline=True)
        self.subscribe(k.trajectory, self.on_trajectory)
        self.subscribe(k.executor_goal, self.on_goal)

    # ------------------------------------------------------------------ state in
    def on_joint_state(self, key: str, msg: JointState) -> None:
        if not self.robot.on_joint_state(msg):
            self.counters.bad_payload(key, f"{key}: joint state without the "
                                           f"{self.config.arm} arm's joints")

    def on_endpoint(self, key: str, msg: EndpointState) -> None:
        if msg.arm == self.config.arm:
            self.robot.ep = msg
            r = self.robot
            r.note_press(self.config.press_axis_sign * msg.force[2])

    def on_objects(self, key: str, msg: ObjectDetections) -> None:
        by_label: dict[str, ObjectDetection] = {}
        for det in msg.objects:  # the most confident one per label
            best = by_label.get(det.label)
            if best is None or det.confidence > best.confidence:
                by_label[det.label] = det
        stamp = msg.header.stamp_ns * 1e-9
        self.robot.objects = (stamp, by_label)
        # Obstacles: all of them (the world model keeps every one clear, not the likeliest).
        sizes = self.config.obstacle_sizes
        self.robot.obstacle_objects = (stamp, [d for d in msg.objects if d.label in sizes])

    def on_mapped(self, key: str, msg: MappedJoints) -> None:
        if not msg.ok or msg.arm != self.config.arm:
            return  # "cannot map this frame": no target (the deadman will tell if it lasts)
        q = msg.positions.numpy().astype(float)
        target = self.robot.last_sent_or_measured()
        if target is None:
            return
        target = target.copy()
        for i, name in enumerate(self.robot.joint_names):
            if name in msg.names:
                target[i] = q[msg.names.index(name)]
        self._mapped = (target, self._target_stamp(msg.header.stamp_ns * 1e-9))
        self.actions.target_arrived()  # following: out now if the latest state carried none

    def _target_stamp(self, stamp: float) -> float:
        """The time the deadman ages a target from: its stamp, or (a source on another clock,
        e.g. a Kinect replay stamped with the wall clock against a simulated robot) the robot
        time at its arrival, which still catches a source that stops, not a slow link."""
        mode = self.config.target_clock
        now = self.robot.now()
        if mode == "stamp" or (mode == "auto" and abs(stamp - now) <= self.config.clock_mismatch_s):
            return stamp
        if mode == "auto" and not self._warned_clock:
            self._warned_clock = True
            self.log.warning("teach targets are stamped %.1f s off the robot clock: timing "
                             "them by arrival", stamp - now)
        return now

    def on_trajectory(self, key: str, msg: Trajectory) -> None:
        if msg.arm == self.config.arm:
            self.robot.traj = msg

    def mapped_target(self) -> tuple[np.ndarray, float] | None:
        return self._mapped

    # ------------------------------------------------------------------ goals
    async def on_goal(self, key: str, goal: ExecutorGoal) -> None:
        if goal.arm != self.config.arm:
            return  # another executor's arm
        await self._preempt(goal)
        if goal.action == "stop":
            # Immediate: hold with what is known, whether or not joint states still come.
            self.robot.hold()
            self._answer(goal, ActionResult(True, "", {}))
            return
        self._goal = goal
        self._task = self.spawn(self._run(goal), name=f"goal {goal.goal_id} {goal.action}")

    async def _preempt(self, by: ExecutorGoal) -> None:
        task, old = self._task, self._goal
        self._task = self._goal = None
        if task is None or task.done():
            return
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        if old is not None:
            self._answer(old, ActionResult(False, f"preempted by {by.action}", {}))

    async def _run(self, goal: ExecutorGoal) -> None:
        if goal.action == "follow":
            self._mapped = None  # only targets that arrive from now on
        wall = None
        if goal.timeout_s > 0 and goal.action != "follow":
            wall = goal.timeout_s * self.config.wall_timeout_factor + 1.0
        try:
            result = await asyncio.wait_for(self.actions.run(goal, self.mapped_target), wall)
        except TimeoutError:
            self.robot.hold()
            result = ActionResult(False, "timeout", {"wall_timeout_s": wall or math.nan})
        if self._goal is goal:
            self._task = self._goal = None
        if not result.success and result.cause.startswith(("fault", "deadman", "target refused")):
            # Safety events also go out as a Fault: operators and the sequencer see them even
            # for a standing follow goal, whose result nobody waits for.
            code = result.cause.split(":")[0].replace(" ", "_")
            self.fault_pub.put(Fault(node=self.name, code=code,
                                     message=f"{goal.action}: {result.cause}; the arm holds",
                                     key=self.keys.cmd_joints(self.config.arm)))
        self._answer(goal, result)

    def _answer(self, goal: ExecutorGoal, result: ActionResult) -> None:
        detail = {k: float(v) for k, v in result.detail.items() if math.isfinite(v)}
        msg = ExecutorResult(goal_id=goal.goal_id, action=goal.action, success=result.success,
                             cause=result.cause, detail=detail, path=result.path,
                             path_reason=result.path_reason)
        self.results.append(msg)
        del self.results[:-100]
        level = self.log.info if result.success else self.log.warning
        level("%s %s: %s %s%s", goal.goal_id, goal.action,
              "ok" if result.success else result.cause, detail,
              f" (path {result.path}: {result.path_reason})" if result.path else "")
        self.result_pub.put(msg)

    async def teardown(self) -> None:
        if self._task is not None and not self._task.done():
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)


__all__ = ["BusRobot", "ExecutorConfig", "ExecutorNode", "RobotFault"]
