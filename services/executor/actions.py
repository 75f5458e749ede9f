"""The executor's actions as coroutines over a small robot-facing interface: the shared part.

Actions see the robot only through :class:`RobotIO`: the latest joint state, wrist
endpoint, detections and learned trajectory, a paced ``tick()`` and ``send()``. ``send()``
is the one way to move the arm and always goes through :func:`safety.make_safe_command`
(clamp, step and rate limit, NaN refusal, deadman), so the node (over Zenoh), the unit-test
fake and an in-process simulator share one definition of "safe". The heavy lifting (IK,
lines, retargeting, the press) lives in the pure modules ``ik``, ``motions`` and ``press``;
the action modules sequence them, check what happened and explain failures with a cause
and numbers.

This module: the robot interface, the outcomes, and :class:`ActionsBase` (ticking and the
checks every tick makes, holding, streaming joint plans, joint moves and straight lines,
fresh detections). Every joint plan is checked against the world model (``world.py``: the
table, the blocks, the obstacles perception sees) before its first command and refused
with what it would touch (``path refused: ...``); only the guarded press, follow mode
(its own table guard) and holds command without a plan. One module per compound state of
the task adds its actions: ``follow``, ``pick`` (locate, approach, descend, grasp, lift),
``place`` (transport, align, release, retreat) and ``insert`` (the guarded press and its
search); ``goals.Actions`` puts them together and runs goals. Settings:
``settings.ActionSettings``.
"""

from __future__ import annotations

import asyncio
import functools
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from protocol import kinematics
from protocol.baxter import arm_joint_names
from protocol.messages import EndpointState, ObjectDetection, SkillReproduction, Trajectory
from services.executor import ik, motions, world
from services.executor.safety import (
    SafeCommand,
    SafetyState,
    keep_above_table,
    make_hold_here,
    make_safe_command,
)
from services.executor.settings import ActionSettings

A, B = "block_a", "block_b"
# A plan starting further than this (rad) from the arm gets a joint move to its start first;
# closer, the rate limiter absorbs the difference in the first commands.
PREMOVE_TOL = 0.01
# Robot time (s) between two plan samples beyond which the plan pauses instead of jumping.
MAX_PLAN_GAP_S = 0.1


# --------------------------------------------------------------------------- outcomes


class RobotFault(Exception):
    """The robot cannot be trusted right now (joint states lost): hold, never resume alone."""


class ActionFailed(Exception):
    """An action ended without success; ``cause`` is short and machine-friendly."""

    def __init__(self, cause: str, detail: dict[str, float] | None = None) -> None:
        super().__init__(cause)
        self.cause = cause
        self.detail = detail or {}


@dataclass
class ActionResult:
    """How a goal ended: ``cause`` says why it failed; ``path`` names the way an action with
    several ways ran (transport: "learned", or "min_jerk" when it fell back, or
    "over_the_top" when that was refused too) and ``path_reason`` why."""

    success: bool
    cause: str = ""
    detail: dict[str, float] = field(default_factory=dict)
    path: str = ""
    path_reason: str = ""

# --------------------------------------------------------------------------- robot interface


