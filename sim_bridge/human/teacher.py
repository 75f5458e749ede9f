""":class:`HumanTeacher`: a sampled person (:mod:`.body`) carrying their block onto their
target with their own arm (:mod:`.arm`) and timing (:mod:`.motion`), seen by a noisy Kinect,
frame by frame at 30 Hz with the ground truth of every frame and demonstration; it watches the
robot and adapts (:mod:`.adapt`). The same duck-typed API as the robot-inverse teacher's
``Teacher`` (what ``sim_bridge.teacher_node`` and ``lfd teach`` use)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from protocol.baxter import ARMS
from protocol.kinect import JOINT_INDEX, N_JOINTS, TRACKED
from sim_bridge.human.adapt import Adaptation, Watcher
from sim_bridge.human.arm import ArmAngles, ArmFrame, ArmLengths, forward_kinematics, solve_arm
from sim_bridge.human.body import ARM_CHAIN, Person, Stance, shoulder_of, trunk, trunk_frame
from sim_bridge.human.layouts import (
    BLOCK_REACH,
    LAYOUT_MODES,
    DemoLayout,
    LayoutDraws,
    LayoutSpread,
)
from sim_bridge.human.motion import (
    GRASPING_PHASES,
    WALL_CLEARANCE,
    DemoPlan,
    Hurdle,
    MotorNoise,
    Phase,
    Reach,
    min_jerk,
    plan_segments,
)
from sim_bridge.human.scene import BLOCK_HALF_HEIGHT, STACK_HEIGHT, Scene, Wall
from sim_bridge.kinect_noise import DROP_RATE, KinectNoise
from sim_bridge.teach_scene import KinectFrame
from sim_bridge.teacher_frames import DemoTruth, TeacherFrame

J = JOINT_INDEX
# The idle arm hangs relaxed beside the body, elbow a little bent.
IDLE_ARM = ArmAngles(math.radians(10), math.radians(8), 0.0, math.radians(30))
# With varied layouts the person, at rest, moves to the next layout's rest posture (their
# stance and hand) over at most this long (s), ending as the next demonstration begins.
REST_SHIFT_S = 0.8


@dataclass(frozen=True)
class HumanTeacherConfig:
    """The session: who (``seed``, or a given ``person``), what (``arm``, the block's
    ``block_start``), the Kinect, the timing between demonstrations and the feedback."""

    seed: int = 0
    arm: str = "right"  # the task arm; the person reaches with the same-side hand ...
    mirror: bool = False  # ... or the other one, when the mapper mirrors
    person: Person | None = None  # None: sampled from the seed
    block_start: tuple[float, float, float] = (1.40, 0.055, -0.1675)  # the person's block
    block_jitter: float = 0.01  # m, where the person puts it back (x, y uniform +-)
    block_offset: tuple[float, float, float] = (0.01, 0.035, -0.025)  # held block from the hand
    #   joint: forward, inward, up in the person's horizontal frame (beside the fist)
    hand_pitch: float = math.radians(45)  # the hand points forward, this far down
    table_gap: float = 0.35  # m, pelvis behind the table's edge: a person showing a robot
    #   stands back so that the reach goes out over the table (docs/human_teacher.md)
    rate_hz: float = 30.0
    noise: bool = True  # False: exact skeletons, no inferred joints, no drops, no jitter
    noise_scale: float = 1.0
    drop_rate: float = DROP_RATE
    lost_rate: float = 0.0
    lead_in_s: float = 3.0  # standing at rest before the first demonstration
    pause_s: float = 2.0  # at rest between demonstrations
    contact_distance: float = 0.10  # m, hand-block distance that counts as "at the block"
    feedback: bool = True  # the person watches the robot and adapts
    scene: Scene = field(default_factory=Scene)
    reach: Reach = field(default_factory=Reach)
    layouts: str = "fixed"  # fixed: one layout (block_start +- block_jitter, the scene's target
    #   and wall); varied: a new one per demonstration, drawn within layout_spread
    #   (sim_bridge.human.layouts), so that the demonstrations show the skill's range
    layout_spread: LayoutSpread = field(default_factory=LayoutSpread)

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {self.arm!r}")
        for name in ("rate_hz", "contact_distance", "table_gap"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("noise_scale", "lead_in_s", "pause_s", "block_jitter"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not all(math.isfinite(v) for v in self.block_start):
            raise ValueError(f"block_start must be finite, got {self.block_start!r}")
        if self.layouts not in LAYOUT_MODES:
            raise ValueError(f"layouts must be one of {', '.join(LAYOUT_MODES)}, "
                             f"got {self.layouts!r}")
        need = self.layout_spread.min_carry_for(self.scene.wall)
        if self.layouts == "varied" and self.layout_spread.carry_m[0] < need:
            raise ValueError(f"layout_spread.carry_m starts at {self.layout_spread.carry_m[0]:g}"
                             f" m: with the person's wall between block and target the carry "
                             f"needs at least {need:.3f} m")


class HumanTeacher:
    """A person teaching "carry my block onto my target" ``demos`` times (see the module)."""

    def __init__(self, config: HumanTeacherConfig | None = None, demos: int = 3) -> None:
        self.config = cfg = config or HumanTeacherConfig()
        if demos < 0:
            raise ValueError("demos must be >= 0")
        self.demos = demos
        self.arm = cfg.arm
        self.human_arm = cfg.arm if not cfg.mirror else ("left" if cfg.arm == "right" else "right")
        self.hand_joint = J["HandRight" if self.human_arm == "right" else "HandLeft"]
        self.person = cfg.person or Person.sample(np.random.default_rng([cfg.seed, 2]),
                                                  self.human_arm)
        self.lengths = ArmLengths.of(self.person.segments)
        self.kinect = KinectFrame.of(cfg.scene.camera_position, cfg.scene.camera_orientation)
        self.noise = KinectNoise(cfg, np.random.default_rng([cfg.seed, 1])) if cfg.noise \
            else None
        self._rng = np.random.default_rng([cfg.seed, 3])
        self.target = np.asarray(cfg.scene.target, dtype=float)
        self.watcher = Watcher(self, enabled=cfg.feedback)
        self.truth: list[DemoTruth] = []
        self._plans: list[DemoPlan] = []
        self._frame = 0
        self._next_t = 0.0
        self._prev_dropped = False
        self._block = np.full(3, np.nan)
        self._block_demo = -1
        self._not_before: dict[int, float] = {}  # demonstration -> earliest start (asked again)
        # Varied layouts come from their own stream, so that the plans' draws (and with them
        # a fixed teacher's seeded outcomes) stay as they are.
        self.fixed_layout = DemoLayout(np.asarray(cfg.block_start, dtype=float), self.target,
                                       cfg.scene.wall)
        self.layouts = LayoutDraws(cfg.layout_spread, self.fixed_layout, cfg.scene.table_edge_x,
                                   np.random.default_rng([cfg.seed, 4])) \
            if cfg.layouts == "varied" else None
        first = self.layouts(0) if self.layouts is not None else self.fixed_layout
        self._idle_stance = self.stance_for(self.person, first.block_start, first.target)

    # ------------------------------------------------------------------ frames of reference
    def to_kinect(self, p_base: np.ndarray) -> np.ndarray:
        return self.kinect.to_kinect(p_base)

    def to_base(self, p_kinect: np.ndarray) -> np.ndarray:
        return self.kinect.to_base(p_kinect)

    # ------------------------------------------------------------------ where and how
    def _horizontal(self, stance: Stance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f, left, up = stance.axes
        inward = left if self.human_arm == "right" else -left
        return f, inward, up

    def block_offset(self, stance: Stance) -> np.ndarray:
        """Held block centre minus hand joint, base frame."""
        f, inward, up = self._horizontal(stance)
        fwd, inw, rise = self.config.block_offset
        return fwd * f + inw * inward + rise * up

    def hand_dir(self, stance: Stance) -> np.ndarray:
        f, inward, up = self._horizontal(stance)
        p = self.config.hand_pitch
        v = math.cos(p) * f - math.sin(p) * up + 0.2 * inward
        return v / np.linalg.norm(v)

    def stance_for(self, person: Person, block: np.ndarray,
                   target: np.ndarray | None = None) -> Stance:
        """Where the person stands for a block at ``block`` and the ``target`` (None: the
        scene's): behind the table's edge, the working shoulder a little outside the middle
        of the two, then stepping closer if even fully bowed either would be out of
        comfortable reach."""
        cfg, scene = self.config, self.config.scene
        target = self.target if target is None else target
        yaw = scene.facing_yaw
        probe = Stance((0.0, 0.0), yaw, 0.0, person.knee_bend, scene.floor_z)
        f, left, _ = probe.axes
        outward = -left if self.human_arm == "right" else left
        mid = 0.5 * (block + target)
        back, side = person.stance_offset
        x = scene.table_edge_x + cfg.table_gap + back
        y = float(mid[1] + (0.03 - person.segments["shoulder_width"] / 2) * outward[1] + side)
        stance = Stance((x, y), yaw, person.bow, person.knee_bend, scene.floor_z)
        for _ in range(10):
            worst = 0.0
            for p in (block, target + np.array([0, 0, STACK_HEIGHT])):
                hand = p - self.block_offset(stance)
                wrist = hand - person.segments["hand"] * self.hand_dir(stance)
                bowed = Stance(stance.xy, yaw, cfg.reach.max_bow, stance.knee_bend, stance.floor_z)
                d = np.linalg.norm(wrist - shoulder_of(person, bowed, self.human_arm))
                worst = max(worst, float(d) - cfg.reach.comfort * (
                    person.segments["upper_arm"] + person.segments["forearm"]))
            if worst <= 0:
                break
            # A step towards the table (the person's forward).
            xy = np.asarray(stance.xy) + (worst + 0.02) * f[:2]
            stance = Stance((float(xy[0]), float(xy[1])), yaw, stance.bow, stance.knee_bend,
                            stance.floor_z)
        return stance

    def rest_hand(self, block: np.ndarray, stance: Stance,
                  target: np.ndarray | None = None) -> np.ndarray:
        """The hand at rest: above and nearer the body than the block and the ``target``
        (None: the scene's)."""
        f, _, up = stance.axes
        target = self.target if target is None else target
        return 0.5 * (block + target) - 0.15 * f + 0.24 * up

    # ------------------------------------------------------------------ the plan
    @property
    def planned(self) -> int:
        return len(self._plans)

    def plan(self, index: int) -> DemoPlan:
        """Demonstration ``index``, planned with the person's habits as they are when it is
        first asked for (adaptations change the habits of the demonstrations after)."""
        if not 0 <= index < self.demos:
            raise IndexError(f"demonstration {index} out of range (the teacher gives {self.demos})")
        while len(self._plans) <= index:
            self._plans.append(self._make_plan(len(self._plans)))
        return self._plans[index]

    def plan_steps(self, index: int) -> Iterator[None]:
        """Plan ``index`` (and those before it): it is cheap, so in one step."""
        self.plan(index)
        yield

    def layout_of(self, index: int) -> DemoLayout:
        """Demonstration ``index``'s layout: its plan's once planned, else (varied) the
        drawn one, else the fixed one before the block's jitter."""
        if index < len(self._plans):
            plan = self._plans[index]
            return DemoLayout(plan.block_start, plan.target, plan.wall)
        return self.layouts(index) if self.layouts is not None else self.fixed_layout

    def _make_plan(self, index: int) -> DemoPlan:
        cfg, rng = self.config, self._rng
        person = self.watcher.person
        t_start = self._start_of(index)
        if self.layouts is None:
            block = np.asarray(cfg.block_start, dtype=float).copy()
            block[:2] += rng.uniform(-cfg.block_jitter, cfg.block_jitter, 2)
            target, wall = self.target, cfg.scene.wall
        else:
            layout = self.layouts(index)
            block, target, wall = layout.block_start.copy(), layout.target, layout.wall
        block[2] = cfg.scene.table_z + BLOCK_HALF_HEIGHT
        stance = self.watcher.stance(self.stance_for(person, block, target))
        placed = target + np.array([0.0, 0.0, STACK_HEIGHT])
        offset = self.block_offset(stance)
        rest = self.rest_hand(block, stance, target)
        segs, events = plan_segments(person, rest, block - offset, placed - offset, rng,
                                     speed=person.speed * person.pace * self.watcher.speed_gain,
                                     hurdle=self._hurdle(wall, offset, rng))
        total = segs[-1].t1
        noise = MotorNoise(rng, total, person.motor_noise if cfg.noise else 0.0)
        return DemoPlan(index, t_start, segs, block, placed, stance, noise, events,
                        target=np.asarray(target, dtype=float).copy(), wall=wall)

    @staticmethod
    def _hurdle(wall: Wall | None, offset: np.ndarray, rng: np.random.Generator
                ) -> Hurdle | None:
        """The person's wall as the hand must pass it (the block is ``offset`` from the
        hand), with the few cm they keep over it this time; None without a wall."""
        if wall is None:
            return None
        clearance = float(rng.uniform(*WALL_CLEARANCE))
        hand_wall = Wall(tuple(np.asarray(wall.center) - offset), wall.half_size, wall.yaw)
        min_z = wall.top + clearance + BLOCK_HALF_HEIGHT - float(offset[2])
        return Hurdle(hand_wall, min_z, BLOCK_REACH)

    def demo_start(self, index: int) -> float:
        return self.plan(index).t_start

    def duration(self, index: int) -> float:
        return self.plan(index).duration

    @property
    def end_time(self) -> float:
        return self.demo_start(self.demos - 1) + self.duration(self.demos - 1) \
            if self.demos else 0.0

    def _start_of(self, index: int) -> float:
        """When demonstration ``index`` starts: needs only the plans before it (and, for one
        asked for again, not before the person has read why)."""
        if index == 0:
            return max(self.config.lead_in_s, self._not_before.get(0, 0.0))
        prev = self.plan(index - 1)
        return max(prev.t_start + prev.duration + self.config.pause_s,
                   self._not_before.get(index, 0.0))

    def _last_started(self, t: float) -> int:
        """The last demonstration begun by teacher time ``t`` (-1: none yet)."""
        return max((p.index for p in self._plans if p.t_start <= t), default=-1)

    def demonstrate_again(self, t: float, reasons: list[str]) -> list[Adaptation]:
        """The learner refused the last demonstration (read on the screen at teacher time
        ``t``, with its ``reasons``): the person gives one more, adapting to the reasons
        first when feedback is on. Demonstrations not yet begun are planned again with the
        new habits. Returns the adaptations this refusal caused (none with feedback off)."""
        demo = self._last_started(t)
        changes = self.watcher.read_verdict(t, demo, reasons)
        self._plans = [p for p in self._plans if p.t_start <= t]
        self.demos += 1
        # Reading the reasons and putting the block back takes a moment.
        self._not_before[self.demos - 1] = t + self.person.reaction + self.config.pause_s
        return changes

    def active(self, t: float) -> tuple[int, float]:
        """(demo index, time within it) at teacher time ``t``, or (-1, 0) between demos.
        Plans a demonstration only once it has started, so that it is made with the habits
        the person has by then."""
        k = -1
        for i in range(self.demos):
            if (self._plans[i].t_start if i < len(self._plans) else self._start_of(i)) > t:
                break
            k = i
        if k < 0:
            return -1, 0.0
        plan = self.plan(k)
        tk = t - plan.t_start
        return (k, tk) if tk < plan.duration else (-1, 0.0)

    # ------------------------------------------------------------------ varied layouts
    def layout_at(self, t: float) -> DemoLayout | None:
        """The layout on the person's table at teacher time ``t`` with varied layouts (None
        with fixed ones: the scene's target and wall stay where they are): that of the
        demonstration under way, and between two the earlier one until midway through
        the pause, when the person sets out the next (never during a demonstration)."""
        return self.layout_of(self._layout_index(t)) if self.layouts is not None else None

    def _layout_index(self, t: float) -> int:
        """Which demonstration's layout is set out at teacher time ``t``."""
        k = self._last_started(t)
        if k < 0:
            return 0
        if k + 1 >= self.demos or t < self._switch_time(k):
            return k
        return k + 1

    def _switch_time(self, k: int) -> float:
        """When the person sets out demonstration ``k + 1``'s layout: midway between the
        end of demonstration ``k`` (begun) and the start of the next."""
        plan = self._plans[k]
        return 0.5 * (plan.t_start + plan.duration + self._start_of(k + 1))

    def _varied_rest(self, t: float) -> tuple[Stance, np.ndarray, Phase]:
        """Stance, hand and phase at rest at teacher time ``t`` with varied layouts: at the
        rest of the layout set out, moving (minimum jerk, over the last ``REST_SHIFT_S`` of
        the pause at most) from the last demonstration's rest to the next one's."""
        k = self._last_started(t)
        shown = self._layout_index(t)
        if k < 0:  # before the first demonstration: standing at its rest
            return *self._rest_of(0, planned=bool(self._plans)), ("rest" if self._plans
                                                                 else "idle")
        stance, hand = self._rest_of(k, planned=True)
        if shown == k:
            return stance, hand, "rest"
        nxt_stance, nxt_hand = self._rest_of(shown, planned=True)
        start = self._start_of(shown)
        span = min(REST_SHIFT_S, start - self._switch_time(k))
        s = float(min_jerk((t - (start - span)) / span)) if span > 0 else 1.0
        xy = np.asarray(stance.xy) + s * (np.asarray(nxt_stance.xy) - np.asarray(stance.xy))
        moving = Stance((float(xy[0]), float(xy[1])), nxt_stance.yaw, nxt_stance.bow,
                        nxt_stance.knee_bend, nxt_stance.floor_z)
        return moving, hand + s * (nxt_hand - hand), "rest"

    def _rest_of(self, index: int, planned: bool) -> tuple[Stance, np.ndarray]:
        """The stance and rest hand of demonstration ``index``: its plan's (made now if need
        be) when ``planned``, else the idle stance for its layout."""
        if planned:
            plan = self.plan(index)
            return plan.stance, self.rest_hand(plan.block_start, plan.stance, plan.target)
        layout = self.layout_of(index)
        return self._idle_stance, self.rest_hand(layout.block_start, self._idle_stance,
                                                 layout.target)

    # ------------------------------------------------------------------ the robot
    def feedback(self, t: float, position: np.ndarray) -> float:
        """The robot's measured gripper (base frame) at teacher time ``t``; the person sees it
        late and coarsely and may adapt (:class:`~sim_bridge.human.adapt.Watcher`). Returns
        the gripper's distance (m) from where the person expects it (NaN when they expect
        nothing)."""
        return self.watcher.see(t, np.asarray(position, dtype=float))

    @property
    def feedback_log(self):  # noqa: ANN201 - duck-typed FeedbackLog (len, arrays())
        return self.watcher.log

    @property
    def adaptations(self) -> list[Adaptation]:
        return self.watcher.adaptations

    # ------------------------------------------------------------------ frames
    @property
    def next_time(self) -> float:
        return self._next_t

    @property
    def finished(self) -> bool:
        return self.planned >= self.demos and self._next_t >= self.end_time

    def posture(self, demo: int, tau: float, t: float | None = None
                ) -> tuple[np.ndarray, float, Phase, Stance, np.ndarray]:
        """Skeleton (25, 3, base), bow, phase, stance and the hand target at ``tau`` into
        ``demo`` (or at rest, ``demo`` < 0, at teacher time ``t``: with varied layouts the
        rest moves with the layout; None: the next frame's time)."""
        if demo >= 0:
            plan = self.plan(demo)
            hand, _, phase = plan.hand(tau)
            ideal = plan.segment_at(tau).at(tau)[0]
            stance = plan.stance
        elif self.layouts is not None:
            stance, hand, phase = self._varied_rest(self._next_t if t is None else t)
            ideal = hand
        else:
            idx = min(len(self._plans), self.demos) - 1
            plan = self._plans[idx] if idx >= 0 else None
            stance = plan.stance if plan is not None else self._idle_stance
            block = plan.block_start if plan is not None else np.asarray(self.config.block_start)
            hand = ideal = self.rest_hand(block, stance)
            phase = "rest" if plan is not None else "idle"
        person = self.watcher.person
        hand_dir = self.hand_dir(stance)
        bow = self.config.reach.bow_for(person, stance, self.human_arm,
                                        ideal - person.segments["hand"] * hand_dir)
        stance = Stance(stance.xy, stance.yaw, bow, stance.knee_bend, stance.floor_z)
        pts = trunk(person, stance)
        f, left, up = trunk_frame(stance)
        side, other = self.human_arm, ("left" if self.human_arm == "right" else "right")
        sol = solve_arm(pts[ARM_CHAIN[side][0]], ArmFrame.of(f, left, up, side), self.lengths,
                        hand, hand_dir, person.swivel)
        pts[list(ARM_CHAIN[side])] = sol.points
        pts[list(ARM_CHAIN[other])] = forward_kinematics(
            pts[ARM_CHAIN[other][0]], ArmFrame.of(f, left, up, other), self.lengths, IDLE_ARM)
        self._last_solution = sol
        return pts, bow, phase, stance, hand

    def step(self) -> TeacherFrame:
        """The next Kinect frame (also when dropped: then ``dropped`` is set and the truth
        still advances)."""
        cfg = self.config
        t = self._next_t
        index = self._frame
        self._frame += 1
        jitter = self.noise.jitter() if self.noise is not None else 0.0
        self._next_t = self._frame / cfg.rate_hz + jitter
        dropped = self.noise is not None and not self._prev_dropped and self.noise.drop()
        self._prev_dropped = dropped
        demo, tau = self.active(t)
        true_base, bow, phase, stance, _ = self.posture(demo, tau, t)
        hand = true_base[self.hand_joint]
        grasping = phase in GRASPING_PHASES
        self._update_block(demo, t, hand, grasping, stance)
        self._update_truth(demo, t, hand, phase)
        self.watcher.observe_person(t, demo, tau, hand)
        true_kinect = self.to_kinect(true_base)
        if self.noise is not None:
            positions, states = self.noise.apply(true_kinect)
        else:
            positions, states = true_kinect.copy(), np.full(N_JOINTS, TRACKED, np.uint8)
        return TeacherFrame(
            index=index, t=t, plan_time=t, dropped=dropped, positions=positions, states=states,
            true_kinect=true_kinect, true_base=true_base, hand_base=hand.copy(),
            hand_kinect=true_kinect[self.hand_joint].copy(), block_base=self._block.copy(),
            block_kinect=self.to_kinect(self._block), grasping=grasping, phase=phase,
            demo=demo, arm_angles=self._last_solution.angles, bow=bow)

    def _update_block(self, demo: int, t: float, hand: np.ndarray, grasping: bool,
                      stance: Stance) -> None:
        if self.layouts is not None:
            shown = self._layout_index(t)
            if shown != self._block_demo:
                # The next layout set out (at rest): the block at its start.
                self._block_demo = shown
                self._block = self.layout_of(shown).block_start.copy()
        elif demo >= 0 and demo != self._block_demo:
            # A new demonstration: the person has put the block back at its start.
            self._block_demo = demo
            self._block = self.plan(demo).block_start.copy()
        elif self._block_demo < 0 and np.isnan(self._block).all():
            self._block = (self.plan(0).block_start.copy() if self.demos
                           else np.asarray(self.config.block_start, dtype=float))
        if grasping:
            self._block = hand + self.block_offset(stance)  # a rigid grip

    def _update_truth(self, demo: int, t: float, hand: np.ndarray, phase: Phase) -> None:
        """Events at their exact plan times (not rounded to frames); contact at the first
        frame the hand is near the block."""
        if demo < 0:
            return
        plan = self.plan(demo)
        if demo >= len(self.truth):
            self.truth.append(DemoTruth(demo, plan.t_start, plan.t_start + plan.duration,
                                        block_start=plan.block_start.copy()))
        truth = self.truth[demo]
        for event in ("grasp", "lift", "placed", "release"):
            if math.isnan(getattr(truth, event)) and t >= plan.t_start + plan.events[event]:
                setattr(truth, event, plan.t_start + plan.events[event])
        near = float(np.linalg.norm(hand - self._block)) < self.config.contact_distance
        if near and math.isnan(truth.contact) and phase in ("approach", "grasp"):
            truth.contact = t
        if phase in ("hold", "release") and np.isnan(truth.block_placed).all():
            truth.block_placed = self._block.copy()

    def frames(self, until: float | None = None) -> list[TeacherFrame]:
        """Step until the last demonstration is over (or teacher time ``until``)."""
        out = []
        while (self._next_t < until) if until is not None else not self.finished:
            out.append(self.step())
        return out
