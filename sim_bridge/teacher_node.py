"""Teacher node: a synthetic teacher on the bus, the one ``model`` names.

``model = "robot_inverse"`` (:mod:`sim_bridge.robot_inverse_teacher`) plans the robot's hand
path and inverts the mapping into a skeleton, robot-feasible by construction: a test tool.
``model = "human"`` (:mod:`sim_bridge.human`) is a person moving their own arm in their own
space. :func:`make_teacher` builds either; each is imported only when it is built, so this
module imports neither the mapper nor the executor (the human teacher must not depend on them).

Publishes what a Kinect reports (``sensors/skeleton/raw``, frame "kinect", 30 Hz with the
occasional dropped frame) and the person's true body and block (``sim/puppet``, base frame)
for the simulator's puppet; listens to ``robot/{arm}/endpoint`` so that the person can adapt
to what the robot does (``feedback``). Frames are paced and stamped by the sim ``clock`` when
one arrives within ``clock_wait_s`` (so a run faster than real time gives the same stamps),
else by the wall clock; a sim clock that only shows up later (a simulator slow to start) is taken over
if no demonstration has begun yet, since perception stamps its detections by it and the
sequencer pairs them with the frames by stamp. After ``demos`` demonstrations it stands at
rest (still publishing, so a robot following it holds still) until stopped.

It also listens to the learner's verdicts (``learner/verdict``): after a refusal a teacher
that can (``demonstrate_again``: the human one) gives one more demonstration, at most
``max_extra_demos`` per session, the person reading the refusal's reasons and adapting to them
(not with ``feedback`` off: then they demonstrate again with the same habits).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from protocol.arrays import NDArray
from protocol.baxter import ARMS
from protocol.kinect import PUPPET_JOINTS
from protocol.messages import (
    Clock,
    DemoVerdict,
    EndpointState,
    Header,
    PuppetState,
    SkeletonFrame,
)
from services.runtime import Node, NodeConfig
from sim_bridge.teach_scene import (
    HEAD_CAMERA_ORIENTATION,
    HEAD_CAMERA_POSITION,
    OBSTACLE_TEACH,
    Task,
)
from sim_bridge.teacher_frames import DemoTruth, TeacherFrame

TEACHER_MODELS = ("human", "robot_inverse")  # TeacherNodeConfig.model: who teaches
HUMAN_PACKAGE = "sim_bridge.human"  # where model "human" lives
TEACH_SCENES = ("teach", "obstacle_teach")  # TeacherNodeConfig.scene: the simulator's scene
TEACH_LAYOUTS = ("fixed", "varied")  # TeacherNodeConfig.layouts (sim_bridge.human.layouts)
# TeacherNodeConfig.carry_m when empty, per scene: the person's block-target distance (m) with
# varied layouts; the wall needs room between the blocks (sim_bridge.human.layouts.LayoutSpread)
DEFAULT_CARRY_M = {"teach": (0.09, 0.22), "obstacle_teach": (0.12, 0.22)}


class TeacherModel(Protocol):
    """What the node asks of a teacher: planning in slices, frames one at a time, the
    robot's hand as feedback, and each demonstration's truth."""

    demos: int
    truth: list[DemoTruth]  # per demonstration: contact, grasp, lift, placed, release, t_end
    @property
    def planned(self) -> int: ...
    @property
    def next_time(self) -> float: ...
    @property
    def finished(self) -> bool: ...
    @property
    def feedback_log(self) -> Any: ...  # .arrays() -> (t, error), len()
    def plan_steps(self, index: int) -> Iterator[None]: ...
    def step(self) -> TeacherFrame: ...
    def active(self, t: float) -> tuple[int, float]: ...
    def feedback(self, t: float, position: np.ndarray) -> float: ...


@dataclass
class TeacherNodeConfig(NodeConfig):
    model: str = "human"  # who teaches: human (a person's own arm and motion) or robot_inverse (the robot's IK path inverted into a skeleton; a test tool)
    seed: int = 0  # seeds the variability between demonstrations, the noise and the drops
    demos: int = 3  # demonstrations to give, then stand at rest
    pause_s: float = 2.0  # rest between demonstrations (s)
    lead_in_s: float = 4.0  # before the first one: the robot is led from its start posture to rest (s)
    arm: str = "right"  # robot arm the teaching drives (right, left)
    scene: str = "teach"  # the simulator's teaching scene: teach, or obstacle_teach (the person carries their block over a wall; human model only)
    mirror: bool = False  # the mapper's mirror mode: the person's other arm drives it
    noise: bool = True  # Kinect noise, inferred joints, dropped frames (False: exact skeletons)
    feedback: bool = True  # the person adapts to what the robot does (its endpoint); False: they ignore it
    block_a: list[float] = field(default_factory=list)  # robot_inverse only: A's centre, base frame (m); empty: the arm's default task
    block_b: list[float] = field(default_factory=list)  # robot_inverse only: B's centre, base frame (m); empty: the arm's default task
    w1: float | None = None  # robot_inverse only: the mapper's fixed W1 it inverts (must match the mapper node; empty: the mapper's default)
    camera_position: list[float] = field(default_factory=lambda: list(HEAD_CAMERA_POSITION))  # Kinect (head camera optical frame) position, base frame
    camera_orientation: list[float] = field(default_factory=lambda: list(HEAD_CAMERA_ORIENTATION))  # its quaternion w, x, y, z
    clock_wait_s: float = 10.0  # wait this long for a sim clock before pacing by the wall clock (a simulator takes seconds to load, more on a busy machine)
    body_id: int = 1  # Kinect body id in the frames
    plan_slice_ms: float = 5.0  # planning the next demonstration runs between frames in slices of about this (ms)
    max_extra_demos: int = 3  # demonstrations given again after the learner refused one (learner/verdict), at most, per session
    layouts: str = "fixed"  # human only: fixed (every demonstration on the scene's layout, the block put back to +-1 cm) or varied (a new layout each time: carry length and direction drawn within carry_m and carry_turn_deg, so the demonstrations show the skill's range; the target, and in obstacle_teach the wall, move between demonstrations)
    carry_m: list[float] = field(default_factory=list)  # varied only: the person's block-target distance, low and high (m); empty: the scene's default (teach 0.09-0.22, obstacle_teach 0.12-0.22)
    carry_turn_deg: float = 45.0  # varied only: the carry's direction within +- this of the fixed layout's (deg)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.model not in TEACHER_MODELS:
            raise ValueError(f"model must be one of {', '.join(TEACHER_MODELS)}, "
                             f"got {self.model!r}")
        robot_side = [name for name in ("w1", "block_a", "block_b")
                      if getattr(self, name) not in (None, [])]
        if self.model != "robot_inverse" and robot_side:
            # The robot's blocks and the mapper's wrist are what that teacher inverts; a
            # person carries their own block on their side of the table.
            raise ValueError(f"{', '.join(robot_side)}: settings of the robot_inverse teacher "
                             f"only, not of model {self.model!r}")
        if self.arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {self.arm!r}")
        if self.scene not in TEACH_SCENES:
            raise ValueError(f"scene must be one of {', '.join(TEACH_SCENES)}, got {self.scene!r}")
        if self.scene == "obstacle_teach" and (self.model != "human" or self.arm != "right"):
            # The person's wall stands across the right arm's carry; the robot-inverse teacher
            # plans no carry over one.
            raise ValueError(f"scene obstacle_teach is taught by model human with the right "
                             f"arm, not model {self.model!r} with the {self.arm} arm")
        if (self.demos < 0 or self.pause_s < 0 or self.lead_in_s < 0 or self.clock_wait_s < 0
                or self.max_extra_demos < 0):
            raise ValueError("demos, pause_s, lead_in_s, clock_wait_s and max_extra_demos must "
                             "be >= 0")
        if not self.plan_slice_ms > 0:
            raise ValueError(f"plan_slice_ms must be > 0, got {self.plan_slice_ms!r}")
        for name, n in (("block_a", 3), ("block_b", 3), ("camera_position", 3),
                        ("camera_orientation", 4)):
            v = getattr(self, name)
            if name.startswith("block") and not v:
                continue
            if len(v) != n or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{name} needs {n} finite numbers, got {v!r}")
        if self.w1 is not None and not math.isfinite(self.w1):
            raise ValueError(f"w1 must be finite, got {self.w1!r}")
        if self.layouts not in TEACH_LAYOUTS:
            raise ValueError(f"layouts must be one of {', '.join(TEACH_LAYOUTS)}, "
                             f"got {self.layouts!r}")
        if self.layouts == "varied" and self.model != "human":
            raise ValueError(f"layouts varied: the human teacher's setting, not model "
                             f"{self.model!r}'s (it plans the robot's A and B: block_a, block_b)")
        if self.carry_m and not (len(self.carry_m) == 2
                                 and all(math.isfinite(v) for v in self.carry_m)
                                 and 0 < self.carry_m[0] <= self.carry_m[1]):
            # (Whether it leaves room for obstacle_teach's wall the human teacher checks.)
            raise ValueError(f"carry_m needs two finite numbers 0 < low <= high (m), "
                             f"got {self.carry_m!r}")
        if not 0 <= self.carry_turn_deg <= 90:
            raise ValueError(f"carry_turn_deg must be within 0..90, got {self.carry_turn_deg!r}")
        if self.model == "robot_inverse":
            robot_inverse_config(self)  # validates the rest (the human teacher checks its own)

    def task(self) -> Task:
        default = Task.default(self.arm)
        return Task(self.arm, tuple(self.block_a) or default.block_a,  # type: ignore[arg-type]
                    tuple(self.block_b) or default.block_b)  # type: ignore[arg-type]


def robot_inverse_config(c: TeacherNodeConfig) -> Any:
    """The robot-inverse teacher's TeacherConfig for node config ``c`` (imports the mapper,
    whose mapping it inverts, and with it that teacher's package)."""
    from services.mapper.skeleton_map import DEFAULT_W1, MapperConfig
    from sim_bridge.robot_inverse_teacher import TeacherConfig

    w1 = DEFAULT_W1 if c.w1 is None else c.w1
    return TeacherConfig(
        seed=c.seed, noise=c.noise, closed_loop=c.feedback,
        lead_in_s=c.lead_in_s, pause_s=c.pause_s,
        camera_position=tuple(c.camera_position),  # type: ignore[arg-type]
        camera_orientation=tuple(c.camera_orientation),  # type: ignore[arg-type]
        mapper=MapperConfig(wrist=(0.0, w1, 0.0), mirror=c.mirror))


