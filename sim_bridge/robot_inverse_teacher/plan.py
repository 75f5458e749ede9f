"""The task plan: the robot hand's path through each demonstration and its timing.

Per demonstration the hand goes rest -> above A -> down to A, "grasps" (stays at A), carries
along an arc to above B, sets down, releases and withdraws to rest, with seeded variability
between demonstrations (speed, arc height, a lateral bow of the arc, hover height, small
offsets of the grasp and place points, hold durations). Baxter's S0, S1, E0, E1 are solved
along it (damped Gauss-Newton on the :mod:`services.executor.ik` chain and Jacobian) with W0,
W1, W2 fixed at the mapper's values, because those are what the robot will get; the gripper is
kept as close to pointing down as that fixed wrist allows (a small secondary cost). Each
phase is timed by the person's hand (:class:`sim_bridge.robot_inverse_teacher.body.Person`), which moves
like a person's: min-jerk, or ending at speed where a block is set down.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Generator, Iterator
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from protocol import kinematics
from protocol.baxter import LOWER, UPPER
from services.executor import ik
from services.mapper.skeleton_map import MapperConfig
from sim_bridge.robot_inverse_teacher.body import MIRROR_ANGLES, Person
from sim_bridge.robot_inverse_teacher.config import Phase, TeacherConfig
from sim_bridge.teach_scene import BLOCK_HALF_HEIGHT, Task

HAND_TABLE_DT = 0.01  # s, intended robot hand tabulated for the feedback


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Min-jerk fraction of a rest-to-rest move at normalised time ``tau``."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def _time_law(tau: np.ndarray, k: float) -> np.ndarray:
    """Fraction of the path covered at normalised time ``tau``: a min-jerk profile blended with
    ``tau**3`` (weight ``k``), so the speed ends at ``3 k`` times the mean speed instead of 0.
    k = 0 is min-jerk (rest to rest); k > 0 ends moving: a block set down on a table stops on
    contact, not by slowing to zero in the air."""
    tau = np.clip(tau, 0.0, 1.0)
    return (1.0 - k) * min_jerk(tau) + k * tau**3


# --------------------------------------------------------------------------- kinematics


def _plan_bounds(cfg: MapperConfig) -> tuple[np.ndarray, np.ndarray]:
    """Arm-angle box the planner stays in: inside Baxter's limits (so noise is not clamped
    away on one side) and where the (unsigned) mapping is invertible and non-degenerate."""
    m = 0.05
    lo = LOWER[:4] + m
    hi = UPPER[:4] - m
    # S1 = pi/2 - angle(body axis, upper arm) cannot go below -pi/2.
    lo[1] = max(lo[1], -math.pi / 2 + m)
    hi[1] = min(hi[1], math.pi / 2 - m)
    if not cfg.signed_s0:  # theta0 >= 0: S0 <= pi/4
        hi[0] = min(hi[0], math.pi / 4 - m)
    if not cfg.signed_e0:  # theta2 >= 0: E0 >= 0
        lo[2] = max(lo[2], m)
    lo[3] = max(lo[3], m)  # a straight elbow has no n2
    return lo, hi


@dataclass(frozen=True)
class ArmSolution:
    q: np.ndarray  # (4,) S0, S1, E0, E1
    position_error: float  # m
    down_angle: float  # rad, gripper axis from straight down


def solve_arm(arm: str, target: np.ndarray, seed: np.ndarray, wrist: np.ndarray,
              lo: np.ndarray, hi: np.ndarray, *, w_down: float = 0.02, w_reg: float = 0.02,
              iterations: int = 40) -> ArmSolution:
    """S0, S1, E0, E1 putting the hand (wrist fixed at ``wrist``) at ``target``, near ``seed``,
    the gripper as close to down as the fixed wrist allows. Damped Gauss-Newton on the IK
    module's chain and Jacobian with a joint-limit active set (a joint at its bound that the
    step pushes out is frozen for that step)."""
    q = np.clip(np.asarray(seed, dtype=float), lo, hi)
    anchor = q.copy()
    ez = np.array([0.0, 0.0, 1.0])
    for _ in range(iterations):
        poses = kinematics.fk_all(arm, np.concatenate([q, wrist]))
        p, z = poses[7, :3, 3], poses[7, :3, 2]
        jac = kinematics.jacobian(poses)[:, :4]
        jz = np.cross(jac[3:].T, z).T  # d(hand z axis)/dq: omega_i x z
        r = np.concatenate([p - target, w_down * (z + ez), w_reg * (q - anchor)])
        a = np.vstack([jac[:3], w_down * jz, w_reg * np.eye(4)])
        free = np.ones(4, dtype=bool)
        dq = np.zeros(4)
        for _ in range(3):
            dq = np.zeros(4)
            dq[free] = -np.linalg.lstsq(a[:, free], r, rcond=None)[0]
            out = free & (((q <= lo + 1e-12) & (dq < 0)) | ((q >= hi - 1e-12) & (dq > 0)))
            if not out.any():
                break
            free &= ~out
        step = float(np.abs(dq).max())
        if step > 0.3:
            dq *= 0.3 / step
        q = np.clip(q + dq, lo, hi)
        if step < 1e-9:
            break
    hand = kinematics.fk_hand(arm, np.concatenate([q, wrist]))
    return ArmSolution(q, float(np.linalg.norm(hand[:3, 3] - target)), kinematics.down_angle(hand[:3, :3]))



class RobotArm:
    """The robot ``arm`` the plan drives: the mapper's fixed wrist and the box of S0-E1 the
    plan stays in."""

    def __init__(self, arm: str, mapper: MapperConfig) -> None:
        self.arm = arm
        wr = np.asarray(mapper.wrist, dtype=float)
        self.wrist = wr if arm == "right" else wr * np.array([-1.0, 1.0, -1.0])
        self.lo, self.hi = _plan_bounds(mapper)
        if arm == "left":
            # The mapper gives the robot's left arm the right-arm formula's angles with S0 and
            # E0 negated, so its valid box is the mirror image.
            flip = MIRROR_ANGLES
            self.lo, self.hi = np.minimum(self.lo * flip, self.hi * flip), np.maximum(
                self.lo * flip, self.hi * flip)

    def solve(self, target: np.ndarray, seed: np.ndarray) -> ArmSolution:
        """S0-E1 putting the hand at ``target``, continued from ``seed``."""
        return solve_arm(self.arm, target, seed, self.wrist, self.lo, self.hi)

    def best_solution(self, target: np.ndarray, seed: np.ndarray) -> ArmSolution:
        """A first solution from a few seeds (later ones continue from their predecessor)."""
        rng = np.random.default_rng(0)
        seeds = [seed] + [rng.uniform(self.lo, self.hi) for _ in range(8)]
        sols = [solve_arm(self.arm, target, s, self.wrist, self.lo, self.hi, iterations=80)
                for s in seeds]
        return min(sols, key=lambda s: s.position_error + 0.02 * s.down_angle)

    def hand(self, q4: np.ndarray) -> np.ndarray:
        """Robot hand position (base) for arm angles ``q4`` with the fixed wrist."""
        return kinematics.fk_hand(self.arm, np.concatenate([q4, self.wrist]))[:3, 3]


@dataclass(frozen=True)
class KeyPoses:
    """The task's nominal robot hand points and the arm angles there."""

    grasp_nominal: np.ndarray  # robot hand when "grasping" A, base frame
    place_nominal: np.ndarray  # ... when setting it on B
    rest_point: np.ndarray  # ... at rest between demonstrations
    q_rest: np.ndarray  # (4,) S0-E1 at those points
    q_grasp: np.ndarray
    q_place: np.ndarray

    @classmethod
    def solve(cls, task: Task, cfg: TeacherConfig, robot: RobotArm) -> KeyPoses:
        a = np.asarray(task.block_a, dtype=float)
        b = np.asarray(task.block_b, dtype=float)
        grasp = a + np.array([0.0, 0.0, cfg.grasp_height])
        place = b + np.array([0.0, 0.0, cfg.stack_height + cfg.grasp_height])
        rest = (grasp + place) / 2 + np.asarray(cfg.rest_offset)
        seed = np.clip(ik.neutral_down(robot.arm)[:4], robot.lo, robot.hi)
        q_rest = robot.best_solution(rest, seed).q
        q_grasp = robot.solve(grasp, q_rest).q
        q_place = robot.solve(place, q_grasp).q
        return cls(grasp, place, rest, q_rest, q_grasp, q_place)


