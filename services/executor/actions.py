"""The executor's actions (follow mode and thesis Algorithm 1), as coroutines over a small
robot-facing interface.

Actions see the robot only through :class:`RobotIO`: the latest joint state, wrist
endpoint, detections and learned trajectory, a paced ``tick()`` and ``send()``. ``send()``
is the one way to move the arm and always goes through :func:`safety.make_safe_command`
(clamp, step and rate limit, NaN refusal, deadman), so the node (over Zenoh), the unit-test
fake and an in-process simulator share one definition of "safe". The heavy lifting (IK,
lines, retargeting, the press guard) lives in the pure modules ``ik`` and ``motions``; this
module sequences them, checks what happened and explains failures with a cause and numbers.

Geometry: base frame, metres. The tool point (TCP, between the finger pads) sits
``tcp_offset`` along the hand z axis, i.e. straight below the hand frame when the gripper
points down. Blocks are located by their centres; a block standing on the table has its
centre ``block_height / 2`` above ``table_z``.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field, replace

import numpy as np

from protocol.baxter import ARMS, arm_joint_names
from protocol.messages import EndpointState, ExecutorGoal, ObjectDetection, Trajectory
from services.executor import ik, motions
from services.executor.safety import (
    TABLE_NEAR_M,
    SafeCommand,
    SafetyLimits,
    SafetyState,
    TableGuard,
    keep_above_table,
    make_hold_here,
    make_safe_command,
    needs_catch_up,
)

A, B = "block_a", "block_b"
# The press moves a fraction of a millimetre per command: IK errors of the default tolerance
# (0.2 mm) would be as large as the step and shake the wrist sensor by a few newtons.
PRESS_IK = ik.IKConfig(tol_position=1e-6, tol_orientation=1e-5, restarts=0)
# A plan starting further than this (rad) from the arm gets a joint move to its start first;
# closer, the rate limiter absorbs the difference in the first commands.
PREMOVE_TOL = 0.01
# A detection this far (m) from the remembered one means the block was moved (per-frame
# noise is about 0.5 mm).
MOVED = 0.005
# Robot time (s) between two plan samples beyond which the plan pauses instead of jumping.
MAX_PLAN_GAP_S = 0.1


# --------------------------------------------------------------------------- settings


@dataclass
class ActionSettings:
    """Everything the actions need to know; ExecutorConfig extends this (one flat config)."""

    arm: str = "right"  # the arm this executor drives (the only one it writes to)
    command_rate_hz: float = 50.0  # joint commands per second of robot time while moving
    speed_scale: float = 0.5  # safety: fraction of Baxter's joint speed limits allowed
    max_step: float = 0.25  # safety: largest command distance (rad) from the measured joints
    deadman_s: float = 0.2  # safety: a target older than this (s) is stale: hold
    follow_engage_rad: float = 0.15  # follow: a target this far (rad, any of S0-E1) from the arm is caught up with slowly
    follow_catch_up_fraction: float = 0.25  # follow: fraction of the speed limit used until the arm has caught up
    follow_keepalive_s: float = 0.04  # follow: a target reached unchanged is repeated once this long (s) passed without a fresh one (so within it plus a joint-state period), not every tick (0: every tick)
    state_timeout_s: float = 1.0  # wall s without a joint state during motion: fault, hold
    table_z: float = TableGuard.z  # table surface height in the base frame (m)
    table_x: list[float] = field(default_factory=lambda: list(TableGuard.x_range))  # table top's x extent in the base frame (m)
    table_y: list[float] = field(default_factory=lambda: list(TableGuard.y_range))  # table top's y extent in the base frame (m)
    follow_near_table_fraction: float = 0.5  # follow: fraction of the speed limit while the last command was within 15 cm of the table keep-out (the arm lags less, and touches softer)
    follow_table_clearance: float = 0.05  # follow: the gripper and wrist keep this far from the table top, above and beside it (m); < 0 turns the guard off
    block_height: float = 0.025  # brick body height without studs (m)
    stud_height: float = 0.006  # stud height on top of a brick (m)
    tcp_offset: float = 0.055  # tool point along the hand z axis (m)
    trust_table_height: bool = True  # block z from the table height (depth is noisier)
    approach_height: float = 0.38  # TCP height above the table to approach from (thesis 38 cm)
    grasp_offset_z: float = 0.0055  # TCP above the block centre when grasping (palm over studs)
    line_speed: float = 0.15  # peak TCP speed (m/s) of straight moves in free space
    descend_speed: float = 0.12  # peak TCP speed (m/s) of the descent onto the block
    fine_speed: float = 0.03  # peak TCP speed (m/s) of short moves near B (align)
    joint_speed_fraction: float = 0.8  # planned joint speed / safety speed limit (< 1: margin)
    min_move_s: float = 0.6  # shortest joint-space move (s)
    settle_tolerance: float = 0.001  # rad: a move has arrived when every joint is this close
    settle_timeout_s: float = 2.0  # s after a move's end to arrive, else "did not reach"
    gripper_force_n: float = 20.0  # grip force sent with close commands (N)
    grasp_close_s: float = 0.4  # s over which the fingers close (a ramp of the opening)
    grasp_settle_s: float = 0.3  # s to wait after closing before checking the fingers
    grasp_min_opening: float = 0.012  # m pad gap: below this after closing = closed on nothing (8 mm)
    grasp_max_opening: float = 0.07  # m pad gap: above this after closing = fingers did not close
    release_settle_s: float = 0.5  # s to wait after opening
    lift_height: float = 0.10  # m the TCP rises after the grasp
    place_clearance: float = 0.02  # m between A's underside and B's stud tops after transport
    pre_insert_gap: float = 0.003  # m between A's underside and B's stud tops before pressing
    align_max_correction: float = 0.03  # m: a larger perceived A-B offset is refused
    align_tolerance: float = 0.0005  # m: residual A-B offset that needs no further correction
    align_iterations: int = 2  # perceive-correct rounds at most
    insert_force_n: float = 14.0  # N along the press axis that means seated (thesis F_0)
    insert_abort_n: float = 25.0  # N: abort the press above this
    collision_force_n: float = 40.0  # N: a wrist force this large in any direction stops any action
    insert_speed: float = 0.005  # m/s the press target streams down in free space
    insert_slow_speed: float = 0.0025  # m/s near the seat or once touching (tapered by the force)
    insert_step: float = 0.0002  # m: largest press step per update (after a stalled one)
    insert_relax_s: float = 0.6  # s to ease off to the measured height once the press stops
    insert_command_period_s: float = 0.02  # s between press goals (the reaction time of the guard)
    insert_slow_zone: float = 0.002  # m either side of the expected seated height: slow
    insert_contact_n: float = 3.0  # N: a force this large also means touching (slow steps)
    insert_min_speed_fraction: float = 0.2  # slow speed x this at the threshold (linear from contact)
    insert_max_lead: float = 0.003  # m the press target may run below the measured TCP (2 mm stalled some postures under 14 N)
    insert_max_travel: float = 0.02  # m of press travel without seating = a miss
    insert_timeout_s: float = 15.0  # s for each guarded press (a search retry gets its own)
    press_axis_sign: float = 1.0  # sign of the base-frame force z when pressing down (+z here)
    seat_tolerance: float = 0.003  # m: stopping higher than the seated height = not seated
    insert_search_attempts: int = 5  # presses after the first one that stopped high (0 = none)
    insert_search_yaw: float = 0.052  # rad A is turned when the contact says nothing new about xy (3 deg)
    insert_search_twist_nm: float = 0.015  # N m: a twist this strong about the press axis says A is turned (about 1.5 deg or more): turn first
    insert_search_step: float = 0.0018  # m A is shifted between presses (under the 2 mm band the studs enter: never past it)
    insert_search_lift: float = 0.002  # m A's underside clears the stud tops while shifting
    retreat_height: float = 0.10  # m the TCP rises after the release
    detection_max_age_s: float = 1.0  # detections older than this (robot time) are not used
    detection_z_tolerance: float = 0.02  # m: a block on the table is this close to its height
    align_fresh_b: bool = False  # align on B's latest detection (partly hidden by A by then)
    align_wait_s: float = 0.5  # s to wait for a detection of A in the hand before estimating
    align_detection_gate: float = 0.005  # m: a held-A detection further from the grasp estimate is something else
    locate_wait_s: float = 3.0  # s to wait for both blocks in view
    locate_average_s: float = 1.0  # s of detections averaged for each block (per-frame noise ~0.5 mm, ~1 deg); 0: the newest only
    hold_dwell_s: float = 0.5  # s a "hold" goal holds before reporting (params duration_s)
    home: list[float] = field(default_factory=list)  # home joints (7); empty = neutral down

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {self.arm!r}")
        if not 20.0 <= self.command_rate_hz <= 200.0:
            raise ValueError("command_rate_hz must be in [20, 200] (the robot needs >= 20 Hz)")
        if not 0.0 <= self.follow_keepalive_s <= 0.04:
            raise ValueError("follow_keepalive_s must be in [0, 0.04] s (with 100 Hz joint states "
                             "the robot then hears at least every 50 ms: it needs >= 20 Hz)")
        positive = (
            "max_step", "deadman_s", "state_timeout_s", "block_height", "tcp_offset",
            "approach_height", "line_speed", "descend_speed", "fine_speed", "min_move_s",
            "settle_tolerance", "settle_timeout_s", "gripper_force_n", "grasp_close_s",
            "grasp_settle_s", "lift_height", "place_clearance", "pre_insert_gap",
            "align_max_correction", "align_tolerance", "insert_force_n", "insert_abort_n",
            "collision_force_n",
            "insert_speed", "insert_slow_speed", "insert_step", "insert_relax_s",
            "insert_command_period_s", "insert_min_speed_fraction",
            "insert_slow_zone", "insert_contact_n", "insert_max_lead", "insert_max_travel",
            "insert_timeout_s", "seat_tolerance", "insert_search_step", "insert_search_lift",
            "retreat_height", "detection_max_age_s", "detection_z_tolerance", "align_wait_s",
            "align_detection_gate", "follow_engage_rad", "insert_search_yaw", "insert_search_twist_nm",
            "locate_wait_s", "hold_dwell_s")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        for name in ("stud_height", "grasp_offset_z", "release_settle_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be a finite number >= 0")
        if not 0 < self.speed_scale <= 1 or not 0 < self.joint_speed_fraction <= 1:
            raise ValueError("speed_scale and joint_speed_fraction must be in (0, 1]")
        if not 0 < self.follow_catch_up_fraction <= 1:
            raise ValueError("follow_catch_up_fraction must be in (0, 1]")
        if not 0 < self.follow_near_table_fraction <= 1:
            raise ValueError("follow_near_table_fraction must be in (0, 1]")
        if not math.isfinite(self.table_z):
            raise ValueError("table_z must be finite")
        for name in ("table_x", "table_y"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) for x in v) or not v[0] < v[1]:
                raise ValueError(f"{name} must be [low, high] with low < high, got {v!r}")
        if not math.isfinite(self.follow_table_clearance):
            raise ValueError("follow_table_clearance must be finite (< 0 turns the guard off)")
        if not 0 <= self.grasp_min_opening < self.grasp_max_opening:
            raise ValueError("need 0 <= grasp_min_opening < grasp_max_opening")
        if self.insert_abort_n <= self.insert_force_n:
            raise ValueError("insert_abort_n must exceed insert_force_n")
        if self.insert_step > self.insert_max_travel or self.insert_slow_speed > self.insert_speed:
            raise ValueError("need insert_slow_speed <= insert_speed, insert_step <= max_travel")
        if self.insert_contact_n >= self.insert_force_n:
            raise ValueError("insert_contact_n must be below insert_force_n")
        if self.press_axis_sign not in (1.0, -1.0):
            raise ValueError("press_axis_sign must be 1 or -1")
        if not (math.isfinite(self.locate_average_s) and self.locate_average_s >= 0):
            raise ValueError("locate_average_s must be a finite number >= 0")
        if self.align_iterations < 1:
            raise ValueError("align_iterations must be >= 1")
        if self.insert_search_attempts < 0:
            raise ValueError("insert_search_attempts must be >= 0")
        if self.approach_height <= self.block_height + self.stud_height:
            raise ValueError("approach_height must clear a block")
        if self.home and (len(self.home) != 7 or not all(math.isfinite(v) for v in self.home)):
            raise ValueError("home must be empty or 7 finite joint angles")

    def safety_limits(self) -> SafetyLimits:
        return SafetyLimits.for_arm(self.arm, speed_scale=self.speed_scale,
                                    max_step=self.max_step, deadman_timeout=self.deadman_s,
                                    nominal_dt=1.0 / self.command_rate_hz)

    def table_guard(self) -> TableGuard | None:
        """The table the follower keeps the gripper above, or None when turned off."""
        if self.follow_table_clearance < 0:
            return None
        return TableGuard(tuple(self.table_x), tuple(self.table_y), self.table_z,
                          self.follow_table_clearance)

    def insert_config(self) -> motions.InsertConfig:
        return motions.InsertConfig(step=self.insert_step, seat_force=self.insert_force_n,
                                    abort_force=self.insert_abort_n, timeout=self.insert_timeout_s,
                                    max_travel=self.insert_max_travel,
                                    max_lead=self.insert_max_lead)

    @property
    def block_on_table_z(self) -> float:
        """Centre height of a block standing on the table."""
        return self.table_z + self.block_height / 2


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
    success: bool
    cause: str = ""
    detail: dict[str, float] = field(default_factory=dict)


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
        self._arm_poses = functools.partial(ik.fk_all, settings.arm)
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
        pose = ik.fk_hand(self.arm, self.q() if q is None else q)
        return pose[:3, 3] + pose[:3, 2] * self.settings.tcp_offset

    def hand_yaw(self, q: np.ndarray | None = None) -> float:
        return ik.hand_yaw(ik.fk_hand(self.arm, self.q() if q is None else q)[:3, :3])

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


def _mm(x: float) -> float:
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


# --------------------------------------------------------------------------- the actions


class _Follower:
    """One follow goal, stepped once per joint state (see :meth:`Actions.follow`)."""

    def __init__(self, actions: Actions, goal: ExecutorGoal,
                 mapped: Callable[[], tuple[np.ndarray, float] | None]) -> None:
        self.actions = actions
        self.goal = goal
        self.mapped = mapped
        self.t_start = actions.robot.now()
        self.started = False
        self.sent = 0
        self.sent_stamp = -math.inf  # stamp of the newest target forwarded
        # Until the arm has once come within follow_engage_rad of the targets (a teacher who
        # is elsewhere, a restarted executor) it closes the gap at a fraction of the speed.
        self.caught_up = False
        self.t_caught_up = math.nan
        self.stepped = False  # the state hook has stepped (the robot runs it)
        self.state_used = True  # a command went out on the latest joint state
        self.failure: Exception | None = None  # why a step ended the goal
        self.last_step_wall = time.monotonic()  # when the hook last stepped
        self._ended: asyncio.Future[None] | None = None  # set by a failed step, once watched

    def on_state(self) -> None:
        """The robot's state hook: one step; a failure is kept for the coroutine to raise."""
        if self.failure is not None:
            return
        self.stepped = True
        self.last_step_wall = time.monotonic()
        self.state_used = False
        self._step_or_fail()

    def on_target(self) -> None:
        """A new target: step now if the latest state has not carried a command. Its time
        is the state's, so the rate limit counts from the command before (at an earlier
        state) and is, if anything, stricter than at the next state."""
        if self.failure is None and self.stepped and not self.state_used:
            self._step_or_fail()

    def _step_or_fail(self) -> None:
        try:
            self.step()
        except Exception as err:  # noqa: BLE001 (raised again by the follow coroutine)
            self.failure = err
            if self._ended is not None and not self._ended.done():
                self._ended.set_result(None)

    async def watch(self, timeout_s: float, lost: Callable[[], Exception]) -> None:
        """While the hook steps: return never; raise the failure of a step, or ``lost()``
        when no state came for ``timeout_s`` of wall time."""
        self._ended = asyncio.get_running_loop().create_future()
        while self.failure is None:
            remaining = self.last_step_wall + timeout_s - time.monotonic()
            if remaining <= 0:
                # A starved process wakes up with its timer and the states that did arrive in
                # the same batch of callbacks: let those run before calling it a loss.
                for _ in range(3):
                    await asyncio.sleep(0)
                if self.failure is None and time.monotonic() - self.last_step_wall >= timeout_s:
                    raise lost()
                continue
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(remaining):
                    await asyncio.shield(self._ended)
        raise self.failure

    def _near(self, q: np.ndarray | None, other: np.ndarray | None) -> bool:
        """S0-E1 of ``q`` and ``other`` within ``follow_engage_rad`` (False if either is
        missing)."""
        return (q is not None and other is not None
                and not needs_catch_up(q[:4], other[:4], self.actions.s.follow_engage_rad))

    def _mark_caught_up(self) -> None:
        self.caught_up = True
        self.t_caught_up = self.actions.robot.now() - self.t_start

    def step(self) -> None:
        """Every joint state (100 Hz), not every command tick: a fresh target goes out on the
        first state after it arrives (the teacher sees the robot 0-10 ms sooner); without
        one, commands (holds) keep the tick rate."""
        a = self.actions
        r, s = a.robot, a.s
        a._check_state()
        latest = self.mapped()
        fresh = latest is not None and latest[1] > self.sent_stamp
        if not fresh:
            now = r.now()
            if now < r.next_tick_due():
                return
            last, sent_at = r.last_command, r.safety.last_sent_stamp
            exact = last is not None and not last.held and not last.clamped.any()
            if (exact and sent_at is not None and latest is not None
                    and now - latest[1] <= s.deadman_s and now - sent_at < s.follow_keepalive_s):
                # The arm already has this very target, not limited: repeating it moves
                # nothing, and it would use up the state that the next fresh target (due
                # within a frame) could go out on at once. Staleness is still checked at
                # every tick, and a limited target is still repeated at the tick rate.
                return
        r.mark_tick()
        self.state_used = True  # whatever follows sends (a hold or the target) or fails
        if latest is None or r.now() - latest[1] > s.deadman_s:
            if self.started:
                age = math.inf if latest is None else r.now() - latest[1]
                r.hold()
                raise ActionFailed("deadman: teach targets stale",
                                   {"age_s": round(age, 4), "commands": self.sent,
                                    "caught_up_s": round(self.t_caught_up, 3)})
            if self.goal.timeout_s > 0 and r.now() - self.t_start > self.goal.timeout_s:
                raise ActionFailed("timeout", {"waited_s": round(r.now() - self.t_start, 3)})
            r.hold()
            return
        self.started = True
        q, stamp = latest
        meas = r.joints()
        # The shoulder and elbow (S0-E1) sweep the arm; the wrist alone turns at full speed
        # (the teacher's lead-in holds still while the mapper's fixed wrist is set). Caught up
        # when the arm is near the target, or when this goal's own commands are: an arm held
        # off its target by contact (a teacher's pose that reaches into the table) would
        # otherwise stay at the catch-up speed for the whole demonstration.
        prev = r.last_command
        if not self.caught_up and (
                self._near(q, meas)
                or (self.sent and prev is not None and self._near(q, prev.positions_sent))):
            self._mark_caught_up()
        fraction = 1.0 if self.caught_up else s.follow_catch_up_fraction
        if prev is not None and prev.table_margin < TABLE_NEAR_M:
            fraction *= s.follow_near_table_fraction
        cmd = r.send(q, stamp, fraction, above_table=True)
        if (not self.caught_up and any(why.startswith("table:") for why in cmd.reasons)
                and self._near(cmd.positions_sent, meas)):
            # The table guard keeps the arm from the target: it is as near as it may come.
            self._mark_caught_up()
        self.sent += 1
        self.sent_stamp = stamp
        if cmd.held:
            # The safety layer refused the target (non-finite, wrong shape, clock jump): a
            # fault, so stop following rather than wait for a better one.
            raise ActionFailed(f"target refused: {'; '.join(cmd.reasons)}",
                               {"commands": self.sent})


