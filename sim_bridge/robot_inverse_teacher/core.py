"""The teacher itself: the plan (:mod:`.plan`) played by the person's body (:mod:`.body`),
corrected from what the robot does (:mod:`.feedback`) and seen through a noisy Kinect
(:mod:`sim_bridge.kinect_noise`), frame by frame, with the ground truth of every frame and
demonstration."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from protocol.baxter import ARMS
from protocol.kinect import JOINT_INDEX, N_JOINTS, TRACKED
from services.mapper.skeleton_map import map_batch
from sim_bridge.kinect_noise import KinectNoise
from sim_bridge.robot_inverse_teacher.body import Person, stand
from sim_bridge.robot_inverse_teacher.config import GRASPING_PHASES, Phase, TeacherConfig
from sim_bridge.robot_inverse_teacher.feedback import ClosedLoop, FeedbackLog
from sim_bridge.robot_inverse_teacher.plan import (
    DemoPlan,
    KeyPoses,
    Planner,
    RobotArm,
    Segment,
    min_jerk,
)
from sim_bridge.teach_scene import KinectFrame, Task
from sim_bridge.teacher_frames import DemoTruth, TeacherFrame

J = JOINT_INDEX


class Teacher:
    """A person teaching ``task`` ``demos`` times; step it frame by frame (see the package doc)."""

    def __init__(self, task: Task | None = None, config: TeacherConfig | None = None,
                 demos: int = 3) -> None:
        self.task = task or Task()
        self.config = cfg = config or TeacherConfig()
        if demos < 0:
            raise ValueError("demos must be >= 0")
        self.demos = demos
        self.arm = self.task.arm
        # The mapper drives the robot's arm from the same-side human arm, or the other one
        # when mirroring.
        self.human_arm = self.arm if not cfg.mapper.mirror else (
            "left" if self.arm == "right" else "right")
        self.hand_joint = J["HandRight" if self.human_arm == "right" else "HandLeft"]
        robot = RobotArm(self.arm, cfg.mapper)
        self.wrist, self.lo, self.hi = robot.wrist, robot.lo, robot.hi
        self.kinect = KinectFrame.of(cfg.camera_position, cfg.camera_orientation)

        poses = KeyPoses.solve(self.task, cfg, robot)
        self.q_rest = poses.q_rest
        self.body = stand(cfg, self.arm, self.human_arm, poses.q_grasp, poses.q_place)
        self.person = Person(self.body, self.arm, self.human_arm, cfg.block_offset, poses.q_grasp)
        self._check_rest(poses.q_grasp)
        self.planner = Planner(cfg, demos, robot, poses, self.person)
        self.loop = ClosedLoop(cfg, self.planner, robot)
        self.noise = KinectNoise(cfg, np.random.default_rng([cfg.seed, 1]))

        self.truth: list[DemoTruth] = []
        self._frame = 0
        self._prev_dropped = False
        self._next_t = 0.0
        self._last_phase: Phase = "idle"
        self._last_demo = -1
        # The person's block.
        self._block = np.full(3, np.nan)
        self._block_rel = np.zeros(3)
        self._block_demo = -1
        self._was_grasping = False

    def _check_rest(self, q_grasp: np.ndarray) -> None:
        """The rest pose must be clear of both blocks, or the segmenter could never re-arm."""
        person = self.person
        hand = person.hand_of(self.q_rest)
        for name, p in (("block start", person.block_from_hand(person.hand_of(q_grasp))),
                        ("target", np.asarray(self.config.teacher_target))):
            if np.linalg.norm(hand - p) < self.config.rest_clearance:
                raise ValueError(f"rest pose puts the person's hand {np.linalg.norm(hand - p):.3f} m "
                                 f"from the {name}; move rest_offset")

    # ------------------------------------------------------------------ frames of reference
    def to_kinect(self, p_base: np.ndarray) -> np.ndarray:
        """Base-frame points (..., 3) in the Kinect frame."""
        return self.kinect.to_kinect(p_base)

    def to_base(self, p_kinect: np.ndarray) -> np.ndarray:
        """Kinect-frame points (..., 3) in the base frame."""
        return self.kinect.to_base(p_kinect)

    def skeleton(self, q4: np.ndarray) -> np.ndarray:
        """Noise-free (25, 3) base-frame skeleton whose mapping gives ``q4`` on the robot arm."""
        return self.person.skeleton(q4)

    # ------------------------------------------------------------------ the plan (see Planner)
    @property
    def lead_in(self) -> list[Segment]:
        return self.planner.lead_in

    @property
    def planned(self) -> int:
        """How many demonstrations have been planned so far."""
        return self.planner.planned

    def plan(self, index: int) -> DemoPlan:
        return self.planner.plan(index)

    def plan_steps(self, index: int) -> Iterator[None]:
        return self.planner.plan_steps(index)

    def duration(self, index: int) -> float:
        return self.planner.duration(index)

    def demo_start(self, index: int) -> float:
        return self.planner.demo_start(index)

    @property
    def end_time(self) -> float:
        return self.planner.end_time

    def active(self, t: float) -> tuple[int, float]:
        return self.planner.active(t)

    def intended(self, t: float) -> tuple[np.ndarray, Phase, int]:
        return self.planner.intended(t)

    def intended_hand(self, t: float) -> np.ndarray:
        return self.planner.intended_hand(t)

    # ------------------------------------------------------------------ the loop (see ClosedLoop)
    def feedback(self, t: float, position: np.ndarray) -> float:
        """The robot's measured hand (base frame) at teacher time ``t``; returns its distance
        (m) from the intended hand at that time (see :meth:`ClosedLoop.feedback`)."""
        return self.loop.feedback(t, position)

    def correction(self, t: float) -> np.ndarray:
        return self.loop.correction(t)

    @property
    def lead(self) -> float:
        """Seconds the person is ahead of the plan's clock to make up for the robot's lag."""
        return self.loop.lead

    @property
    def lag_estimate(self) -> float:
        return self.loop.lag_estimate

    @property
    def feedback_log(self) -> FeedbackLog:
        return self.loop.feedback_log

    # ------------------------------------------------------------------ frames
    @property
    def next_time(self) -> float:
        """Teacher time of the next frame."""
        return self._next_t

    @property
    def finished(self) -> bool:
        """All demonstrations are over. Never plans: until the last demonstration is planned
        (which happens before it plays) it cannot be over, and asking for the end time then
        would plan the rest at once (about half a second each, on the caller's loop)."""
        return self.planned >= self.demos and self._next_t + self.loop.lead >= self.end_time

    def step(self) -> TeacherFrame:
        """The next Kinect frame (also when the Kinect drops it: then ``dropped`` is set and the
        truth still advances)."""
        cfg = self.config
        t = self._next_t
        index = self._frame
        self._frame += 1
        jitter = self.noise.jitter() if cfg.noise else 0.0
        self._next_t = self._frame / cfg.rate_hz + jitter
        dropped = cfg.noise and not self._prev_dropped and self.noise.drop()
        self._prev_dropped = dropped
        self.loop.advance_lead()
        tau = t + self.loop.lead

        q_plan, phase, demo = self.intended(tau)
        if demo >= 1 and demo != self._last_demo:
            self.planner.forget_before(demo - 1)  # kept: this one and the one before (lagging feedback)
        q_cmd = np.clip(q_plan + self.correction(t), self.lo, self.hi)
        true_base = self.skeleton(q_cmd)
        hand = true_base[self.hand_joint]
        grasping = phase in GRASPING_PHASES
        self._update_block(demo, tau, hand, grasping)
        self._update_truth(demo, t, tau, hand, phase)
        true_kinect = self.to_kinect(true_base)
        if cfg.noise:
            positions, states = self.noise.apply(true_kinect)
        else:
            positions, states = true_kinect.copy(), np.full(N_JOINTS, TRACKED, np.uint8)
        return TeacherFrame(
            index=index, t=t, plan_time=tau, dropped=dropped, positions=positions,
            states=states, true_kinect=true_kinect, true_base=true_base, hand_base=hand.copy(),
            hand_kinect=true_kinect[self.hand_joint].copy(), block_base=self._block.copy(),
            block_kinect=self.to_kinect(self._block), grasping=grasping, phase=phase, demo=demo,
            q_command=np.concatenate([q_cmd, self.wrist]),
            q_intended=np.concatenate([q_plan, self.wrist]),
            robot_hand_intended=self.intended_hand(t))

    def _wrist_flex(self, demo: int, t: float, hand: np.ndarray) -> np.ndarray:
        """How far the wrist has moved the held block from the grip taken at the grasp: over
        the carry it turns the block smoothly from there to sitting exactly on the target
        (the nominal place pose's mismatch, planned once per demonstration)."""
        if demo < 0:
            return np.zeros(3)
        plan, start = self.plan(demo), self.demo_start(demo)
        if plan.place_flex is None:
            return np.zeros(3)
        frac = (t - start - plan.events["lift"]) / (plan.events["placed"] - plan.events["lift"])
        return plan.place_flex * float(min_jerk(np.array(frac)))

    def _update_block(self, demo: int, t: float, hand: np.ndarray, grasping: bool) -> None:
        if demo >= 0 and demo != self._block_demo:
            # A new demonstration: the person has put the block back at its start.
            self._block_demo = demo
            self._block = self.plan(demo).block_start.copy()
        elif self._block_demo < 0:
            self._block = self.plan(0).block_start.copy() if self.demos else (
                self.person.block_from_hand(self.person.hand_of(self.q_rest)))
        if grasping and not self._was_grasping:
            self._block_rel = self._block - hand  # the grip as the hand closed
        if grasping:
            self._block = hand + self._block_rel + self._wrist_flex(demo, t, hand)
        self._was_grasping = grasping

    def _update_truth(self, demo: int, t: float, tau: float, hand: np.ndarray,
                      phase: Phase) -> None:
        """Record what happens, in the person's time: phase changes happen at their plan time
        minus the lead in force (exact, not rounded to frames)."""
        last_demo, last_phase = self._last_demo, self._last_phase
        self._last_demo, self._last_phase = demo, phase
        lead = tau - t
        if demo < 0:
            return
        plan, start = self.plan(demo), self.demo_start(demo)
        if demo >= len(self.truth):
            self.truth.append(DemoTruth(demo, start - lead, block_start=plan.block_start.copy()))
        truth = self.truth[demo]
        truth.t_end = start + plan.duration - lead
        if phase != last_phase or demo != last_demo:
            event = {"grasp": "grasp", "carry": "lift", "hold": "placed",
                     "release": "release"}.get(phase)
            if event is not None and math.isnan(getattr(truth, event)):
                setattr(truth, event, start + plan.events[event] - lead)
        near = float(np.linalg.norm(hand - self._block)) < self.config.contact_distance
        if near and math.isnan(truth.contact) and phase in ("approach", "descend", "grasp"):
            truth.contact = t
        if phase in ("hold", "release") and np.isnan(truth.block_placed).all():
            truth.block_placed = self._block.copy()

    def frames(self, until: float | None = None) -> list[TeacherFrame]:
        """Step until the person has finished the last demonstration (or teacher time
        ``until``)."""
        out = []
        while (self._next_t < until) if until is not None else not self.finished:
            out.append(self.step())
        return out



def round_trip_error(teacher: Teacher, frames: list[TeacherFrame],
                     use_noisy: bool = False) -> np.ndarray:
    """|mapped - commanded| (rad) of S0, S1, E0, E1 for each frame (NaN where not mapped):
    the teacher's inversion checked by running the mapper on what it emits."""
    pos = np.stack([f.positions if use_noisy else f.true_kinect for f in frames])
    st = np.stack([f.states for f in frames]) if use_noisy else None
    res = map_batch(pos, st, teacher.config.mapper)
    k = ARMS.index(teacher.arm)
    mapped = res.angles[:, k, :4]
    want = np.stack([f.q_command[:4] for f in frames])
    return np.abs(mapped - want)