class RobotIO(ABC):
    """What actions see of one arm. Subclasses give the raw I/O (Zenoh, a fake, a simulator);
    this base class owns the safety state, so every joint command passes
    :func:`make_safe_command` and the output is what was actually sent."""

    def __init__(self, settings: ActionSettings) -> None:
        self.settings = settings
        self.arm = settings.arm
        self.joint_names = arm_joint_names(settings.arm)
        self.limits = settings.safety_limits()
        self.table = settings.table_guard()
        self._arm_poses = functools.partial(kinematics.fk_all, settings.arm)
        self.safety = SafetyState()
        self.period = 1.0 / settings.command_rate_hz
        self._next_tick = -math.inf
        self.last_command: SafeCommand | None = None
        # Largest press force seen since the goal started: raised at every tick, and by
        # subclasses that see every endpoint message (peaks between ticks count too).
        self.peak_press = 0.0
        self._window_press = -math.inf  # largest press force since the last press_force_since()
        # Run by the subclass on each new joint state, where the state is taken (the node's
        # inline handler: Zenoh's thread while the loop sleeps). Follow mode commands from
        # there, so a fresh target goes out without waiting for a loop turn.
        self.state_hook: Callable[[], None] | None = None
        # The pad gap (m) the gripper was last told to go to (None: "close", onto whatever
        # is between the fingers): a plan that starts while the fingers still move is
        # checked with them anywhere between the reading and this.
        self.gripper_target: float | None = None

    # ---- raw I/O, provided by subclasses
    @abstractmethod
    def now(self) -> float:
        """Robot time (s): the stamp of the latest joint state."""

    @abstractmethod
    def joints(self) -> np.ndarray | None:
        """Latest measured joint angles (7) of the arm, or None before the first state."""

    @abstractmethod
    def endpoint(self) -> EndpointState | None:
        """Latest wrist endpoint (force in the base frame, finger opening)."""

    @abstractmethod
    def detections(self) -> tuple[float, dict[str, ObjectDetection]] | None:
        """Stamp (s) and objects by label of the latest detections."""

    @abstractmethod
    def trajectory(self) -> Trajectory | None:
        """The latest learned trajectory for this arm, if any."""

    @abstractmethod
    async def wait_state(self) -> None:
        """Return after the next joint state; raise RobotFault if none comes in time."""

    async def reproduce_skill(self, skill: str, parameters: str,
                              timeout_s: float) -> SkillReproduction | None:
        """Ask the learner for ``skill`` reproduced for a layout (``learner/reproduce/{skill}``
        with selector ``parameters``, services/executor/skill_plan.py); None when no answer
        came within ``timeout_s`` s. This default has no learner to ask (None)."""
        return None

    def obstacles(self) -> tuple[float, list[ObjectDetection]] | None:
        """Stamp (s) and every detection of an obstacle (a label in ``obstacle_sizes``) in
        the latest detections. This default takes them from :meth:`detections` (one per
        label); a subclass that sees every detection (the node) gives them all."""
        d = self.detections()
        if d is None:
            return None
        return d[0], [o for label, o in d[1].items() if label in self.settings.obstacle_sizes]

    @abstractmethod
    def write_joints(self, q: np.ndarray) -> None:
        """Put a joint command on the wire (only called by ``send``/``hold``)."""

    @abstractmethod
    def write_gripper(self, command: str, force: float, opening: float = 0.0) -> None:
        """Put a gripper command on the wire: "open", "close", or "position" (pad gap m)."""

    # ---- provided
    def states_lost(self) -> RobotFault:
        """The fault for joint states that stopped coming (``state_timeout_s``)."""
        return RobotFault(f"joint states lost (none for {self.settings.state_timeout_s:g} s)")

    def took_state(self) -> None:
        """Subclasses call this right after taking a new joint state (before waking
        :meth:`wait_state`'s waiters): runs :attr:`state_hook` if one is set."""
        hook = self.state_hook
        if hook is not None:
            hook()

    async def tick(self) -> None:
        """Wait until the next command is due (``command_rate_hz`` of robot time)."""
        while True:
            await self.wait_state()
            if self.now() >= self._next_tick:
                break
        # A quarter of a period of slack absorbs jitter in the joint-state stamps.
        self.mark_tick()

    def restart_clock(self) -> None:
        """Forget the tick schedule (a new goal starts on the next joint state)."""
        self._next_tick = -math.inf

    def next_tick_due(self) -> float:
        """Robot time at which the next regular command is due."""
        return self._next_tick

    def mark_tick(self) -> None:
        """A command goes out now, off the regular schedule: the next is due a period later."""
        self._next_tick = self.now() + 0.75 * self.period

    def send(self, target: np.ndarray | None, target_stamp: float | None = None,
             speed_fraction: float = 1.0, above_table: bool = False) -> SafeCommand:
        """Command ``target`` through the safety layer; ``target_stamp`` (s, robot clock) feeds
        the deadman (default: now, for targets the executor computes itself);
        ``speed_fraction`` (<= 1) slows the rate limit further; ``above_table`` (follow
        mode: a teacher's targets) stops the gripper at the table's keep-out."""
        now = self.now()
        q = self.joints()
        stamp = None if target is None else (now if target_stamp is None else target_stamp)
        if q is not None:
            self.safety = self.safety.with_measured(q, stamp)
        elif stamp is not None:
            self.safety = self.safety.with_target_stamp(stamp)
        cmd = make_safe_command(target, self.safety, now, self.limits, speed_fraction)
        if above_table and self.table is not None:
            q_from = self.safety.last_sent if self.safety.last_sent is not None else q
            cmd = keep_above_table(cmd, q_from, q, self.table, self._arm_poses)
        self._emit(cmd, now)
        return cmd

    def hold(self) -> SafeCommand:
        """Hold: resend the last command (else the measured position), whatever the target."""
        q = self.joints()
        if q is not None:
            self.safety = self.safety.with_measured(q)
        cmd = make_safe_command(None, self.safety, self.now(), self.limits)
        self._emit(cmd, self.now())
        return cmd

    def hold_here(self) -> SafeCommand:
        """Hold where the arm is measured to be (after a collision: see ``make_hold_here``)."""
        q = self.joints()
        if q is not None:
            self.safety = self.safety.with_measured(q)
        cmd = make_hold_here(self.safety, self.now(), self.limits)
        self._emit(cmd, self.now())
        return cmd

    def _emit(self, cmd: SafeCommand, now: float) -> None:
        self.last_command = cmd
        if cmd.positions_sent is not None:
            self.write_joints(np.array(cmd.positions_sent))
            self.safety = self.safety.with_sent(cmd, now)

    def gripper(self, command: str, opening: float = 0.0) -> None:
        if command not in ("open", "close", "position"):
            raise ValueError(f"gripper command must be open, close or position, got {command!r}")
        if not (math.isfinite(opening) and 0.0 <= opening <= 0.1):
            raise ValueError(f"gripper opening must be in [0, 0.1] m, got {opening!r}")
        self.gripper_target = {"open": world.GAP_RANGE[1], "close": None}.get(command, opening)
        self.write_gripper(command, self.settings.gripper_force_n, opening)

    # ---- derived measurements
    def last_sent_or_measured(self) -> np.ndarray | None:
        """The last command sent, else the measured joints (to fill partial targets)."""
        return self.safety.last_sent if self.safety.last_sent is not None else self.joints()

    def q(self) -> np.ndarray:
        q = self.joints()
        if q is None:
            raise RobotFault("no joint state yet")
        return q

    def tcp(self, q: np.ndarray | None = None) -> np.ndarray:
        """Tool point position from the measured joints (forward kinematics)."""
        pose = kinematics.fk_hand(self.arm, self.q() if q is None else q)
        return pose[:3, 3] + pose[:3, 2] * self.settings.tcp_offset

    def hand_yaw(self, q: np.ndarray | None = None) -> float:
        return kinematics.hand_yaw(kinematics.fk_hand(self.arm, self.q() if q is None else q)[:3, :3])

    def press_force(self) -> float:
        """Force along the press axis (N, positive when pressing down), 0 without a reading."""
        ep = self.endpoint()
        return 0.0 if ep is None else self.settings.press_axis_sign * float(ep.force[2])

    def note_press(self, force: float) -> None:
        """A press-axis force sample (subclasses that see every endpoint message call this)."""
        self.peak_press = max(self.peak_press, force)
        self._window_press = max(self._window_press, force)

    def press_force_since(self) -> float:
        """The largest press force since the last call (or the latest reading): a contact
        that rings between two command updates shows its peaks, which a guard deciding on
        the one sample at the update would miss by several newtons."""
        peak = max(self._window_press, self.press_force())
        self._window_press = -math.inf
        return peak

    def opening(self) -> float:
        ep = self.endpoint()
        return math.nan if ep is None else float(ep.gripper_opening)