def make_teacher(c: TeacherNodeConfig) -> TeacherModel:
    """The teacher ``c.model`` names, set up from the node's config."""
    if c.model == "robot_inverse":
        from sim_bridge.robot_inverse_teacher import Teacher

        return Teacher(c.task(), robot_inverse_config(c), demos=c.demos)
    if c.model == "human":
        return _human_teacher(c)
    raise ValueError(f"model must be one of {', '.join(TEACHER_MODELS)}, got {c.model!r}")


def _human_teacher(c: TeacherNodeConfig) -> TeacherModel:
    """The human teacher for node config ``c``: who is drawn from the seed; the person's
    block and target are in the scene, on their side of the table (in obstacle_teach with
    the person's wall between them), or with varied layouts drawn per demonstration."""
    config = _human_config(c)  # first: it says which package is missing, if one is
    from sim_bridge.human import HumanTeacher

    return HumanTeacher(config, demos=c.demos)


def _human_config(c: TeacherNodeConfig) -> Any:
    """The human teacher's HumanTeacherConfig for node config ``c`` (validates it)."""
    try:
        from sim_bridge.human import HumanTeacherConfig
        from sim_bridge.human.layouts import LayoutSpread
        from sim_bridge.human.scene import Scene
    except ModuleNotFoundError as err:
        if err.name != HUMAN_PACKAGE:
            raise  # the package is there but something it needs is not: say that instead
        raise RuntimeError(f"teacher model 'human' needs the package {HUMAN_PACKAGE}, which "
                           f"is not installed in this checkout; use model robot_inverse "
                           f"(--teacher robot-inverse) until it is") from err
    over_wall = c.scene == "obstacle_teach"
    scene = Scene(camera_position=tuple(c.camera_position),  # type: ignore[arg-type]
                  camera_orientation=tuple(c.camera_orientation),  # type: ignore[arg-type]
                  wall=OBSTACLE_TEACH.teacher_wall if over_wall else None)
    where = {"block_start": OBSTACLE_TEACH.block_start} if over_wall else {}
    carry = tuple(c.carry_m) if c.carry_m else DEFAULT_CARRY_M[c.scene]
    spread = LayoutSpread(carry_m=carry, turn_deg=c.carry_turn_deg)  # type: ignore[arg-type]
    return HumanTeacherConfig(seed=c.seed, arm=c.arm, mirror=c.mirror, noise=c.noise,
                              feedback=c.feedback, lead_in_s=c.lead_in_s, pause_s=c.pause_s,
                              scene=scene, layouts=c.layouts, layout_spread=spread, **where)