# --------------------------------------------------------------------------- plans


@dataclass
class Segment:
    """One phase of a demonstration: arm angles along a path, timed by a time law."""

    phase: Phase
    t0: float
    t1: float
    q0: np.ndarray  # angles at the start (holds: throughout)
    spline: CubicSpline | None = None  # q(sigma), sigma in [0, 1]; None for a hold
    ell: np.ndarray | None = None  # person's hand path length at the sigma grid (normalised)
    sigma: np.ndarray | None = None
    end_k: float = 0.0  # time-law blend (see _time_law)

    def q_at(self, t: float) -> np.ndarray:
        if self.spline is None:
            return self.q0
        tau = (t - self.t0) / (self.t1 - self.t0)
        frac = float(_time_law(np.array(tau), self.end_k))
        s = float(np.interp(frac, self.ell, self.sigma))
        return self.spline(s)


@dataclass
class DemoPlan:
    """A planned demonstration (times from its own start)."""

    index: int
    duration: float
    segments: list[Segment]
    block_start: np.ndarray  # person's block centre before the grasp, base frame
    grasp_point: np.ndarray  # robot hand at the grasp, base frame
    place_point: np.ndarray  # robot hand at the place, base frame
    events: dict[str, float]  # nominal phase times: grasp, lift, placed, release
    variation: dict[str, float]  # the seeded choices
    place_flex: np.ndarray | None = None  # block shift by the wrist over the carry (base)
    hand_table: np.ndarray | None = None  # (N, 3) robot hand every HAND_TABLE_DT s (base)

    def segment_at(self, t: float) -> Segment:
        for seg in self.segments:
            if t < seg.t1:
                return seg
        return self.segments[-1]

    def q_at(self, t: float) -> np.ndarray:
        return self.segment_at(t).q_at(min(max(t, 0.0), self.duration))

    def phase_at(self, t: float) -> Phase:
        return self.segment_at(t).phase


