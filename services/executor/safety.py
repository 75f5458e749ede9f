"""The safety layer between every joint target and the robot (pure: arrays in, arrays out).

In the style of lerobot's ``ensure_safe_goal_position``: each guard is a small pure function
that returns what it would send plus what it changed, tested on its own, and
:func:`make_safe_command` chains them in one documented order. Teaching (forwarding the
mapper) and reproduction both go through it, so there is one definition of "safe".

Times are seconds (float) on the message clock; positions are radians, one entry per joint.
Guarantees of :func:`make_safe_command` (property-tested): the output is finite, inside the
position limits, within ``max_speed * dt`` of the last sent command and never NaN; when it
cannot find a safe output it holds.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from protocol.arrays import finite_array
from protocol.baxter import JOINT_SUFFIXES, LOWER, MAX_SPEED, UPPER
from protocol.workcell import FINGERTIP_Z, TABLE_X, TABLE_Y, TABLE_Z

N_JOINTS = 7


def _frozen(a: np.ndarray | None) -> np.ndarray | None:
    """A read-only float copy, so immutable records really are immutable (an array that
    already is one, read-only and owning its memory, is kept: the state is rebuilt on every
    joint state and every command)."""
    if a is None:
        return None
    if (type(a) is np.ndarray and a.dtype == np.float64 and not a.flags.writeable
            and a.flags.owndata):
        return a
    out = np.array(a, dtype=float, copy=True)
    out.flags.writeable = False
    return out


def _clip(q: np.ndarray, lower: np.ndarray | float, upper: np.ndarray | float) -> np.ndarray:
    """np.clip without its Python-level wrapper (NaN stays NaN, as there)."""
    return np.minimum(np.maximum(q, lower), upper)


@dataclass(frozen=True)
class SafetyLimits:
    """What the executor may send. Defaults are Baxter's own limits (protocol.baxter)."""

    # Position limits (rad); may be narrower than Baxter's, never wider.
    lower: np.ndarray = field(default_factory=lambda: LOWER.copy())
    upper: np.ndarray = field(default_factory=lambda: UPPER.copy())
    # Per-joint speed limit (rad/s): Baxter's 2 rad/s (shoulder, elbow) and 4 rad/s (wrist).
    max_speed: np.ndarray = field(default_factory=lambda: MAX_SPEED.copy())
    # Multiplies max_speed: 0.5 runs the robot at half its rated speed (0 < scale <= 1).
    speed_scale: float = 1.0
    # Largest distance (rad) a command may be from the measured position: catches a target
    # that jumps while the arm lags or was pushed away.
    max_step: float = 0.25
    # A target older than this (s) is stale: the sender stopped, so hold.
    deadman_timeout: float = 0.2
    # dt (s) assumed for the rate limit when nothing was sent yet (first command after start).
    nominal_dt: float = 0.01
    # The last sent command is the reference for holds and the rate limit only this long (s)
    # after it went out; older (or stamped after now: the robot clock restarted) the
    # measured position is, so a stale command can never drag the arm back.
    sent_valid_s: float = 1.0
    # Joint names used in reasons, in joint order.
    joint_names: tuple[str, ...] = JOINT_SUFFIXES

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "max_speed"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (N_JOINTS,) or not np.isfinite(a).all():
                raise ValueError(f"SafetyLimits.{name} must be 7 finite numbers")
            object.__setattr__(self, name, _frozen(a))
        if (self.lower < LOWER - 1e-12).any() or (self.upper > UPPER + 1e-12).any():
            raise ValueError("SafetyLimits: position limits may not exceed Baxter's")
        if not (self.lower < self.upper).all():
            raise ValueError("SafetyLimits: lower must be < upper for every joint")
        if not self.sent_valid_s >= self.deadman_timeout:
            raise ValueError("SafetyLimits: sent_valid_s must be >= deadman_timeout")
        if not (self.max_speed > 0).all() or (self.max_speed > MAX_SPEED + 1e-12).any():
            raise ValueError("SafetyLimits.max_speed must be in (0, Baxter's speed limit]")
        if not 0 < self.speed_scale <= 1:
            raise ValueError("SafetyLimits.speed_scale must be in (0, 1]")
        for name in ("max_step", "deadman_timeout", "nominal_dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"SafetyLimits.{name} must be a finite number > 0")
        if len(self.joint_names) != N_JOINTS:
            raise ValueError("SafetyLimits.joint_names must name 7 joints")

    @functools.cached_property
    def speed(self) -> np.ndarray:
        """The effective per-joint speed limit (rad/s): max_speed * speed_scale (read-only)."""
        return _frozen(self.max_speed * self.speed_scale)

    @classmethod
    def for_arm(cls, arm: str, **kwargs) -> SafetyLimits:
        """Limits whose reasons name the joints ``{arm}_s0 … {arm}_w2``."""
        return cls(joint_names=tuple(f"{arm}_{s}" for s in JOINT_SUFFIXES), **kwargs)


@dataclass(frozen=True)
class SafetyState:
    """What the safety layer remembers between commands (immutable; update with ``with_*``)."""

    last_sent: np.ndarray | None = None  # (7,) last command actually sent
    last_sent_stamp: float | None = None  # s, when it was sent
    measured: np.ndarray | None = None  # (7,) latest measured joint positions
    last_target_stamp: float | None = None  # s, stamp of the newest target received

    def __post_init__(self) -> None:
        for name in ("last_sent", "measured"):
            a = getattr(self, name)
            if a is not None:
                a = np.asarray(a, dtype=float)
                if a.shape != (N_JOINTS,):
                    raise ValueError(f"SafetyState.{name} must have shape (7,)")
                object.__setattr__(self, name, _frozen(a))

    # The updates construct directly rather than through dataclasses.replace (which inspects
    # the fields on every call): they run once or twice per command, 100 times a second.
    def with_measured(self, q: np.ndarray, target_stamp: float | None = None) -> SafetyState:
        """State after a joint-state message (and, with ``target_stamp``, a new target)."""
        stamp = self.last_target_stamp if target_stamp is None else target_stamp
        return SafetyState(self.last_sent, self.last_sent_stamp, q, stamp)

    def with_target_stamp(self, stamp: float) -> SafetyState:
        """State after a new target arrived (feeds the deadman)."""
        return SafetyState(self.last_sent, self.last_sent_stamp, self.measured, stamp)

    def with_sent(self, command: SafeCommand, now: float) -> SafetyState:
        """State after ``command`` went out at ``now`` (nothing changes if it sent nothing)."""
        if command.positions_sent is None:
            return self
        return SafetyState(command.positions_sent, now, self.measured, self.last_target_stamp)


@dataclass(frozen=True)
class SafeCommand:
    """What the safety layer decided: send ``positions_sent`` (None: send nothing at all)."""

    positions_sent: np.ndarray | None  # (7,), finite and within limits, or None
    clamped: np.ndarray  # (7,) bool: this joint differs from the requested target
    reasons: list[str]  # why anything was changed or held; empty when passed unchanged
    held: bool  # True: the target was not followed, the hold position was sent
    table_margin: float = math.inf  # m above the table keep-out (keep_above_table; inf: not checked or far)


_DEFAULT_LIMITS = SafetyLimits()


# --------------------------------------------------------------------------- guards


def refuse_non_finite(q: np.ndarray, names: tuple[str, ...] = JOINT_SUFFIXES) -> str | None:
    """A refusal naming the non-finite (NaN/inf) joints of ``q``, or None if all are finite."""
    q = np.asarray(q, dtype=float)
    if finite_array(q):
        return None
    bad = ~np.isfinite(q)
    joints = ", ".join(f"{names[i]}={q[i]}" for i in np.flatnonzero(bad))
    return f"refused: non-finite target ({joints})"


def clamp_to_limits(q: np.ndarray, lower: np.ndarray = LOWER,
                    upper: np.ndarray = UPPER) -> tuple[np.ndarray, np.ndarray]:
    """``q`` clipped into [lower, upper] and the mask of joints that were clipped."""
    q = np.asarray(q, dtype=float)
    out = _clip(q, lower, upper)
    return out, out != q


def limit_velocity(q_target: np.ndarray, q_prev_sent: np.ndarray, dt: float,
                   max_speed: np.ndarray = MAX_SPEED) -> tuple[np.ndarray, np.ndarray]:
    """``q_target`` moved no further than ``max_speed * dt`` from the last sent command, and
    the mask of joints that were slowed. dt <= 0 (or not finite) allows no motion at all."""
    q_target = np.asarray(q_target, dtype=float)
    q_prev = np.asarray(q_prev_sent, dtype=float)
    dt = dt if math.isfinite(dt) and dt > 0 else 0.0
    reach = np.asarray(max_speed, dtype=float) * dt
    out = _clip(q_target, q_prev - reach, q_prev + reach)
    return out, out != q_target


def limit_step(q_target: np.ndarray, q_current: np.ndarray,
               max_step: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``q_target`` moved no further than ``max_step`` from the measured ``q_current``, and
    the mask of joints that were limited."""
    q_target = np.asarray(q_target, dtype=float)
    q_cur = np.asarray(q_current, dtype=float)
    out = _clip(q_target, q_cur - max_step, q_cur + max_step)
    return out, out != q_target


def needs_catch_up(q_target: np.ndarray, q_measured: np.ndarray | None, engage: float) -> bool:
    """True when some joint of ``q_target`` is more than ``engage`` rad from the measured
    position (or nothing is measured): a follower that starts (or restarts) far from its
    leader closes the gap slowly rather than at full speed, since a straight joint-space
    sweep at full speed can go through the table."""
    if q_measured is None:
        return True
    diff = np.abs(np.asarray(q_target, dtype=float) - np.asarray(q_measured, dtype=float))
    return bool(not np.all(np.isfinite(diff)) or diff.max() > engage)


def deadman(last_target_stamp: float | None, now: float,
            timeout: float = 0.2) -> Literal["hold", "pass"]:
    """"hold" when no target arrived within ``timeout`` s (or never, or from the future by more
    than the timeout: a clock that jumped is not trusted either), else "pass"."""
    if last_target_stamp is None or not (math.isfinite(last_target_stamp)
                                         and math.isfinite(now)):
        return "hold"
    age = now - last_target_stamp
    return "pass" if -timeout <= age <= timeout else "hold"


# --------------------------------------------------------------------------- combined


def _finite_or_none(q: np.ndarray | None) -> np.ndarray | None:
    return q if q is not None and finite_array(q) else None


def _recent_sent(state: SafetyState, now: float, limits: SafetyLimits) -> np.ndarray | None:
    """The last sent command if it went out at most ``sent_valid_s`` ago on this clock.
    An older one (nothing sent for a while), or one stamped after ``now`` (the robot clock
    restarted: a new simulator, a rebooted robot) says nothing about where the arm is now;
    holding it or rate-limiting from it would slew the arm back to a stale posture."""
    if state.last_sent_stamp is None or not 0.0 <= now - state.last_sent_stamp <= limits.sent_valid_s:
        return None
    return _finite_or_none(state.last_sent)


def _hold(state: SafetyState, limits: SafetyLimits, reasons: list[str], now: float) -> SafeCommand:
    """Send the recent last sent position, else the (clamped) measured one, else nothing."""
    ref = _recent_sent(state, now, limits)
    if ref is None:
        ref = _finite_or_none(state.measured)
    if ref is None:
        reasons = [*reasons, "nothing to hold: no command sent and no valid joint state yet"]
        return SafeCommand(None, np.ones(N_JOINTS, bool), reasons, True)
    # Clamped as well: a measured position past a limit (or limits narrowed since the last
    # command) must not make the hold itself an out-of-limits command.
    return SafeCommand(_frozen(_clip(ref, limits.lower, limits.upper)),
                       np.ones(N_JOINTS, bool), reasons, True)


def make_hold_here(state: SafetyState, now: float, limits: SafetyLimits | None = None) -> SafeCommand:
    """Hold at the measured position (clamped), else as :func:`make_safe_command` holds.

    After a collision the last command lies inside whatever the arm hit: resending it, as an
    ordinary hold does, keeps the arm pressing on it with the servo's whole position error
    (100-140 N on the table in simulation). Holding where the arm is leaves only its own
    weight on the contact."""
    lim = limits or _DEFAULT_LIMITS
    q = _finite_or_none(state.measured)
    if q is None:
        return _hold(state, lim, ["hold here: no valid joint state, holding the last command"], now)
    return SafeCommand(_frozen(_clip(q, lim.lower, lim.upper)), np.ones(N_JOINTS, bool),
                       ["hold here: at the measured position"], True)


def _names(mask: np.ndarray, names: tuple[str, ...]) -> str:
    return ", ".join(names[i] for i in np.flatnonzero(mask))


def make_safe_command(target: np.ndarray | None, state: SafetyState, now: float,
                      limits: SafetyLimits | None = None,
                      speed_fraction: float = 1.0) -> SafeCommand:
    """The command to send for ``target`` at time ``now``.

    Order (each stage sees the previous stage's output):

    1. deadman: no target, or the newest target older than ``deadman_timeout`` -> hold;
    2. shape and finiteness: a target that is not 7 finite numbers -> hold, naming the joints;
    3. position limits: clamp into [lower, upper];
    4. step limit: at most ``max_step`` from the measured position (skipped without one);
    5. velocity limit: at most ``speed * speed_fraction * dt`` from the last sent command
       (``speed_fraction`` in (0, 1] only ever slows: a follower catching up), dt since it was sent,
       capped at ``deadman_timeout`` (after a pause motion restarts gently); with nothing sent
       within ``sent_valid_s`` (or a restarted robot clock) the measured position and
       ``nominal_dt`` are used, so motion restarts from where the arm is;
    6. position limits again: a reference outside the limits (measured past a limit) may not
       drag the command out; clipping towards the limits only shortens the move;
    7. a final finiteness check (cannot fail after 2-6; kept as the last line of defence).

    Hold = send the last sent command if recent, else the measured position (either clamped
    into the limits), else nothing
    (``positions_sent`` None). Velocity limiting wins over the step limit when the two
    disagree (arm lagging by more than ``max_step``): sent commands never jump.
    """
    lim = limits or _DEFAULT_LIMITS
    names = lim.joint_names
    if not 0.0 < speed_fraction <= 1.0:
        raise ValueError(f"speed_fraction must be in (0, 1], got {speed_fraction}")
    # 1. deadman
    if target is None:
        return _hold(state, lim, ["hold: no target"], now)
    if deadman(state.last_target_stamp, now, lim.deadman_timeout) == "hold":
        if state.last_target_stamp is None:
            why = "hold: deadman (no target stamp)"
        else:
            why = (f"hold: deadman (target {now - state.last_target_stamp:.3f} s old "
                   f"> {lim.deadman_timeout:.3f} s)")
        return _hold(state, lim, [why], now)
    # 2. shape, finiteness
    q = np.asarray(target, dtype=float)
    if q.shape != (N_JOINTS,):
        return _hold(state, lim, [f"refused: target shape {q.shape}, expected (7,)"], now)
    if (refusal := refuse_non_finite(q, names)) is not None:
        return _hold(state, lim, [refusal], now)
    reasons: list[str] = []
    # 3. position limits
    out, m_pos = clamp_to_limits(q, lim.lower, lim.upper)
    if np.count_nonzero(m_pos):
        reasons.append(f"clamped to position limits: {_names(m_pos, names)}")
    # 4. step limit against the measured position
    meas = _finite_or_none(state.measured)
    if meas is not None:
        out, m_step = limit_step(out, meas, lim.max_step)
        if np.count_nonzero(m_step):
            reasons.append(f"step limited to {lim.max_step:.3f} rad from measured: "
                           f"{_names(m_step, names)}")
    # 5. velocity limit against the last sent command
    prev = _recent_sent(state, now, lim)
    if prev is not None and state.last_sent_stamp is not None:
        dt = min(now - state.last_sent_stamp, lim.deadman_timeout)
    elif meas is not None:
        prev, dt = _clip(meas, lim.lower, lim.upper), lim.nominal_dt
    else:
        prev = None
        dt = 0.0
    if prev is not None:
        out, m_vel = limit_velocity(out, prev, dt, lim.speed * speed_fraction)
        if np.count_nonzero(m_vel):
            slow = f", {speed_fraction:g} of the speed limit" if speed_fraction < 1.0 else ""
            reasons.append(f"velocity limited (dt {dt:.4f} s{slow}): {_names(m_vel, names)}")
    else:
        # Nothing sent and nothing measured: no reference to rate-limit against, so a jump
        # of unknown size would go out. Refuse instead.
        return _hold(state, lim, ["hold: no joint state yet, cannot rate-limit"], now)
    # 6. position limits again
    out, m_pos2 = clamp_to_limits(out, lim.lower, lim.upper)
    if np.count_nonzero(m_pos2) and np.count_nonzero(m_pos2 & ~m_pos):
        reasons.append(f"clamped to position limits: {_names(m_pos2 & ~m_pos, names)}")
    # 7. last line of defence
    if not finite_array(out):
        return _hold(state, lim, ["hold: internal error, non-finite output"], now)
    out.flags.writeable = False  # a fresh array nothing else refers to: frozen in place
    return SafeCommand(out, out != q, reasons, False)


__all__ = [
    "TABLE_NEAR_M", "SafeCommand", "SafetyLimits", "SafetyState", "TableGuard",
    "clamp_to_limits", "deadman", "keep_above_table", "limit_step", "limit_velocity",
    "make_hold_here", "make_safe_command", "needs_catch_up", "refuse_non_finite",
    "table_margin",
]


# --------------------------------------------------------------------------- workspace

# Gripper points in the hand frame (m) that must stay above the table (baxter.xml's gripper):
# the corners of the finger pads' tips (6.6 cm along the hand z axis, up to 5.2 cm to each side
# with the gripper open), the palm's lower corners (5 x 11 cm, 4 cm down), the point between
# the pads and the hand frame's origin.
GRIPPER_POINTS = np.array(
    [[x, y, FINGERTIP_Z] for x in (-0.01, 0.01) for y in (-0.054, 0.054)]
    + [[x, y, 0.04] for x in (-0.025, 0.025) for y in (-0.055, 0.055)]
    + [[0.0, 0.0, 0.07], [0.0, 0.0, 0.0]])
# Joint frames (indices into kinematics.fk_all's poses) whose origins must stay above it too: W0
# (mid forearm) and W1 (the wrist).
GUARDED_FRAMES = (4, 5)


@dataclass(frozen=True)
class TableGuard:
    """A table top the arm stays above (base frame, m): the keep-out is the table's extent
    grown by ``clearance`` on every side, from ``z + clearance`` down. The gripper points and
    the wrist must stay out of it; beside it they may go lower. The clearance also takes up
    the arm's overshoot: the guard checks commands, and an arm that reverses at full speed
    runs several centimetres past its command before it stops."""

    x_range: tuple[float, float] = TABLE_X
    y_range: tuple[float, float] = TABLE_Y
    z: float = TABLE_Z
    clearance: float = 0.05

    def __post_init__(self) -> None:
        for name in ("x_range", "y_range"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"{name} must be two finite numbers, low < high, got {(lo, hi)}")
        if not (math.isfinite(self.z) and math.isfinite(self.clearance) and self.clearance >= 0):
            raise ValueError("z must be finite and clearance finite and >= 0")


def table_margin(poses: np.ndarray, guard: TableGuard) -> float:
    """How far (m) the lowest guarded point over the table is above ``z + clearance``
    (negative: inside the keep-out); +inf when no point is over the table. ``poses`` are
    the arm's frames (8, 4, 4) in the base frame as ``kinematics.fk_all`` gives them, the hand last."""
    hand = poses[-1]
    pts = np.concatenate((GRIPPER_POINTS @ hand[:3, :3].T + hand[:3, 3],
                          poses[GUARDED_FRAMES, :3, 3]))
    c = guard.clearance
    (x0, x1), (y0, y1) = guard.x_range, guard.y_range
    over = ((pts[:, 0] >= x0 - c) & (pts[:, 0] <= x1 + c)
            & (pts[:, 1] >= y0 - c) & (pts[:, 1] <= y1 + c))
    if not over.any():
        return math.inf
    return float(pts[over, 2].min()) - guard.z - guard.clearance


# A command whose guarded points are all this far (m) above the keep-out needs no further
# check: the arm's path to it from anywhere near cannot dip that far (one FK per command).
TABLE_NEAR_M = 0.15


def keep_above_table(cmd: SafeCommand, q_from: np.ndarray | None, q_measured: np.ndarray | None,
                     guard: TableGuard, arm_poses: Callable[[np.ndarray], np.ndarray],
                     iterations: int = 6) -> SafeCommand:
    """``cmd`` if the arm stays above the table, else as much of the step from ``q_from``
    (the last command sent) towards it as keeps it there.

    "Stays above" is checked at the command and halfway between the measured arm and the
    command: the servo takes the arm from where it is, which lags the commands by up to 10
    degrees at full speed, so a command path that slides along the keep-out's edge would
    otherwise let the arm cut the corner into the table. What is sent: the furthest point of
    the straight step (bisection), then, joint by joint from the largest remaining move, each
    joint's rest of the step that keeps the arm out, so it slides along the keep-out (a hand
    over the table still moves sideways and up) instead of stopping dead. A step that starts
    inside the keep-out (an arm that was already low) may not go deeper, so it can always
    climb out. ``arm_poses(q)`` is the forward kinematics (``protocol.kinematics.fk_all``). Held commands and
    a missing ``q_from`` pass as they are."""
    q_to = cmd.positions_sent
    if q_to is None or cmd.held or q_from is None:
        return cmd

    def margin(q: np.ndarray) -> float:
        return table_margin(arm_poses(q), guard)

    end = margin(q_to)
    if end >= TABLE_NEAR_M:
        return cmd
    cmd = replace(cmd, table_margin=end)
    meas = None if q_measured is None or not finite_array(q_measured) else q_measured
    # The command may not go below where the last one was (nor below 0); the arm's path to
    # it may not go below that either, nor below where the arm already is. Not the other way
    # round: an arm that dipped in while lagging must not let the commands follow it in.
    floor = min(margin(q_from), 0.0)
    floor_path = floor if meas is None else min(floor, margin(meas))

    def path_ok(q: np.ndarray) -> bool:
        return meas is None or margin(0.5 * (meas + q)) >= floor_path

    def allowed(q: np.ndarray) -> bool:
        return margin(q) >= floor and path_ok(q)

    if end >= floor and path_ok(q_to):  # end is margin(q_to), already known
        return cmd
    step = q_to - q_from
    lo, hi = 0.0, 1.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if allowed(q_from + mid * step):
            lo = mid
        else:
            hi = mid
    q = q_from + lo * step
    rest = (1.0 - lo) * step
    for j in np.argsort(-np.abs(rest)):
        if abs(rest[j]) < 1e-6:
            break
        trial = q.copy()
        trial[j] += rest[j]
        if allowed(trial):
            q = trial
    sent = _frozen(q)
    changed = cmd.clamped | (np.abs(sent - q_to) > 1e-12)
    reason = (f"table: the arm would come within {1e3 * guard.clearance:.0f} mm of the table "
              f"({1e3 * max(-end, 0.0):.0f} mm inside the keep-out at the command); sent the "
              f"part of the step that stays out")
    return SafeCommand(sent, changed, [*cmd.reasons, reason], False, margin(sent))