# --------------------------------------------------------------------------- helpers


def _interp(times: np.ndarray, q: np.ndarray, t: float) -> np.ndarray:
    """Plan sample at ``t`` (linear between waypoints, clamped at the ends)."""
    if t <= times[0]:
        return q[0]
    if t >= times[-1]:
        return q[-1]
    k = int(np.searchsorted(times, t, side="right"))
    w = (t - times[k - 1]) / (times[k] - times[k - 1])
    return q[k - 1] + w * (q[k] - q[k - 1])


def mm(x: float) -> float:
    """Metres as millimetres, rounded to the micrometre (for result details)."""
    return round(float(x) * 1e3, 3)


@dataclass
class Memory:
    """What one reproduction learns along the way and later steps use."""

    a: ObjectDetection | None = None  # block A as located (centre, yaw)
    b: ObjectDetection | None = None
    grasp_yaw: float | None = None  # hand yaw at the grasp
    yaw_in_hand: float = 0.0  # A's yaw minus the hand yaw (mod pi) at the grasp
    holding: bool = False
    insert_xy: np.ndarray | None = None  # TCP xy chosen by align for the press
    place_xy: np.ndarray | None = None  # TCP xy transport aimed at (above B)
    a_in_hand: np.ndarray = field(default_factory=lambda: np.zeros(3))  # A - TCP, hand frame
    # Obstacles as last seen (an arm in front of the camera hides them; they stay known).
    obstacles: list[ObjectDetection] = field(default_factory=list)


