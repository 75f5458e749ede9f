"""The guarded press and the search for the studs (pure: numbers in, numbers out; thesis
Algorithm 1, lines 28-31: move down while F_p < F_0).

- :class:`PressSettings`: every parameter of the insert, once, each default the value the
  executor runs with (the node's config nests it as ``insert``);
- :class:`GuardedInsert`: one press, one update per command: the speed policy (fast in free
  air, slow near the seat or once touching, tapered by the force towards the threshold), the
  step it gives, and the guard (seated, force limit, timeout, travel limit, bad input);
- :func:`contact_point`: where on A's underside the contact acts, from the wrist wrench;
- :func:`next_press`: where to press again after A stopped high on B's stud tops (shift
  towards the touching rim, or turn A the way the contact twists it: :func:`twist_first`
  says which comes first), never twice at the same place.

The executor's insert action (``insert.py``) only measures, calls these and commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

InsertOutcome = Literal["descend", "seated", "force_limit", "timeout", "travel_limit", "fault"]

# The cause an action reports for each way a press can end without seating.
FAILURE_CAUSES: dict[str, str] = {
    "force_limit": "force limit",
    "timeout": "timeout",
    "travel_limit": "insert missed: no contact force",
    "fault": "fault: bad force or position reading",
}
MIN_STEP = 1e-7  # m: the smallest step an update takes (a zero-time update still "moves")
# Normalised by the half sizes (60 x 30 mm brick): an end wall is 30 mm out, a side 15.
BRICK_HALF_SIZE = (0.03, 0.015)
CENTRAL_CONTACT = 0.25  # contact within this fraction of the half sizes: too central to tell
# A contact at least this far out (normalised, on either axis) is on a wall over B's outer
# studs: there the lever says where A is, whatever the twist (see :func:`twist_first`).
# Between an end wall's reading across (<= 0.5) and a turned corner's along (0.75), and
# well above CENTRAL_CONTACT; a wall reads 0.8-0.9, a 2-3 mm error in the estimate still
# leaves it past.
CLEAR_CONTACT = 0.6


@dataclass(frozen=True)
class PressSettings:
    """The guarded press, its speed policy and the search (``insert`` in the executor's
    config)."""

    seat_force_n: float = 14.0  # N along the press axis that means seated (thesis F_0)
    abort_force_n: float = 25.0  # N: abort the press above this (something is jammed)
    contact_force_n: float = 3.0  # N: a force this large means touching (slow steps)
    seat_samples: int = 1  # consecutive updates at >= seat_force_n that mean seated (1: the first)
    speed: float = 0.005  # m/s the press target streams down in free space
    slow_speed: float = 0.0025  # m/s near the seat or once touching (tapered by the force)
    min_speed_fraction: float = 0.2  # slow speed x this at the seat force (linear from contact)
    slow_zone: float = 0.002  # m either side of the expected seated height: slow
    max_step: float = 0.0002  # m: largest press step per update (after a stalled one)
    max_lead: float = 0.003  # m the press target may run below the measured TCP (2 mm stalled some postures under 14 N)
    max_travel: float = 0.02  # m of press travel without seating = a miss
    timeout_s: float = 15.0  # s for each guarded press (a search retry gets its own)
    command_period_s: float = 0.02  # s between press goals (the reaction time of the guard)
    relax_s: float = 0.6  # s the command takes (linear) from the last target up to the measured height once the press stops (faster ease-offs, 0.12-0.3 s, let A spring back off the studs: single 17-23 N samples; docs/executor.md)
    seat_tolerance: float = 0.003  # m: stopping higher than the seated height = not seated
    search_attempts: int = 5  # presses after the first one that stopped high (0 = none)
    search_yaw: float = 0.052  # rad A is turned when the contact says nothing new about xy (3 deg)
    search_twist_nm: float = 0.015  # N m about the press axis: A may be turned (about 1.5 deg or more); turn first unless the lever says a wall (twist_first)
    search_step: float = 0.0018  # m A is shifted between presses (under the 2 mm band the studs enter: never past it)
    search_lift: float = 0.002  # m A's underside clears the stud tops while shifting

    def __post_init__(self) -> None:
        for name in ("seat_force_n", "abort_force_n", "contact_force_n", "speed", "slow_speed",
                     "min_speed_fraction", "slow_zone", "max_step", "max_lead", "max_travel",
                     "timeout_s", "command_period_s", "relax_s", "seat_tolerance", "search_yaw",
                     "search_twist_nm", "search_step", "search_lift"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"insert.{name} must be a finite number > 0, got {v!r}")
        if self.abort_force_n <= self.seat_force_n:
            raise ValueError("insert.abort_force_n must exceed insert.seat_force_n")
        if self.contact_force_n >= self.seat_force_n:
            raise ValueError("insert.contact_force_n must be below insert.seat_force_n")
        if self.slow_speed > self.speed:
            raise ValueError("insert.slow_speed must not exceed insert.speed")
        if self.max_step > self.max_travel:
            raise ValueError("insert.max_step must not exceed insert.max_travel")
        if not (isinstance(self.seat_samples, int) and self.seat_samples >= 1):
            raise ValueError("insert.seat_samples must be an integer >= 1")
        if not (isinstance(self.search_attempts, int) and self.search_attempts >= 0):
            raise ValueError("insert.search_attempts must be an integer >= 0")

    def stopped_high(self, seat_height_error: float) -> bool:
        """A press that stopped this far (m) above the seated height did not seat A."""
        return seat_height_error > self.seat_tolerance


# --------------------------------------------------------------------------- the press


@dataclass(frozen=True)
class InsertDecision:
    """One update's answer: command ``target_z``; ``outcome`` "descend" means keep going."""

    outcome: InsertOutcome
    target_z: float  # m, hand z to command next (on a terminal outcome: where to hold)
    reason: str

    @property
    def terminal(self) -> bool:
        return self.outcome != "descend"