class Actions:
    """Runs goals one at a time on a :class:`RobotIO`; keeps :class:`Memory` between them."""

    def __init__(self, robot: RobotIO, settings: ActionSettings,
                 log: Callable[[str], None] | None = None) -> None:
        self.robot = robot
        self.s = settings
        self.memory = Memory()
        self.log = log or (lambda _msg: None)
        self._deadline = math.inf
        self._follower: _Follower | None = None  # the running follow goal's stepper
        rest = ik.neutral_down(settings.arm)
        self.rest = rest
        self.rest_yaw = ik.hand_yaw(ik.fk_hand(settings.arm, rest)[:3, :3])
        self.home_q = np.array(settings.home, dtype=float) if settings.home else rest
        self._table: dict[str, Callable[[dict[str, float]], Awaitable[dict[str, float]]]] = {
            "locate": self.locate, "approach": self.approach, "descend": self.descend,
            "grasp": self.grasp, "lift": self.lift, "transport": self.transport,
            "align": self.align, "insert": self.insert, "release": self.release,
            "retreat": self.retreat, "home": self.home, "hold": self.hold,
        }

    # ---- running goals
    async def run(self, goal: ExecutorGoal, mapped: Callable[[], tuple[np.ndarray, float] | None]
                  | None = None) -> ActionResult:
        """Run one goal to its end; never raises (except cancellation). On any failure the
        arm is held. ``mapped`` gives the latest teach target (q, stamp) for follow mode."""
        r = self.robot
        r.restart_clock()
        t0 = r.now()
        r.peak_press = 0.0
        wall0 = time.monotonic()
        try:
            while True:  # a fresh joint state before anything moves
                try:
                    await r.tick()
                    break
                except RobotFault:
                    if goal.action != "follow":
                        raise
                    # Follow is a standing goal, often asked for while the robot (bridge)
                    # is still starting: wait for its joint states rather than fault.
            t0 = r.now()
            self._deadline = t0 + goal.timeout_s if goal.timeout_s > 0 else math.inf
            if goal.action == "follow":
                detail = await self.follow(goal, mapped or (lambda: None))
            elif goal.action == "stop":
                r.hold()
                detail = {}
            elif goal.action in self._table:
                detail = await self._table[goal.action](goal.params)
            else:
                raise ActionFailed(f"unsupported action {goal.action!r}")
            success, cause = True, ""
        except ActionFailed as err:
            r.hold()
            success, cause, detail = False, err.cause, err.detail
        except RobotFault as err:
            r.hold()
            success, cause, detail = False, f"fault: {err}", {}
        except asyncio.CancelledError:
            r.hold()
            raise
        detail = dict(detail)
        detail.setdefault("duration_s", round(r.now() - t0, 4))
        detail.setdefault("wall_s", round(time.monotonic() - wall0, 4))
        detail.setdefault("peak_force_n", round(r.peak_press, 3))
        return ActionResult(success, cause, detail)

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

    # ---- motion primitives
    async def _run_plan(self, times: np.ndarray, q: np.ndarray, *, settle: bool = True) -> None:
        """Stream a joint plan at the command rate, then wait to arrive at its end."""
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

    async def move_joints(self, q_goal: np.ndarray) -> float:
        """Min-jerk joint move to ``q_goal``; returns its duration (s)."""
        q0 = self.robot.q()
        duration = max(motions.min_jerk_duration(q0, q_goal, self._joint_speed_fraction()),
                       self.s.min_move_s)
        times, q = motions.min_jerk(q0, q_goal, duration, self.robot.period)
        await self._run_plan(times, q)
        return duration

    def _solve(self, tcp: np.ndarray, yaw: float, seed: np.ndarray | None = None) -> np.ndarray:
        hand = np.asarray(tcp, dtype=float) + np.array([0.0, 0.0, self.s.tcp_offset])
        res = ik.solve_down(self.s.arm, hand, yaw, self.rest if seed is None else seed,
                            q_rest=self.rest)
        if not res.ok:
            raise ActionFailed(f"unreachable: {res.reason}",
                               {"x": round(float(tcp[0]), 4), "y": round(float(tcp[1]), 4),
                                "z": round(float(tcp[2]), 4)})
        return res.q

    async def line_to(self, tcp_to: np.ndarray, yaw: float, speed: float) -> float:
        """Straight TCP line from where it is now, gripper down at ``yaw``; returns duration."""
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
        # The line's first point may differ from the arm (a yaw change): go there first.
        if np.abs(plan.q[0] - r.q()).max() > PREMOVE_TOL:
            await self.move_joints(plan.q[0])
        await self._run_plan(plan.times, plan.q)
        return float(plan.times[-1])

    # ---- perception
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

    async def _await_objects(self, labels: tuple[str, ...], wait: float,
                             since: float | None = None) -> dict[str, ObjectDetection]:
        t_end = self.robot.now() + wait
        while True:
            objs = self._fresh(since)
            if all(lbl in objs for lbl in labels):
                return objs
            if self.robot.now() > t_end:
                missing = [lbl for lbl in labels if lbl not in objs]
                raise ActionFailed(f"object not found: {', '.join(missing)}",
                                   {"waited_s": round(wait, 3)})
            await self._tick()
            self.robot.hold()

    def _block_z(self, det: ObjectDetection) -> float:
        return self.s.block_on_table_z if self.s.trust_table_height else float(det.position[2])

    def _grasp_tcp(self, a: ObjectDetection) -> np.ndarray:
        return np.array([a.position[0], a.position[1], self._block_z(a) + self.s.grasp_offset_z])

    # ---- follow mode
    async def follow(self, goal: ExecutorGoal,
                     mapped: Callable[[], tuple[np.ndarray, float] | None]) -> dict[str, float]:
        """Forward teach targets through safety until cancelled. The goal's timeout bounds the
        wait for the first fresh target only (teaching lasts as long as it lasts). Once
        following, a stale target holds the arm and ends the goal: a fault, not resumed alone.

        Each joint state is one :meth:`_Follower.step`. A robot that runs its state hook (the
        node: on the receiving thread, as the state is taken) steps it there; this coroutine
        then only watches for the end, a failed step or joint states lost, and the loop is
        not woken per state. For a robot without the hook it steps here, per state."""
        r = self.robot
        self._deadline = math.inf
        follower = _Follower(self, goal, mapped)
        r.state_hook = follower.on_state
        self._follower = follower
        try:
            while True:
                try:
                    if follower.stepped:
                        await follower.watch(r.settings.state_timeout_s, r.states_lost)
                    await r.wait_state()
                except RobotFault:
                    if follower.started:
                        raise  # states lost while following: a fault
                    # A follow asked for before the robot publishes (or one that went before
                    # the teacher came): wait for it.
                    follower.stepped = False
                    continue
                if follower.failure is not None:
                    raise follower.failure
                if not follower.stepped:
                    follower.step()
        finally:
            r.state_hook = None
            self._follower = None

    def target_arrived(self) -> None:
        """A new teach target is in (call where it was stored, as for the state hook): a
        follow goal whose robot runs the state hook sends it now if the latest joint state
        has not been used for a command yet, rather than on the next state (0-10 ms
        later)."""
        follower = self._follower
        if follower is not None:
            follower.on_target()

    # ---- Algorithm 1
    async def locate(self, params: dict[str, float]) -> dict[str, float]:
        """Both blocks in the latest detections; remembers them for the steps that follow."""
        objs = await self._await_objects((A, B), params.get("wait_s", self.s.locate_wait_s))
        for label in (A, B):
            if not self._on_table(objs[label]):
                raise ActionFailed(f"object not found: {label} not on the table",
                                   {"z": round(objs[label].position[2], 4)})
        m = self.memory
        (m.a, m.b), frames = await self._averaged((A, B), objs)
        m.holding = False
        m.insert_xy = m.place_xy = None
        m.a_in_hand = np.zeros(3)
        return {"a_x": m.a.position[0], "a_y": m.a.position[1], "a_z": m.a.position[2],
                "a_yaw": m.a.yaw, "b_x": m.b.position[0], "b_y": m.b.position[1],
                "b_z": m.b.position[2], "b_yaw": m.b.yaw,
                "a_frames": float(frames[A]), "b_frames": float(frames[B])}

    def _on_table(self, det: ObjectDetection | None) -> bool:
        """A detection that can be a block standing on the table (the red arm seen as "A"
        half a metre up, say, is not)."""
        return det is not None and abs(det.position[2] - self.s.block_on_table_z) <= \
            self.s.detection_z_tolerance

    async def _averaged(self, labels: tuple[str, ...], first: dict[str, ObjectDetection]
                        ) -> tuple[list[ObjectDetection], dict[str, int]]:
        """Each label's detections over locate_average_s (robot time, new frames only,
        plausible ones only, starting with ``first``) merged into one by
        :func:`motions.mean_detection`, and how many frames each merged; the arm holds
        meanwhile."""
        r = self.robot
        seen = {lbl: [first[lbl]] for lbl in labels}
        stamp = d[0] if (d := r.detections()) is not None else -math.inf
        t_end = r.now() + self.s.locate_average_s
        while r.now() < t_end:
            await self._tick()
            r.hold()
            d = r.detections()
            if d is None or d[0] <= stamp:
                continue
            stamp = d[0]
            for lbl in labels:
                det = self._fresh().get(lbl)
                if self._on_table(det):
                    assert det is not None
                    seen[lbl].append(det)
        out = []
        for lbl in labels:
            dets = seen[lbl]
            pos, yaw = motions.mean_detection(np.array([x.position for x in dets]),
                                              np.array([x.yaw for x in dets]))
            out.append(ObjectDetection(label=lbl, position=pos.tolist(), yaw=yaw,
                                       pixel=dets[-1].pixel, area_px=dets[-1].area_px,
                                       confidence=float(np.mean([x.confidence for x in dets]))))
        return out, {lbl: len(seen[lbl]) for lbl in labels}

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

    async def approach(self, params: dict[str, float]) -> dict[str, float]:
        """Open the gripper and go to APPROACH_HEIGHT above A, pointing down at A's yaw."""
        r = self.robot
        a = self._refresh(A)
        known = self.memory.a
        if known is None or np.linalg.norm(np.subtract(a.position, known.position)) > MOVED:
            # A moved since locate (or was never located): average its new place afresh.
            a = (await self._averaged((A,), {A: a}))[0][0]
        else:
            a = known  # still where locate's average put it
        self.memory.a = a
        yaw = ik.symmetric_yaw(a.yaw, self.rest_yaw)
        above = self._grasp_tcp(a)
        above[2] = self.s.table_z + self.s.approach_height
        q_goal = self._solve(above, yaw)
        # Coming back from low down at the block (a grasp retry): straight up first, so the
        # fingers do not sweep the block sideways.
        hand = ik.fk_hand(self.s.arm, r.q())
        tcp = r.tcp()
        if (tcp[2] < above[2] - 0.05 and np.linalg.norm(tcp[:2] - above[:2]) < 0.1
                and ik.down_angle(hand[:3, :3]) < math.radians(10)):
            r.gripper("open")
            up = r.tcp()
            up[2] = above[2]
            await self.line_to(up, r.hand_yaw(), self.s.line_speed)
        r.gripper("open")
        self.memory.holding = False
        duration = await self.move_joints(q_goal)
        err = float(np.linalg.norm(r.tcp() - above))
        return {"move_s": round(duration, 3), "tcp_error_mm": _mm(err), "yaw": yaw}

    async def descend(self, params: dict[str, float]) -> dict[str, float]:
        """Straight down to the grasp height over A (gripper open)."""
        r = self.robot
        a = self.memory.a or self._refresh(A)
        target = self._grasp_tcp(a)
        yaw = ik.symmetric_yaw(a.yaw, r.hand_yaw())
        duration = await self.line_to(target, yaw, self.s.descend_speed)
        err = float(np.linalg.norm(r.tcp() - target))
        return {"move_s": round(duration, 3), "tcp_error_mm": _mm(err)}

    async def grasp(self, params: dict[str, float]) -> dict[str, float]:
        """Close, wait, and check the fingers: not fully closed (and not blocked) = holding."""
        r = self.robot
        # Close as a ramp of the opening, not in one go: fingers slammed shut bite into the
        # brick and pop it up against the palm (or spike the wrist force) in the simulator.
        start = r.opening() if math.isfinite(r.opening()) else self.s.grasp_max_opening
        t0 = r.now()
        while (k := (r.now() - t0) / self.s.grasp_close_s) < 1.0:
            r.gripper("position", max(start * (1.0 - k), 0.0))
            await self._tick()
            r.hold()
        r.gripper("close")
        await self._wait(params.get("settle_s", self.s.grasp_settle_s))
        opening = r.opening()
        detail = {"opening_mm": _mm(opening)}
        if not math.isfinite(opening):
            raise ActionFailed("grasp failed: no finger reading", detail)
        if opening < self.s.grasp_min_opening:
            raise ActionFailed("grasp failed: fingers closed on nothing", detail)
        if opening > self.s.grasp_max_opening:
            raise ActionFailed("grasp failed: fingers did not close", detail)
        m = self.memory
        m.holding = True
        m.grasp_yaw = r.hand_yaw()
        m.a_in_hand = np.zeros(3)
        if m.a is not None:
            m.yaw_in_hand = ik.wrap_angle(2 * (m.a.yaw - m.grasp_yaw)) / 2  # mod pi
            # Where A sits in the hand: from A as located, except across the fingers
            # (hand y), where closing centres it.
            rot = ik.fk_hand(self.s.arm, r.q())[:3, :3]
            off = rot.T @ (np.asarray(m.a.position) - r.tcp())
            m.a_in_hand = np.array([off[0], 0.0, off[2]])
            detail["a_in_hand_x_mm"] = _mm(off[0])
        return detail

    def _a_offset(self, yaw: float) -> np.ndarray:
        """A's xy from the TCP for a hand pointing down at ``yaw`` (the in-hand estimate)."""
        return (ik.down_rotation(yaw) @ self.memory.a_in_hand)[:2]

    def _check_holding(self, when: str) -> float:
        opening = self.robot.opening()
        if not (math.isfinite(opening) and opening >= self.s.grasp_min_opening):
            self.memory.holding = False
            raise ActionFailed(f"grasp failed: lost the block {when}", {"opening_mm": _mm(opening)})
        return opening

    async def lift(self, params: dict[str, float]) -> dict[str, float]:
        """Straight up by lift_height, then check the block is still between the fingers."""
        r = self.robot
        target = r.tcp()
        target[2] += params.get("height", self.s.lift_height)
        duration = await self.line_to(target, r.hand_yaw(), self.s.line_speed)
        opening = self._check_holding("during lift")
        return {"move_s": round(duration, 3), "opening_mm": _mm(opening)}

    def _above_b_tcp(self, b: ObjectDetection, gap: float) -> np.ndarray:
        """TCP that puts A's underside ``gap`` above B's stud tops (A assumed centred)."""
        s = self.s
        a_centre = self._block_z(b) + s.block_height + s.stud_height + gap
        return np.array([b.position[0], b.position[1], a_centre + s.grasp_offset_z])

    def _place_yaw(self, b: ObjectDetection) -> float:
        """Hand yaw that turns the held A parallel to B, the short way from now."""
        return ik.symmetric_yaw(b.yaw - self.memory.yaw_in_hand, self.robot.hand_yaw())

    async def transport(self, params: dict[str, float]) -> dict[str, float]:
        """Carry A above B: the learned trajectory retargeted from the actual post-grasp joints
        to the IK solution above B, or a min-jerk joint move when none was received."""
        r = self.robot
        # B as located, before the arm came into the camera's view (it may hide part of B).
        b = self.memory.b or self._refresh(B)
        self.memory.b = b
        yaw = self._place_yaw(b)
        goal_tcp = self._above_b_tcp(b, self.s.place_clearance)
        goal_tcp[:2] -= self._a_offset(yaw)  # so that A, not the TCP, ends over B
        self.memory.place_xy = goal_tcp[:2].copy()
        q_now = r.q()
        q_goal = self._solve(goal_tcp, yaw, seed=q_now)
        detail: dict[str, float] = {"used_learned_trajectory": 0.0}
        traj = r.trajectory()
        plan = None
        if traj is not None:
            learned = self._arm4(traj)
            if learned is None:
                self.log("transport: trajectory lacks this arm's S0, S1, E0, E1; min-jerk instead")
            else:
                times = traj.times.numpy().astype(float)
                plan = await asyncio.to_thread(
                    motions.transport_plan, self.s.arm, learned, times, q_now, q_goal, yaw,
                    speed_fraction=self._joint_speed_fraction())
                if not plan.ok:
                    self.log(f"transport: learned trajectory refused ({plan.reason}); min-jerk")
                    detail["learned_refused"] = 1.0
                    plan = None
        if plan is not None:
            detail["used_learned_trajectory"] = 1.0
            learned_s = float(traj.times.numpy()[-1] - traj.times.numpy()[0])
            detail["learned_s"] = round(learned_s, 3)
            # Plans are sampled by time; the learned one starts at the grasp configuration.
            if np.abs(plan.q[0] - r.q()).max() > PREMOVE_TOL:
                await self.move_joints(plan.q[0])
            await self._run_plan(plan.times, plan.q)
            detail["move_s"] = round(float(plan.times[-1]), 3)
            path = plan.q
        else:
            detail["move_s"] = round(await self.move_joints(q_goal), 3)
            path = None
        # Lowest point of A on the way, over B's stud tops (a path that sags is reported).
        if path is not None:
            z_min = float((ik.fk_hand(self.s.arm, path)[:, 2, 3]).min()) - self.s.tcp_offset
            detail["min_tcp_z"] = round(z_min, 4)
        self._check_holding("during transport")
        detail["tcp_error_mm"] = _mm(float(np.linalg.norm(r.tcp() - goal_tcp)))
        return detail

    def _arm4(self, traj: Trajectory) -> np.ndarray | None:
        names = [f"{self.s.arm}_{j}" for j in ("s0", "s1", "e0", "e1")]
        if traj.arm != self.s.arm or not all(n in traj.joint_names for n in names):
            return None
        cols = [traj.joint_names.index(n) for n in names]
        return traj.means.numpy()[:, cols].astype(float)

    async def _held_a_xy(self, yaw: float) -> tuple[np.ndarray, bool]:
        """A's xy while held: a new detection within align_detection_gate of where the grasp
        says it is, else that estimate (the gripper hides much of a held block from the head
        camera, and the red arm around it can pass for it)."""
        r = self.robot
        t_end = r.now() + self.s.align_wait_s
        since = r.now()
        while True:
            await self._tick()
            r.hold()
            # From the arm as it is now (it settles while we wait), not as the move ended.
            estimate = r.tcp()[:2] + self._a_offset(yaw)
            det = self._fresh(since).get(A)
            if det is not None:
                xy = np.asarray(det.position[:2], dtype=float)
                z_est = r.tcp()[2] - self.s.grasp_offset_z
                if (np.linalg.norm(xy - estimate) <= self.s.align_detection_gate
                        and abs(det.position[2] - z_est) <= self.s.detection_z_tolerance):
                    return xy, True
            if r.now() > t_end:
                return estimate, False

    async def _b_xy(self) -> np.ndarray:
        b = self.memory.b or self._refresh(B)
        if self.s.align_fresh_b:
            fresh = self._fresh(self.robot.now()).get(B)
            if self._on_table(fresh):
                assert fresh is not None
                return np.asarray(fresh.position[:2], dtype=float)
        return np.asarray(b.position[:2], dtype=float)

    async def align(self, params: dict[str, float]) -> dict[str, float]:
        """Correct the last centimetres from the perceived A (in the hand) - B offset, and go
        down to just above B's studs."""
        r = self.robot
        b_mem = self.memory.b or self._refresh(B)
        yaw = self._place_yaw(b_mem)
        target = self._above_b_tcp(b_mem, self.s.pre_insert_gap)
        # Correct from where transport aimed, not from where the arm happens to be.
        target[:2] = (self.memory.place_xy if self.memory.place_xy is not None
                      else r.tcp()[:2])
        first = None
        residual = math.nan
        total = np.zeros(2)
        seen = 0
        for k in range(self.s.align_iterations + 1):
            a_xy, a_seen = await self._held_a_xy(yaw)
            seen += a_seen
            b_xy = await self._b_xy()
            residual = float(np.linalg.norm(b_xy - a_xy))
            if first is None:
                first = residual
            if residual <= self.s.align_tolerance or k == self.s.align_iterations:
                break  # aligned, or the last round only measures what is left
            corr = motions.align_correction(a_xy, b_xy, target,
                                            max_correction=self.s.align_max_correction)
            if not corr.ok:
                raise ActionFailed(f"alignment refused: {corr.reason}",
                                   {"alignment_error_mm": _mm(residual)})
            target = corr.target
            total += corr.offset
            await self.line_to(target, yaw, self.s.fine_speed)
        # Down to the pre-insert height at the corrected xy (if the loop did not go there).
        if np.linalg.norm(r.tcp() - target) > 5e-4:
            await self.line_to(target, yaw, self.s.fine_speed)
        self.memory.insert_xy = target[:2].copy()
        return {"alignment_error_mm": _mm(residual), "initial_offset_mm": _mm(first or 0.0),
                "correction_x_mm": _mm(total[0]), "correction_y_mm": _mm(total[1]),
                "a_detections": float(seen)}

    async def _press(self, xy: np.ndarray, yaw: float, seated_tcp_z: float | None
                     ) -> tuple[motions.InsertDecision, dict[str, float], np.ndarray, float]:
        """One guarded press at TCP ``xy``: the decision, numbers, where the contact is (xy
        from the hand axis on A's underside, m, from the wrist wrench) and how it twists A
        about the press axis (N m).

        The target streams down at insert_speed to just above B's stud tops, then at
        insert_slow_speed (tapered with the force once touching) to the seat; each step is in
        proportion to the robot time since the last update (a steady speed however irregular
        the updates are) and capped at insert_step (a stalled update is not made up in one
        jump). At the end it eases off to the measured height."""
        r = self.robot
        s = self.s
        await self._tick()
        r.press_force_since()  # the window starts with this press
        # The wrench in free air (A held above B): what the contact adds is the difference.
        ep0 = r.endpoint()
        free = (np.zeros(3), np.zeros(3)) if ep0 is None else \
            (np.asarray(ep0.force, dtype=float), np.asarray(ep0.torque, dtype=float))
        gi = motions.GuardedInsert.start(float(r.tcp()[2]), r.now(), s.insert_config())
        q_seed = q_last = r.q()
        touched = False
        lever = np.zeros(2)
        twist = 0.0  # N m about the press axis at the end (what the contact twists A by)
        t_last = r.now()
        while True:
            force = r.press_force_since()  # peaks between updates count
            z = float(r.tcp()[2])
            lead = gi.target_z - z
            touched = touched or force >= s.insert_contact_n
            # Slowly from just above B's stud tops down to the seat: A meets the studs (when a
            # little off, their tops) or B's top face there, and meeting them fast is a spike.
            near = seated_tcp_z is not None and \
                -s.insert_slow_zone < z - seated_tcp_z < s.stud_height + s.insert_slow_zone
            speed = s.insert_slow_speed if touched or near else s.insert_speed
            if touched:
                # Slower the closer the force is to the threshold, so that the last step
                # before "seated" adds little: the overshoot is the force rate times the
                # reaction time (one command period plus the transport).
                left = (s.insert_force_n - force) / max(s.insert_force_n - s.insert_contact_n, 1e-6)
                speed *= min(max(left, s.insert_min_speed_fraction), 1.0)
            step = min(max(speed * (r.now() - t_last), 1e-7), s.insert_step)
            t_last = r.now()
            gi = replace(gi, config=replace(gi.config, step=step))
            gi, dec = gi.update(z, force, r.now())
            target = np.array([xy[0], xy[1], dec.target_z])
            res = ik.solve_down(s.arm, target + [0.0, 0.0, s.tcp_offset], yaw, q_seed,
                                q_rest=q_seed, config=PRESS_IK)
            if not res.ok:
                raise ActionFailed(f"unreachable: press target: {res.reason}")
            q_seed = res.q
            if dec.terminal:
                ep = r.endpoint()
                if ep is not None:
                    # The contact is on A's underside, below the hand-frame origin the
                    # wrench is measured about.
                    plane = -(s.tcp_offset + s.grasp_offset_z + s.block_height / 2)
                    at = motions.contact_point(np.asarray(ep.force) - free[0],
                                               np.asarray(ep.torque) - free[1], plane)
                    lever = np.zeros(2) if at is None else at
                    twist = float(ep.torque[2] - free[1][2])
                break
            r.send(res.q)
            q_last = res.q
            # Goals insert_command_period_s apart (robot time): the robot estimates a streamed
            # goal's speed from the spacing of arrivals, and goals that pile up while it is
            # busy (a camera render) arrive together and make the target jump. Fewer, wider
            # spaced goals pile up less.
            t_next = r.now() + s.insert_command_period_s - 0.25 * r.period
            await self._tick()
            while r.now() < t_next:
                await self._tick()
        # Ease off to the measured height, then watch a moment so that a peak still on its
        # way is counted.
        t0 = r.now()
        while (k := (r.now() - t0) / s.insert_relax_s) < 1.0:
            r.send(q_last + k * (q_seed - q_last))
            await self._tick()
        r.send(q_seed)
        await self._wait(0.1)
        z_end = float(r.tcp()[2])
        detail = {"travel_mm": _mm(gi.z_start - z_end), "force_n": round(force, 3),
                  "lead_mm": _mm(-lead), "twist_nm": round(twist, 4)}
        if seated_tcp_z is not None:
            detail["seat_height_error_mm"] = _mm(z_end - seated_tcp_z)
        return dec, detail, lever, twist

    def _search_steps(self, lever: np.ndarray) -> list[np.ndarray]:
        """Which ways to shift A after it landed on B's studs, best first: towards the rim
        that touched (the wrist wrench says where the press force acts), along B's axis that
        rim is across, then along B's other axis (towards the contact's side of it, then
        away), each by insert_search_step. None when the contact is too central to tell."""
        b = self.memory.b
        yaw = 0.0 if b is None else b.yaw
        c, si = math.cos(yaw), math.sin(yaw)
        along = np.array([c * lever[0] + si * lever[1], -si * lever[0] + c * lever[1]])
        # Normalised by the half sizes (60 x 30 mm brick): an end wall is 30 mm out, a side 15.
        score = np.abs(along) / np.array([0.03, 0.015])
        if score.max() < 0.25:
            return []
        first = int(np.argmax(score))
        other = 1 - first
        side = math.copysign(1.0, along[other]) if along[other] != 0 else 1.0
        steps_b = [(first, math.copysign(1.0, along[first])), (other, side), (other, -side)]
        out = []
        for axis, sign in steps_b:
            step_b = np.zeros(2)
            step_b[axis] = sign * self.s.insert_search_step
            out.append(np.array([c * step_b[0] - si * step_b[1], si * step_b[0] + c * step_b[1]]))
        return out

    async def insert(self, params: dict[str, float]) -> dict[str, float]:
        """Guarded press: small steps down until the press force reaches the threshold; abort
        above the limit, on a timeout or after too much travel; then check the height. A
        press that stops high (A on B's stud tops) backs off, shifts A towards the touching
        rim (or, when the contact says nothing new about where it is, turns A the way the
        contact twists it) and presses again, up to insert_search_attempts times, never
        twice at the same place."""
        r = self.robot
        s = self.s
        xy = (self.memory.insert_xy if self.memory.insert_xy is not None
              else r.tcp()[:2]).copy()
        yaw = r.hand_yaw()
        b = self.memory.b
        seated_tcp_z = (None if b is None else
                        self._block_z(b) + s.block_height + s.grasp_offset_z)
        xy0, yaw0 = xy.copy(), yaw
        tried = [(xy.copy(), yaw)]
        for attempt in range(s.insert_search_attempts + 1):
            dec, detail, lever, twist = await self._press(xy, yaw, seated_tcp_z)
            detail.update(peak_force_n=round(r.peak_press, 3), attempts=float(attempt + 1),
                          search_x_mm=_mm(xy[0] - xy0[0]), search_y_mm=_mm(xy[1] - xy0[1]),
                          search_yaw_deg=round(math.degrees(math.remainder(yaw - yaw0, math.tau)), 2))
            if dec.outcome == "force_limit":
                raise ActionFailed("force limit", detail)
            if dec.outcome != "seated":
                cause = {"timeout": "timeout", "travel_limit": "insert missed: no contact force",
                         "fault": "fault: bad force or position reading"}[dec.outcome]
                raise ActionFailed(cause, detail)
            high = seated_tcp_z is not None and \
                detail["seat_height_error_mm"] * 1e-3 > s.seat_tolerance
            if not high:
                self.memory.insert_xy = xy
                return detail
            detail["contact_x_mm"], detail["contact_y_mm"] = _mm(lever[0]), _mm(lever[1])
            nxt = None if attempt == s.insert_search_attempts else \
                self._search_next(xy, yaw, yaw0, lever, twist, tried)
            if nxt is None:
                break
            self.log(f"insert: stopped {detail['seat_height_error_mm']:.1f} mm high, contact "
                     f"at {np.round(lever * 1e3, 1).tolist()} mm, twist {twist:.4f} N m: "
                     f"shifting {np.round((nxt[0] - xy) * 1e3, 2).tolist()} mm, turning "
                     f"{math.degrees(nxt[1] - yaw):.1f} deg")
            # Back off, move, and press again from just above the stud tops.
            up = r.tcp()
            up[2] += s.insert_search_lift
            if seated_tcp_z is not None:  # clear the stud tops even if A went part way in
                up[2] = max(up[2], seated_tcp_z + s.stud_height + s.insert_search_lift)
            await self.line_to(up, yaw, s.fine_speed)
            xy, yaw = nxt
            tried.append((xy.copy(), yaw))
            await self.line_to(np.array([xy[0], xy[1], up[2]]), yaw, s.fine_speed)
        raise ActionFailed("not seated: stopped high (misaligned?)", detail)

    def _search_next(self, xy: np.ndarray, yaw: float, yaw0: float, lever: np.ndarray,
                     twist: float, tried: list[tuple[np.ndarray, float]]
                     ) -> tuple[np.ndarray, float] | None:
        """Where to press next (after a twist of insert_search_twist_nm or more: the turns
        first): a shift towards the touching rim, else across the other axis
        (a shift back to where A already stopped high says the error is not along the
        first), else (a contact too central to tell, or every shift tried) A turned by
        insert_search_yaw the way the contact twists it (from where it is, so two turns the
        same way add up, at most twice insert_search_yaw from the aligned ``yaw0``), then
        one step either way from ``yaw0``, then ``yaw0``; None when every candidate was
        tried."""
        s = self.s

        def new(c: tuple[np.ndarray, float]) -> bool:
            return all(np.linalg.norm(c[0] - t[0]) > 0.4 * s.insert_search_step or
                       abs(math.remainder(c[1] - t[1], math.tau)) > 0.4 * s.insert_search_yaw
                       for t in tried)

        shifts = [(xy + step, yaw) for step in self._search_steps(lever)]
        first = math.copysign(s.insert_search_yaw, twist) if twist != 0 else s.insert_search_yaw
        turns = [(xy.copy(), yaw + first), (xy.copy(), yaw0 + first), (xy.copy(), yaw0 - first),
                 (xy.copy(), yaw0)]
        # At most two turns from the aligned yaw (the grasp can leave A a few degrees off).
        turns = [c for c in turns if abs(math.remainder(c[1] - yaw0, math.tau))
                 <= 2 * s.insert_search_yaw + 1e-9]
        # A strong twist: A is turned on B (the studs push it back), whatever the lever says.
        candidates = turns + shifts if abs(twist) >= s.insert_search_twist_nm else shifts + turns
        return next((c for c in candidates if new(c)), None)

    async def release(self, params: dict[str, float]) -> dict[str, float]:
        """Open the gripper (a ramp of the opening, like the close: snapping the fingers off a
        pressed-in block kicks the wrist) and wait for the fingers."""
        r = self.robot
        start = r.opening() if math.isfinite(r.opening()) else 0.0
        end = max(self.s.grasp_max_opening, start)
        t0 = r.now()
        while (k := (r.now() - t0) / self.s.grasp_close_s) < 1.0:
            r.gripper("position", start + k * (end - start))
            await self._tick()
            r.hold()
        r.gripper("open")
        await self._wait(params.get("settle_s", self.s.release_settle_s))
        self.memory.holding = False
        return {"opening_mm": _mm(r.opening())}

    async def retreat(self, params: dict[str, float]) -> dict[str, float]:
        """Straight up by retreat_height."""
        r = self.robot
        target = r.tcp()
        target[2] += params.get("height", self.s.retreat_height)
        duration = await self.line_to(target, r.hand_yaw(), self.s.line_speed)
        return {"move_s": round(duration, 3)}

    async def home(self, params: dict[str, float]) -> dict[str, float]:
        """Min-jerk joint move to the home posture."""
        return {"move_s": round(await self.move_joints(self.home_q), 3)}

    async def hold(self, params: dict[str, float]) -> dict[str, float]:
        """Hold still for a while (the seated dwell, or a standing hold), reporting the force."""
        await self._wait(params.get("duration_s", self.s.hold_dwell_s))
        return {"force_n": round(self.robot.press_force(), 3)}