# --------------------------------------------------------------------------- the shared base


class ActionsBase:
    """What every action uses: the robot, the settings, the :class:`Memory` kept between
    goals, ticking with the checks every tick makes, holding, plans and detections."""

    def __init__(self, robot: RobotIO, settings: ActionSettings,
                 log: Callable[[str], None] | None = None) -> None:
        self.robot = robot
        self.s = settings
        self.memory = Memory()
        self.log = log or (lambda _msg: None)
        self._deadline = math.inf
        rest = ik.neutral_down(settings.arm)
        self.rest = rest
        self.rest_yaw = kinematics.hand_yaw(kinematics.fk_hand(settings.arm, rest)[:3, :3])
        self.home_q = np.array(settings.home, dtype=float) if settings.home else rest
        # The way the running goal went where there are two (ActionResult.path, path_reason).
        self.path_taken = ("", "")
        # Figures about that way (transport: the layout against the demonstrated range),
        # added to the result's detail whether the goal succeeded or not.
        self.path_detail: dict[str, float] = {}

    async def _tick(self, every_state: bool = False) -> None:
        """The next command time (or, with ``every_state``, the next joint state)."""
        if every_state:
            await self.robot.wait_state()
        else:
            await self.robot.tick()
        self._check_state()

    def _check_state(self) -> None:
        """What every tick checks on the state it woke for: the press force, the collision
        net and the goal's deadline."""
        r = self.robot
        r.note_press(r.press_force())
        ep = r.endpoint()
        # A collision net under every action: a wrist force this large in any direction stops
        # it (the guarded press trips on its own, on the press axis, well before).
        if ep is not None and math.hypot(*ep.force) >= self.s.collision_force_n:
            # Held where the arm is, not at the last command (which is inside what it hit);
            # the hold that follows any failure then resends this position.
            r.hold_here()
            raise ActionFailed("force limit", {"force_n": round(math.hypot(*ep.force), 3)})
        if self.robot.now() > self._deadline:
            raise ActionFailed("timeout", {"elapsed_s": round(self.robot.now() - self._deadline, 3)})

    async def _wait(self, seconds: float) -> None:
        """Hold still for ``seconds`` of robot time, still commanding (and watching) the arm."""
        t_end = self.robot.now() + seconds
        while self.robot.now() < t_end:
            await self._tick()
            self.robot.hold()

    async def _run_plan(self, times: np.ndarray, q: np.ndarray, *, settle: bool = True,
                        what: str = "joint plan", checked: bool = False) -> None:
        """Stream a joint plan at the command rate, then wait to arrive at its end. Unless the
        caller ``checked`` it already, the plan is checked against the world model first and
        refused (ActionFailed, nothing sent) if it would touch anything."""
        if not checked:
            check = await self.check_path(q, times)
            if not check.ok:
                raise self.refusal(what, check)
        r = self.robot
        await self._tick()
        t0 = r.now()
        last = t0
        while True:
            gap = r.now() - last
            if gap > MAX_PLAN_GAP_S:
                # The commands stalled (a busy machine): pause the plan rather than jump
                # ahead in it, so the arm resumes along the path instead of catching up.
                t0 += gap - r.period
            last = r.now()
            t = r.now() - t0
            r.send(_interp(times, q, t))
            if t >= times[-1]:
                break
            await self._tick()
        if not settle:
            return
        t_end = r.now() + self.s.settle_timeout_s
        while np.abs(r.q() - q[-1]).max() > self.s.settle_tolerance:
            if r.now() > t_end:
                err = float(np.abs(r.q() - q[-1]).max())
                raise ActionFailed("did not reach target", {"joint_error_rad": round(err, 4)})
            await self._tick()
            r.send(q[-1])

    def _joint_speed_fraction(self) -> float:
        return self.s.joint_speed_fraction * self.s.speed_scale

    def min_jerk_plan(self, q0: np.ndarray, q_goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Times and joints of the min-jerk move ``q0`` -> ``q_goal`` (speed-limited, at
        least min_move_s)."""
        duration = max(motions.min_jerk_duration(q0, q_goal, self._joint_speed_fraction()),
                       self.s.min_move_s)
        return motions.min_jerk(q0, q_goal, duration, self.robot.period)

    async def move_joints(self, q_goal: np.ndarray, what: str = "joint move") -> float:
        """Min-jerk joint move to ``q_goal`` (checked first); returns its duration (s)."""
        times, q = self.min_jerk_plan(self.robot.q(), q_goal)
        await self._run_plan(times, q, what=what)
        return float(times[-1])

    # ---- the world model (world.py): what every plan keeps clear of
    def plan_world(self) -> world.World:
        """The table, the blocks (A left out while held) and the obstacles, now: blocks as
        located (else a fresh detection on the table), obstacles as last seen. A placed
        block stays where it was located until the next locate or approach (the world
        model does not follow it onto B)."""
        s = self.s
        boxes = [world.table_box(s.table_x, s.table_y, s.table_z)]
        size = (s.block_length, s.block_width, s.block_height + s.stud_height)
        fresh = self._fresh()
        for label, known in ((A, self.memory.a), (B, self.memory.b)):
            det = known if known is not None else fresh.get(label)
            if (label == A and self.memory.holding) or det is None or (
                    known is None and not self._on_table(det)):
                continue
            floor = self._block_z(det) - s.block_height / 2
            boxes.append(world.standing_box(label, det.position[:2], det.yaw, size, floor))
        for det in self._obstacles():
            boxes.append(world.standing_box(det.label, det.position[:2], det.yaw,
                                            s.obstacle_sizes[det.label], s.table_z))
        return world.World(tuple(boxes))

    def _obstacles(self) -> list[ObjectDetection]:
        """The obstacles in fresh detections (remembered), else as last seen."""
        d = self.robot.obstacles()
        if d is not None and d[1] and self.robot.now() - d[0] <= self.s.detection_max_age_s:
            self.memory.obstacles = list(d[1])
        return self.memory.obstacles

    def plan_body(self) -> world.Body:
        """What moves with the arm: the fingers at their opening, the palm, and A if held."""
        s, m = self.s, self.memory
        held = None
        if m.holding:
            centre = np.array([0.0, 0.0, s.tcp_offset]) + m.a_in_hand
            # A's long axis at yaw_in_hand from the hand's in the base frame; the hand z
            # points down, which mirrors angles about it.
            held = world.HeldBlock(tuple(centre), -m.yaw_in_hand,
                                   (s.block_length, s.block_width, s.block_height),
                                   s.stud_height)
        gap, target = self.robot.opening(), self.robot.gripper_target
        if not math.isfinite(gap):
            return world.body(None, held)
        return world.body((gap, gap) if target is None else (min(gap, target), max(gap, target)),
                          held)

    async def check_path(self, q: np.ndarray, times: np.ndarray | None = None
                         ) -> world.PlanCheck:
        """``q`` (T, 7) checked against the world model as it is now (world.check_plan)."""
        s = self.s
        try:
            return await asyncio.to_thread(
                world.check_plan, s.arm, q, self.plan_world(), self.plan_body(),
                margin=s.plan_margin, tcp_offset=s.tcp_offset, times=times,
                contact_zone=s.plan_contact_zone, contact_depth=s.plan_contact_depth)
        except ValueError as err:  # a planner's bug (NaN, wrong shape): never streamed
            raise ActionFailed(f"path refused: invalid plan: {err}") from None

    def refusal(self, what: str, check: world.PlanCheck) -> ActionFailed:
        """The failure for a plan the check refused (logged: a refusal is never silent)."""
        self.log(f"{what} refused: {check.reason}")
        return ActionFailed(f"path refused: {what}: {check.reason}",
                            {"min_clearance_mm": check.min_clearance_mm})

    def _solve(self, tcp: np.ndarray, yaw: float, seed: np.ndarray | None = None) -> np.ndarray:
        hand = np.asarray(tcp, dtype=float) + np.array([0.0, 0.0, self.s.tcp_offset])
        res = ik.solve_down(self.s.arm, hand, yaw, self.rest if seed is None else seed,
                            q_rest=self.rest)
        if not res.ok:
            raise ActionFailed(f"unreachable: {res.reason}",
                               {"x": round(float(tcp[0]), 4), "y": round(float(tcp[1]), 4),
                                "z": round(float(tcp[2]), 4)})
        return res.q

    async def line_to(self, tcp_to: np.ndarray, yaw: float, speed: float,
                      what: str = "straight line") -> float:
        """Straight TCP line from where it is now, gripper down at ``yaw`` (checked first);
        returns its duration."""
        r = self.robot
        q0 = r.q()
        p0 = r.tcp(q0)
        off = np.array([0.0, 0.0, self.s.tcp_offset])
        plan = await asyncio.to_thread(
            motions.cartesian_line, self.s.arm, q0, p0 + off, np.asarray(tcp_to) + off, yaw,
            speed, r.period, speed_fraction=self._joint_speed_fraction())
        if not plan.ok:
            raise ActionFailed(plan.reason if plan.reason.startswith("unreachable")
                               else f"unreachable: {plan.reason}")
        # Checked before anything moves, the turn to its start included.
        check = await self.check_path(plan.q, plan.times)
        if not check.ok:
            raise self.refusal(what, check)
        # The line's first point may differ from the arm (a yaw change): go there first.
        if np.abs(plan.q[0] - r.q()).max() > PREMOVE_TOL:
            await self.move_joints(plan.q[0], what=f"turn before the {what}")
        await self._run_plan(plan.times, plan.q, checked=True)
        return float(plan.times[-1])

    def _fresh(self, since: float | None = None) -> dict[str, ObjectDetection]:
        """Detections no older than detection_max_age_s (and, if given, stamped >= since)."""
        d = self.robot.detections()
        if d is None:
            return {}
        stamp, objs = d
        if self.robot.now() - stamp > self.s.detection_max_age_s:
            return {}
        if since is not None and stamp < since:
            return {}
        return objs

    def _block_z(self, det: ObjectDetection) -> float:
        return self.s.block_on_table_z if self.s.trust_table_height else float(det.position[2])

    def _on_table(self, det: ObjectDetection | None) -> bool:
        """A detection that can be a block standing on the table (the red arm seen as "A"
        half a metre up, say, is not)."""
        return det is not None and abs(det.position[2] - self.s.block_on_table_z) <= \
            self.s.detection_z_tolerance

    def _refresh(self, label: str) -> ObjectDetection:
        """The newest fresh, plausible detection of ``label``, else the remembered one."""
        det = self._fresh().get(label)
        if self._on_table(det):
            assert det is not None
            return det
        known = self.memory.a if label == A else self.memory.b
        if known is None:
            raise ActionFailed(f"object not found: {label} (run locate first)")
        return known

    def _a_offset(self, yaw: float) -> np.ndarray:
        """A's xy from the TCP for a hand pointing down at ``yaw`` (the in-hand estimate)."""
        return (kinematics.down_rotation(yaw) @ self.memory.a_in_hand)[:2]

    def _check_holding(self, when: str) -> float:
        opening = self.robot.opening()
        if not (math.isfinite(opening) and opening >= self.s.grasp_min_opening):
            self.memory.holding = False
            raise ActionFailed(f"grasp failed: lost the block {when}", {"opening_mm": mm(opening)})
        return opening


__all__ = ["A", "B", "ActionFailed", "ActionResult", "ActionsBase", "Memory", "RobotFault", "RobotIO", "mm"]