@dataclass(frozen=True)
class GuardedInsert:
    """Pure state of a guarded press: ``update`` returns the next state and a decision.

    ``force`` is the measured force along the press axis, positive when pressing (the
    reaction of B pushing back), e.g. minus the wrist force z for a gripper pointing down.
    Checks in order: bad input -> fault; force >= abort_force_n -> force_limit;
    force >= seat_force_n (for seat_samples updates) -> seated; past timeout_s -> timeout;
    hand below start - max_travel -> travel_limit; else descend one step. Terminal outcomes
    hold at the measured z (the press relaxes) and are sticky.

    The step is the press speed times the time since the last update (a steady speed however
    irregular the updates are), capped at max_step (a stalled update is not made up in one
    jump), and the target never runs more than max_lead below the hand. The speed
    (:meth:`speed_at`) is ``speed`` in free air and ``slow_speed`` from just above B's stud
    tops down to the seat (when the seated height is known) or once touching, where it also
    tapers with the force."""

    config: PressSettings
    z_start: float
    t_start: float
    target_z: float
    t_last: float  # s, the previous update (the step is the speed times the time since)
    seated_z: float | None = None  # hand z when A is seated on B (None: unknown, no slow zone)
    stud_height: float = 0.0  # m, B's studs above its top face (the slow zone covers them)
    touched: bool = False  # the force has once reached contact_force_n
    seat_count: int = 0
    outcome: InsertOutcome = "descend"
    final_z: float | None = None

    @classmethod
    def start(cls, z: float, t: float, config: PressSettings | None = None, *,
              seated_z: float | None = None, stud_height: float = 0.0) -> GuardedInsert:
        """A press from hand height ``z`` (m) at time ``t`` (s); ``seated_z`` and
        ``stud_height`` place the slow zone (without ``seated_z``: slow only once touching)."""
        if not (math.isfinite(z) and math.isfinite(t)):
            raise ValueError("start z and t must be finite")
        if seated_z is not None and not (math.isfinite(seated_z) and math.isfinite(stud_height)
                                         and stud_height >= 0):
            raise ValueError("seated_z must be finite and stud_height finite and >= 0")
        return cls(config or PressSettings(), z, t, z, t, seated_z, stud_height)

    def _end(self, outcome: InsertOutcome, z: float, reason: str,
             ) -> tuple[GuardedInsert, InsertDecision]:
        state = replace(self, outcome=outcome, final_z=z, target_z=z)
        return state, InsertDecision(outcome, z, reason)

    def speed_at(self, z: float, force: float, touched: bool) -> float:
        """The press speed (m/s) at hand height ``z`` under ``force`` (N)."""
        c = self.config
        # Slowly from just above B's stud tops down to the seat: A meets the studs (when a
        # little off, their tops) or B's top face there, and meeting them fast is a spike.
        near = self.seated_z is not None and \
            -c.slow_zone < z - self.seated_z < self.stud_height + c.slow_zone
        speed = c.slow_speed if touched or near else c.speed
        if touched:
            # Slower the closer the force is to the threshold, so that the last step before
            # "seated" adds little: the overshoot is the force rate times the reaction time
            # (one command period plus the transport).
            left = (c.seat_force_n - force) / max(c.seat_force_n - c.contact_force_n, 1e-6)
            speed *= min(max(left, c.min_speed_fraction), 1.0)
        return speed

    def update(self, z: float, force: float, t: float) -> tuple[GuardedInsert, InsertDecision]:
        """Next state and decision for hand height ``z`` (m), ``force`` (N) at time ``t`` (s)."""
        c = self.config
        if self.outcome != "descend":
            hold = self.final_z if self.final_z is not None else self.target_z
            return self, InsertDecision(self.outcome, hold, "already finished")
        if not (math.isfinite(z) and math.isfinite(force) and math.isfinite(t)):
            # Cannot trust the measurement: stop descending, keep the last command.
            return self._end("fault", self.target_z,
                             f"fault: non-finite input (z={z}, force={force}, t={t})")
        if force >= c.abort_force_n:
            return self._end("force_limit", z, f"force_limit: {force:.1f} N >= "
                                               f"{c.abort_force_n:.1f} N")
        count = self.seat_count + 1 if force >= c.seat_force_n else 0
        if count >= c.seat_samples:
            return self._end("seated", z, f"seated: {force:.1f} N >= {c.seat_force_n:.1f} N "
                                          f"after {self.z_start - z:.4f} m")
        if t - self.t_start > c.timeout_s:
            return self._end("timeout", z, f"timeout: {t - self.t_start:.2f} s > "
                                           f"{c.timeout_s:.2f} s at {force:.1f} N")
        floor = self.z_start - c.max_travel
        if z <= floor + 1e-4:
            return self._end("travel_limit", z, f"travel_limit: descended "
                                                f"{self.z_start - z:.4f} m without seating")
        touched = self.touched or force >= c.contact_force_n
        step = min(max(self.speed_at(z, force, touched) * (t - self.t_last), MIN_STEP),
                   c.max_step)
        target = max(self.target_z - step, z - c.max_lead, floor)
        state = replace(self, target_z=target, seat_count=count, touched=touched, t_last=t)
        return state, InsertDecision("descend", target, "")