class TeacherNode(Node):
    """A synthetic person teaching "carry A onto B" through the skeleton mapping: raw Kinect
    skeletons on sensors/skeleton/raw at 30 Hz, the true body and block on sim/puppet, and
    the robot's hand from robot/{arm}/endpoint as feedback (see ``model``)."""

    kind = "teacher"
    Config = TeacherNodeConfig
    inputs = ("endpoint", "clock", "demo_verdict")
    outputs = ("skeleton_raw", "puppet")
    config: TeacherNodeConfig

    def __init__(self, config: TeacherNodeConfig | None = None, bus=None) -> None:
        super().__init__(config, bus)
        c = self.config
        self.teacher = make_teacher(c)
        self.t0_ns: int | None = None  # stamp of teacher time 0
        self.sim_clock = False
        self.frames_published = 0
        self.last_frame: TeacherFrame | None = None
        self._clock_ns: int | None = None
        self._clock_event = asyncio.Event()
        self._reported = 0
        self._warned_late_clock = False
        self.extra_demos = 0  # given again after a refusal
        self._adaptations_seen = 0
        self.verdicts: list[DemoVerdict] = []

    async def setup(self) -> None:
        self._clock_event = asyncio.Event()
        self.skeleton_out = self.publisher(self.keys.skeleton_raw, express=True)
        self.puppet_out = self.publisher(self.keys.puppet)
        self.subscribe(self.keys.clock, self.on_clock)
        self.subscribe(self.keys.endpoint(self.config.arm), self.on_endpoint)
        self.subscribe(self.keys.demo_verdict, self.on_verdict)

    # ------------------------------------------------------------------ inputs
    def on_clock(self, key: str, msg: Clock) -> None:
        self._clock_ns = msg.header.stamp_ns
        self._clock_event.set()

    def on_endpoint(self, key: str, msg: EndpointState) -> None:
        if self.t0_ns is None or msg.arm != self.config.arm:
            return
        self.teacher.feedback(self.teacher_time(msg.header.stamp_ns), np.asarray(msg.position))

    def on_verdict(self, key: str, msg: DemoVerdict) -> None:
        """The learner's verdict on a demonstration: after a refusal the person demonstrates
        once more (at most ``max_extra_demos`` times), reading the reasons as a person at the
        screen would (the human teacher adapts to them unless feedback is off)."""
        if msg.arm != self.config.arm:
            return
        self.verdicts.append(msg)
        if msg.accepted:
            return
        again = getattr(self.teacher, "demonstrate_again", None)
        if again is None:
            self.log.warning("demo %s refused, but the %s teacher cannot demonstrate again",
                             msg.demo_id, self.config.model)
            return
        if self.extra_demos >= self.config.max_extra_demos:
            self.log.warning("demo %s refused: no further demonstration (max_extra_demos %d "
                             "given)", msg.demo_id, self.config.max_extra_demos)
            return
        self.extra_demos += 1
        # Teacher time now: that of the next frame (the same on the sim and the wall clock).
        changes = again(self.teacher.next_time, list(msg.reasons))
        self.log.info("demo %s refused: demonstrating again (%d of at most %d more)%s",
                      msg.demo_id, self.extra_demos, self.config.max_extra_demos,
                      "".join(f"; adapting to {a.cause}: {a.change}" for a in changes)
                      if changes else "; not adapting (feedback off)"
                      if not self.config.feedback else "; nothing to adapt")

    def teacher_time(self, stamp_ns: int) -> float:
        """Teacher seconds of a stamp on the run's clock."""
        assert self.t0_ns is not None
        return (stamp_ns - self.t0_ns) * 1e-9

    def stamp_of(self, t: float) -> int:
        """The stamp (ns) of teacher time ``t``."""
        assert self.t0_ns is not None
        return self.t0_ns + int(round(t * 1e9))

    # ------------------------------------------------------------------ the loop
    async def main(self) -> None:
        # Planning costs about half a second per demonstration: lazily (the first one now,
        # each next one while the one before plays), so that a restarted or a long-looping
        # teacher starts at once; and in slices between frames (Teacher.plan_steps says why
        # not in a thread).
        demos = self.teacher.demos
        if demos:
            for _ in self.teacher.plan_steps(0):
                await asyncio.sleep(0)  # health and liveliness keep going meanwhile
        started = -1  # the last demonstration that has begun
        ahead: Iterator[None] | None = None  # planning of the next demonstration, under way
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._clock_event.wait(), self.config.clock_wait_s)
        self.sim_clock = self._clock_ns is not None
        self.t0_ns = self._clock_ns if self.sim_clock else time.time_ns()
        self.log.info("teaching %d demonstrations (%s teacher, seed %d, %s clock, feedback %s)",
                      self.config.demos, self.config.model, self.config.seed,
                      "sim" if self.sim_clock else "wall",
                      "on" if self.config.feedback else "off")
        while True:
            if not self.sim_clock and self._clock_ns is not None:
                self._late_clock(started)
            await self._wait_until(self.stamp_of(self.teacher.next_time))
            frame = self.teacher.step()
            self._publish(frame)
            self._report()
            started = max(started, frame.demo)
            planned = self.teacher.planned
            if ahead is None and planned < demos and planned <= started + 1:
                ahead = self.teacher.plan_steps(planned)
            if ahead is not None:
                deadline = time.perf_counter() + self.config.plan_slice_ms * 1e-3
                for _ in ahead:
                    if time.perf_counter() >= deadline:
                        break  # the rest after the next frame
                else:
                    ahead = None

    def _late_clock(self, started: int) -> None:
        """A sim clock arrived after the teacher began on the wall clock. Before the first
        demonstration, carry on on it (teacher time continues where it was, so only the
        stamps change: downstream filters restart on the jump); once one has begun, stay on
        the wall clock (a jump mid-demonstration would break it up) and say why segmenting
        by sim-stamped detections will not work."""
        if started >= 0:
            if not self._warned_late_clock:
                self._warned_late_clock = True
                self.log.warning("a sim clock appeared after the demonstrations began on the "
                                 "wall clock: frames stay wall-stamped, so detections stamped "
                                 "by the sim will not pair with them; raise clock_wait_s")
            return
        assert self.t0_ns is not None and self._clock_ns is not None
        now_s = (time.time_ns() - self.t0_ns) * 1e-9
        self.t0_ns = self._clock_ns - int(round(now_s * 1e9))
        self.sim_clock = True
        self.log.warning("a sim clock appeared %.1f s after the start (clock_wait_s %g): "
                         "stamping by it from now on", now_s, self.config.clock_wait_s)

    async def _wait_until(self, stamp_ns: int) -> None:
        if not self.sim_clock:
            delay = (stamp_ns - time.time_ns()) * 1e-9
            if delay > 0:
                await asyncio.sleep(delay)
            return
        while self._clock_ns is None or self._clock_ns < stamp_ns:
            self._clock_event.clear()
            await self._clock_event.wait()

    def _publish(self, frame: TeacherFrame) -> None:
        stamp = self.stamp_of(frame.t)
        points = frame.puppet_points()
        block = frame.block_base
        # The person's layout when it changes between demonstrations (None: fixed, or a
        # teacher without layouts: the scene keeps its own).
        layout_at = getattr(self.teacher, "layout_at", None)
        layout = layout_at(frame.t) if layout_at is not None else None
        wall = layout.wall if layout is not None else None
        self.puppet_out.put(PuppetState(
            header=Header(stamp_ns=stamp, frame_id="base"), names=list(PUPPET_JOINTS),
            points=NDArray.of(np.stack([points[k] for k in PUPPET_JOINTS])),
            grasping=frame.grasping,
            block_position=[float(v) for v in block] if np.all(np.isfinite(block)) else None,
            target_position=None if layout is None else [float(v) for v in layout.target],
            wall_pose=None if wall is None else [*map(float, wall.center), float(wall.yaw)]))
        self.last_frame = frame
        if frame.dropped:
            return  # the Kinect lost this one: a 67 ms gap, as on the real recordings
        self.skeleton_out.put(SkeletonFrame(
            header=Header(stamp_ns=stamp, frame_id="kinect"), positions=NDArray.of(frame.positions),
            states=NDArray.of(frame.states), body_id=self.config.body_id))
        self.frames_published += 1

    def _report(self) -> None:
        """Log each demonstration's ground truth once it is over, and each adaptation the
        person made while watching the robot (those after a refusal are logged with it)."""
        adaptations = getattr(self.teacher, "adaptations", [])
        while self._adaptations_seen < len(adaptations):
            a = adaptations[self._adaptations_seen]
            if not a.cause.startswith("refused:"):
                self.log.info("adapting at %.2f s to %s: %s", a.t, a.cause, a.change)
            self._adaptations_seen += 1
        truth = self.teacher.truth
        while self._reported < len(truth) and self.teacher.next_time > truth[self._reported].t_end:
            tr = truth[self._reported]
            self.log.info("demo %d truth: contact %.3f s, grasp %.3f, lift %.3f, placed %.3f, "
                          "release %.3f (teacher time)", tr.index, tr.contact, tr.grasp, tr.lift,
                          tr.placed, tr.release)
            self._reported += 1