def _finish(steps: Generator[None, None, Segment]) -> Segment:
    """Run a planning generator to the end; its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value



# --------------------------------------------------------------------------- the planner


class Planner:
    """Every demonstration's plan, made lazily (a little at a time, see ``plan_steps``), and
    where the plan is at any teacher time: the lead-in from the robot's start posture, the
    demonstrations (``demos`` of them, ``pause_s`` apart) and rest between them."""

    def __init__(self, cfg: TeacherConfig, demos: int, robot: RobotArm, poses: KeyPoses,
                 person: Person) -> None:
        if demos < 0:
            raise ValueError("demos must be >= 0")
        self.config = cfg
        self.demos = demos
        self.robot = robot
        self.arm = robot.arm
        self.wrist = robot.wrist
        self.poses = poses
        self.q_rest = poses.q_rest
        self.rest_point = poses.rest_point
        self.person = person
        self.lead_in = self._plan_lead_in()
        # Plans of the demonstrations around the one in progress (older ones are dropped, so
        # a teacher looping for hours stays the same size) and every planned one's duration.
        self._plans: dict[int, DemoPlan] = {}
        self._durations: list[float] = []
        self._making: dict[int, Generator[None, None, DemoPlan]] = {}  # plans half made
        self.starts: list[float] = []

    @property
    def kept(self) -> list[int]:
        """Indices of the demonstrations whose plans are held now (see ``forget_before``)."""
        return sorted(self._plans)

    @property
    def lead_in_end(self) -> float:
        """Teacher time at which the lead-in is over."""
        return self.lead_in[-1].t1

    def _moving_segment(self, phase: Phase, t0: float, duration: float, q_start: np.ndarray,
                        path: np.ndarray, end_speed: float = 0.0,
                        q_end: np.ndarray | None = None) -> Generator[None, None, Segment]:
        """A segment along ``path`` (n, 3) robot hand points, timed by the person's hand;
        ``q_end`` forces the final angles (the arm is redundant, so the solution continued
        along the path can end on another posture for the same hand point). A generator
        that pauses after each IK solve (see ``plan_steps``); its return value is the segment."""
        qs = [q_start]
        for p in path[1:]:
            qs.append(self.robot.solve(p, qs[-1]).q)
            yield
        q = np.stack(qs)
        sigma = np.linspace(0.0, 1.0, len(path))
        if q_end is not None:
            q = q + (np.asarray(q_end) - q[-1]) * min_jerk(sigma)[:, None]
        hands = np.stack([self.person.hand_of(qi) for qi in q])
        ell = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(hands, axis=0), axis=1))])
        length = float(ell[-1])
        if length < 1e-4:  # the hand hardly moves: time by the path parameter
            ell = sigma.copy()
            k = 0.0
        else:
            ell = ell / length
            ell = np.maximum.accumulate(ell)
            k = min(0.9, end_speed * duration / (3.0 * length))
        return Segment(phase, t0, t0 + duration, q[0], CubicSpline(sigma, q, axis=0), ell,
                       sigma, k)

    def _plan_lead_in(self) -> list[Segment]:
        """Hold the robot's start posture, then lead it to rest along a path lifted clear of
        the table (a straight joint-space move from the simulator's home would sweep the
        gripper through it)."""
        cfg = self.config
        q0 = np.asarray(cfg.start_posture, dtype=float)
        if self.arm == "left":  # given for the right arm; Baxter's left is its mirror image
            q0 = q0 * MIRROR_ANGLES
        q0 = np.clip(q0, self.robot.lo, self.robot.hi)
        hold = Segment("idle", 0.0, cfg.lead_in_hold_s, q0)
        s = np.linspace(0.0, 1.0, 41)[:, None]
        p0 = self.robot.hand(q0)
        path = p0 + (self.rest_point - p0) * s + 0.10 * np.sin(np.pi * s) * np.array([0, 0, 1.0])
        move = _finish(self._moving_segment("idle", cfg.lead_in_hold_s,
                                            cfg.lead_in_move_s, q0, path, q_end=self.q_rest))
        return [hold, move]

    def plan(self, index: int) -> DemoPlan:
        """Demonstration ``index``, planned now if need be (with those before it not yet
        planned). Deterministic in the seed and the index: a plan dropped by
        ``forget_before`` comes back the same."""
        plan = self._plans.get(index)
        if plan is not None:
            return plan
        for _ in self.plan_steps(index):
            pass
        return self._plans[index]

    def plan_steps(self, index: int) -> Iterator[None]:
        """Plan demonstration ``index`` (and those before it not yet planned) a little at a
        time: one IK solve, a few milliseconds, per step. The node runs the steps between
        frames on its event loop; in a worker thread the planning starved the loop for up to
        half a second (numpy releases and retakes the GIL too often for the loop to get it),
        and the frames stopped. A plan half made by an abandoned iterator is finished by the
        next one that asks for it, not started again."""
        if not 0 <= index < self.demos:
            raise IndexError(f"demonstration {index} out of range (the teacher gives {self.demos})")
        while index not in self._plans:
            k = min(index, len(self._durations))  # the earliest one missing
            steps = self._making.get(k)
            if steps is None:
                steps = self._making[k] = self._plan(k)
            plan = yield from steps
            if k not in self._plans:  # else another caller took these steps over and finished
                del self._making[k]
                self._plans[k] = plan
                if k == len(self._durations):
                    self._durations.append(plan.duration)

    @property
    def planned(self) -> int:
        """How many demonstrations have been planned so far."""
        return len(self._durations)

    def duration(self, index: int) -> float:
        """Length (s) of demonstration ``index`` (planning it if need be)."""
        if index < len(self._durations):
            return self._durations[index]
        return self.plan(index).duration

    def forget_before(self, index: int) -> None:
        """Drop the plans of demonstrations before ``index`` (their durations stay)."""
        for k in list(self._plans):
            if k < index:
                self._plans.pop(k, None)

    def _plan(self, index: int) -> Generator[None, None, DemoPlan]:
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, 0, index])
        speed = rng.uniform(*cfg.speed_range)
        arc = rng.uniform(*cfg.arc_height_range)
        bow = rng.uniform(-cfg.bow_max, cfg.bow_max)
        hover = rng.uniform(*cfg.hover_range)
        lim = 2.0 * cfg.offset_sigma
        g_off = np.clip(rng.normal(0.0, cfg.offset_sigma, 2), -lim, lim)
        p_off = np.clip(rng.normal(0.0, cfg.offset_sigma, 2), -lim, lim)
        jit = rng.uniform(1.0 - cfg.duration_jitter, 1.0 + cfg.duration_jitter, 9)
        nominal = {"settle": 1.0, "approach": 1.4, "descend": 0.9, "grasp": 0.7, "carry": 2.2,
                   "hold": 0.8, "release": 0.4, "withdraw": 1.4, "rest": 0.6}
        dur = {k: v * j / speed for (k, v), j in zip(nominal.items(), jit, strict=True)}
        grasp = self.poses.grasp_nominal + np.array([g_off[0], g_off[1], 0.0])
        place = self.poses.place_nominal + np.array([p_off[0], p_off[1], 0.0])
        above = grasp + np.array([0.0, 0.0, hover])
        n = 41

        def line(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
            s = np.linspace(0.0, 1.0, n)[:, None]
            return p0 + (p1 - p0) * s

        def arch(p0: np.ndarray, p1: np.ndarray, height: float, side: float) -> np.ndarray:
            s = np.linspace(0.0, 1.0, n)[:, None]
            d = p1 - p0
            perp = np.array([-d[1], d[0], 0.0])
            perp = perp / (np.linalg.norm(perp) + 1e-12)
            bump = np.sin(np.pi * s)
            return p0 + d * s + height * bump * np.array([0.0, 0.0, 1.0]) + side * bump * perp

        segs: list[Segment] = []
        t = 0.0
        q = self.q_rest

        def hold(phase: Phase, d: float, q_hold: np.ndarray) -> None:
            nonlocal t
            segs.append(Segment(phase, t, t + d, q_hold))
            t += d

        def move(phase: Phase, d: float, path: np.ndarray, end_speed: float = 0.0,
                 q_end: np.ndarray | None = None) -> Generator[None, None, np.ndarray]:
            nonlocal t
            seg = yield from self._moving_segment(
                phase, t, d, segs[-1].q_at(segs[-1].t1) if segs else q, path, end_speed, q_end)
            segs.append(seg)
            t += d
            return seg.q_at(seg.t1)

        hold("settle", dur["settle"], q)
        yield from move("approach", dur["approach"], arch(self.rest_point, above, 0.02, 0.5 * bow))
        q_g = yield from move("descend", dur["descend"], line(above, grasp))
        t_grasp = t
        hold("grasp", dur["grasp"], q_g)
        t_lift = t
        q_p = yield from move("carry", dur["carry"], arch(grasp, place, arc, bow), cfg.setdown_speed)
        t_placed = t
        hold("hold", dur["hold"], q_p)
        t_release = t
        hold("release", dur["release"], q_p)
        yield from move("withdraw", dur["withdraw"], arch(place, self.rest_point, 0.06, 0.0), q_end=self.q_rest)
        hold("rest", dur["rest"], self.q_rest)
        hand_g = self.person.hand_of(q_g)
        block_start = self.person.block_from_hand(hand_g)
        # The block rests on the table; the hand closes on it where it is.
        block_start[2] = self.config.table_z + BLOCK_HALF_HEIGHT
        # Carried rigidly it would end at hand_p + (block_start - hand_g); the target wants it
        # stacked: the wrist makes up the difference during the carry.
        stacked = np.asarray(cfg.teacher_target) + np.array([0.0, 0.0, cfg.stack_height])
        stacked[:2] += self.person.hand_of(q_p)[:2] - self.person.hand_of(self.poses.q_place)[:2]
        flex = stacked - (self.person.hand_of(q_p) + block_start - hand_g)
        plan = DemoPlan(index, t, segs, block_start, grasp, place,
                        {"grasp": t_grasp, "lift": t_lift, "placed": t_placed,
                         "release": t_release},
                        {"speed": speed, "arc_height": arc, "bow": bow, "hover": hover,
                         "grasp_dx": g_off[0], "grasp_dy": g_off[1], "place_dx": p_off[0],
                         "place_dy": p_off[1]}, flex)
        yield
        times = np.arange(0.0, t + HAND_TABLE_DT, HAND_TABLE_DT)
        q_all = np.stack([np.concatenate([plan.q_at(x), self.wrist]) for x in times])
        # A copy: the slice is a view that would keep all (N, 4, 4) hand poses alive.
        plan.hand_table = kinematics.fk_hand(self.arm, q_all)[:, :3, 3].copy()
        return plan

    def demo_start(self, index: int) -> float:
        """Teacher time at which demonstration ``index`` starts."""
        cfg = self.config
        while len(self.starts) <= index:
            k = len(self.starts)
            self.starts.append(cfg.lead_in_s if k == 0 else
                               self.starts[k - 1] + self.duration(k - 1) + cfg.pause_s)
        return self.starts[index]

    @property
    def end_time(self) -> float:
        """When the last demonstration is over (teacher seconds)."""
        if self.demos == 0:
            return 0.0
        return self.demo_start(self.demos - 1) + self.duration(self.demos - 1)

    def active(self, t: float) -> tuple[int, float]:
        """(demo index, time within it) at teacher time ``t``, or (-1, 0) between demos."""
        if self.demos == 0 or t < self.demo_start(0):
            return -1, 0.0
        # Starts are known up to the first one after t (which needs only the durations of
        # the demonstrations up to t's); then a bisection, not a walk over every demo.
        while len(self.starts) < self.demos and self.starts[-1] <= t:
            self.demo_start(len(self.starts))
        k = bisect.bisect_right(self.starts, t) - 1
        start = self.starts[k]
        if t < start + self.duration(k):
            return k, t - start
        return -1, 0.0

    def intended(self, t: float) -> tuple[np.ndarray, Phase, int]:
        """Planned arm angles (4,), phase and demo index at teacher time ``t``."""
        k, tk = self.active(t)
        if k < 0:
            if t < self.lead_in_end:
                seg = self.lead_in[0] if t < self.lead_in[0].t1 else self.lead_in[1]
                return seg.q_at(max(t, 0.0)), "idle", -1
            return self.q_rest, "idle", -1
        plan = self.plan(k)
        return plan.q_at(tk), plan.phase_at(tk), k

    def intended_hand(self, t: float) -> np.ndarray:
        """Where the plan wants the robot's hand at teacher time ``t`` (base frame)."""
        k, tk = self.active(t)
        if k < 0:
            return self.robot.hand(self.intended(t)[0])
        table = self.plan(k).hand_table
        assert table is not None
        x = tk / HAND_TABLE_DT
        i = min(int(x), len(table) - 2)
        f = min(max(x - i, 0.0), 1.0)
        return table[i] * (1.0 - f) + table[i + 1] * f