def contact_point(force: np.ndarray, torque: np.ndarray, plane_z: float,
                  min_force: float = 1.0) -> np.ndarray | None:
    """Where on the plane ``plane_z`` (m, along z from the sensor origin; negative below
    it) a single contact force acts, in xy from the sensor origin, from a wrench measured
    about that origin (torque = r x force). The lateral force counts too: a stud edge pushes
    A sideways, and that force's moment about a sensor 7 cm above the contact is as large as
    the press force's about the contact offset. None when the press force is below
    ``min_force`` N (too little to tell) or the wrench is not finite."""
    f = np.asarray(force, dtype=float)
    t = np.asarray(torque, dtype=float)
    if f.shape != (3,) or t.shape != (3,) or not (np.isfinite(f).all() and np.isfinite(t).all()):
        return None
    if abs(f[2]) < min_force:
        return None
    # tau_x = r_y f_z - r_z f_y ; tau_y = r_z f_x - r_x f_z
    return np.array([(plane_z * f[0] - t[1]) / f[2], (t[0] + plane_z * f[1]) / f[2]])


# --------------------------------------------------------------------------- the search


def contact_in_b(lever: np.ndarray, b_yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """The contact ``lever`` (xy from the hand axis, m) along B's long and short axes (m),
    and how far out that is as a fraction of the brick's half sizes (the contact score)."""
    c, si = math.cos(b_yaw), math.sin(b_yaw)
    along = np.array([c * lever[0] + si * lever[1], -si * lever[0] + c * lever[1]])
    return along, np.abs(along) / np.array(BRICK_HALF_SIZE)


def twist_first(lever: np.ndarray, twist: float, b_yaw: float, config: PressSettings) -> bool:
    """Whether the twist (N m about the press axis), not the lever, says what is wrong: turn
    A before shifting it.

    The geometry (B's frame, mm): A's cavity is 56 x 26 inside 2 mm walls, B's 2 x 4 studs
    (r 4.5, at x = +-7.5, +-22.5 and y = +-7.5) reach x = +-27 and y = +-12, 1 mm from the
    walls, and they enter A's cavity over a 2 mm band. A shifted more than 1 mm along x
    rests an end wall on the outer studs' edges (lever x ~ 27: score 0.9, y within the two
    studs' +-7.5: score <= 0.5); along y a side wall (lever y ~ 12: score 0.8). A turned by
    theta moves its side walls by 22.5 theta over the end studs: past 2.5 degrees they land
    on two diagonally opposite corners, (+22.5, -12) and (-22.5, +12) for theta > 0, whose
    mean is central: the lever cannot tell, the twist can (the studs read as a twist against
    the turn: negative for theta > 0). A little shift as well leaves one corner (scores 0.75
    and 0.8). A press on a wall also twists A (a 0.5 N sideways push 27 mm out is 0.0135 N
    m), so a twist alone does not mean A is turned.

    Hence: a twist below search_twist_nm never comes first. A contact under CLEAR_CONTACT
    (0.6) on both axes is not on a wall, so the twist decides. One past it on one axis only
    is an end wall or a side: the lever decides (shift). Past it on both is a corner: the
    twist decides if that is the corner a turn against the twist lands on (contact x times
    y of the twist's sign), else it is a shift across a corner and the lever decides."""
    if abs(twist) < config.search_twist_nm:
        return False
    along, score = contact_in_b(lever, b_yaw)
    if score.max() < CLEAR_CONTACT:
        return True
    return bool(score.min() >= CLEAR_CONTACT and along[0] * along[1] * twist > 0)


def search_steps(lever: np.ndarray, b_yaw: float, step: float) -> list[np.ndarray]:
    """Which ways (xy, m) to shift A after it landed on B's studs, best first: towards the
    rim that touched (``lever``: where the press force acts, from the hand axis), along B's
    axis that rim is across, then along B's other axis (towards the contact's side of it,
    then away), each by ``step``; none when the contact is too central to tell."""
    c, si = math.cos(b_yaw), math.sin(b_yaw)
    along, score = contact_in_b(lever, b_yaw)
    if score.max() < CENTRAL_CONTACT:
        return []
    first = int(np.argmax(score))
    other = 1 - first
    side = math.copysign(1.0, along[other]) if along[other] != 0 else 1.0
    out = []
    for axis, sign in ((first, math.copysign(1.0, along[first])), (other, side), (other, -side)):
        step_b = np.zeros(2)
        step_b[axis] = sign * step
        out.append(np.array([c * step_b[0] - si * step_b[1], si * step_b[0] + c * step_b[1]]))
    return out


def next_press(xy: np.ndarray, yaw: float, yaw0: float, lever: np.ndarray, twist: float,
               tried: list[tuple[np.ndarray, float]], b_yaw: float, config: PressSettings,
               ) -> tuple[np.ndarray, float] | None:
    """Where (TCP xy, hand yaw) to press next after a press at ``xy``, ``yaw`` stopped high
    with the contact at ``lever`` twisting A by ``twist`` (N m about the press axis).

    When :func:`twist_first` says so (a strong twist with a contact on no wall, or on the
    corner a turn lands on) the turns come first. Otherwise: a shift towards the touching
    rim, else across the other axis (a shift back to where A already stopped high says the
    error is not along the first), else (a contact too central to tell, or every shift
    tried) A turned by search_yaw the way the contact twists it (from
    where it is, so two turns the same way add up, at most twice search_yaw from the aligned
    ``yaw0``), then one step either way from ``yaw0``, then ``yaw0``. None when every
    candidate is in ``tried``."""
    c = config

    def new(cand: tuple[np.ndarray, float]) -> bool:
        return all(np.linalg.norm(cand[0] - t[0]) > 0.4 * c.search_step or
                   abs(math.remainder(cand[1] - t[1], math.tau)) > 0.4 * c.search_yaw
                   for t in tried)

    shifts = [(xy + step, yaw) for step in search_steps(lever, b_yaw, c.search_step)]
    first = math.copysign(c.search_yaw, twist) if twist != 0 else c.search_yaw
    turns = [(xy.copy(), yaw + first), (xy.copy(), yaw0 + first), (xy.copy(), yaw0 - first),
             (xy.copy(), yaw0)]
    # At most two turns from the aligned yaw (the grasp can leave A a few degrees off).
    turns = [t for t in turns if abs(math.remainder(t[1] - yaw0, math.tau))
             <= 2 * c.search_yaw + 1e-9]
    candidates = turns + shifts if twist_first(lever, twist, b_yaw, c) else shifts + turns
    return next((cand for cand in candidates if new(cand)), None)


__all__ = [
    "CLEAR_CONTACT", "FAILURE_CAUSES", "GuardedInsert", "InsertDecision", "InsertOutcome",
    "PressSettings", "contact_in_b", "contact_point", "next_press", "search_steps",
    "twist_first",
]
