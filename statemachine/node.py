"""Sequencer node: the task state machine and the segmenter, driven only by messages.

In: ``task/cmd``, ``sensors/skeleton/smoothed`` and ``perception/objects`` (segmenter and
object reports), ``learner/demos/*`` puts (demo stored), ``learner/verdict`` (a demo refused:
not counted, teaching waits for another; the status's cause says why and
``detail["refused_demo"]`` which), ``learner/models/{skill}`` or
``learner/trajectory`` (learned), ``faults/learner`` (learn failed), ``executor/result``,
liveliness ``alive/*``, ``clock``.
Out: ``task/status`` (every transition; once at startup with trigger ``startup``; and the
current status every second, marked ``detail["repeat"] = "1"``), ``task/segment``,
``executor/goal``, ``task/cmd`` (only ``learn``, when teaching ends by itself after N
demos, so the learner fits), ``faults/{name}`` (refused commands).

While teaching, skeleton frames and detections are paired by their stamps
(statemachine/pairing.py: a frame waits for the detection stamped after it and the block
is interpolated to the frame's stamp) and fed to the segmenter (statemachine/segmenter.py).
The same block positions and the obstacles seen give each demo's least clearance over an
obstacle (statemachine/clearance.py), sent on its end event (``obstacle_clearance_m``).
Each demo's end waits for the learner to store it (``learner/demos/*``) before the next
can start, unless ``wait_demo_stored`` is false (no learner, as in ``lfd teach``).

Every machine event goes through one FIFO of jobs run by one task: events are applied
in arrival order, and the machine's listener (which may not await machine events, see
statemachine/README.md) only publishes, sends goals and (re)arms the state timer.

Contract with the executor: a new goal preempts the running one; ``hold`` keeps the arm
still, ``follow`` forwards the mapper's targets, ``stop`` ends following. Only the
result of the current step's goal moves the machine; results of other goals are ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import secrets
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from protocol.kinect import JOINT_INDEX
from protocol.messages import (
    Demonstration,
    DemoVerdict,
    ExecutorAction,
    ExecutorGoal,
    ExecutorResult,
    Fault,
    Header,
    ObjectDetections,
    SegmentEvent,
    SkeletonFrame,
    SkillModel,
    TaskCommand,
    TaskStatus,
    Trajectory,
)
from services.runtime import Node, NodeConfig
from statemachine.clearance import ClearanceMeter, obstacle_boxes
from statemachine.hsm import (
    ACTION_FOR_STATE,
    ALL_STATES,
    SEP,
    MachineConfig,
    StaleEvent,
    TaskMachine,
    TriggerRefused,
    standing_action_for,
)
from statemachine.pairing import PairedFrame, PairingConfig, StampPairer
from statemachine.pairing import kinect_to_base as kinect_to_base  # re-exported (tests use it)
from statemachine.segmenter import Segmenter, SegmenterConfig, SegmentOutput

STEPS: tuple[str, ...] = tuple(ACTION_FOR_STATE)  # reproduction steps in execution order


def _under(state: str, paths: list[str]) -> bool:
    """Whether ``state`` is one of ``paths`` or inside one of them."""
    return any(state == p or state.startswith(p + SEP) for p in paths)


@dataclass
class SequencerConfig(NodeConfig):
    skill: str = "assembly"  # the skill taught, learned and reproduced
    arm: str = "right"  # the arm in goals and segment events
    step_timeout_s: float = 30.0  # executor goal timeout for steps without a state limit
    required_nodes: list[str] = field(default_factory=lambda: ["executor", "perception", "sim_bridge"])  # liveliness needed during reproduction
    # States (or parents) where losing the block faults; none by default: the head camera,
    # the only one the sequencer watches, loses the carried block behind the arm and gripper
    # for most of the transport, so "object lost" there would be a false alarm (the executor
    # checks the grasp by finger opening). Name states here for a camera that keeps it in view.
    watch_object_states: list[str] = field(default_factory=list)
    object_lost_s: float = 0.5  # block unseen this long (detection stamps) = lost
    learner_node: str = "learner"  # its faults/{name} "learn_failed" ends learning with a fault
    executor_node: str = "executor"  # its liveliness returning while teaching re-sends follow
    camera: str = "head_camera"  # detections from this camera (the Kinect stand-in) only
    hand_joint: str = "HandRight"  # skeleton joint the segmenter follows
    min_tracking_state: int = 1  # lowest joint tracking state used (1 inferred, 2 tracked)
    object_label: str = "block_a"  # the teacher's block
    target_label: str = "block_b"  # the block it is placed on
    wait_demo_stored: bool = True  # after a demo ends, wait for the learner to store it; false: count it stored at once (no learner, as in lfd teach)
    status_period_s: float = 1.0  # current status is repeated this often for late joiners
    use_sim_clock: bool = True  # state timers count sim time while a clock is published
    wall_clock_states: list[str] = field(default_factory=lambda: ["learn"])  # timers in wall time (computation, not motion)
    # Sections: the settings of the pure cores, each defined once in its own class.
    machine: MachineConfig = field(default_factory=MachineConfig)  # the task machine (statemachine/hsm.py): demos per session, grasp retries, per-state timeouts
    pairing: PairingConfig = field(default_factory=PairingConfig)  # skeleton/detection pairing by stamp (statemachine/pairing.py)
    segmenter: SegmenterConfig = field(default_factory=SegmenterConfig)  # segmentation thresholds (statemachine/segmenter.py, thesis listing C.2)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("skill", "arm", "object_label", "target_label", "camera", "learner_node",
                     "executor_node"):
            if not getattr(self, name):
                raise ValueError(f"{name} must not be empty")
        if self.hand_joint not in JOINT_INDEX:
            raise ValueError(f"hand_joint {self.hand_joint!r} is not a Kinect joint")
        if self.min_tracking_state not in (1, 2):
            raise ValueError("min_tracking_state must be 1 or 2")
        for name in ("step_timeout_s", "object_lost_s", "status_period_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        for name in ("watch_object_states", "wall_clock_states"):
            unknown = [p for p in getattr(self, name) if p not in ALL_STATES]
            if unknown:  # a typo would silently switch the check off
                raise ValueError(f"{name} has unknown states {unknown}")
        if not all(self.required_nodes):
            raise ValueError("required_nodes must not contain empty names")
        for name, cls in (("machine", MachineConfig), ("pairing", PairingConfig),
                          ("segmenter", SegmenterConfig)):
            if not isinstance(getattr(self, name), cls):  # each validated itself when made
                raise ValueError(f"{name} must be a {cls.__name__}, got {getattr(self, name)!r}")


Job = Callable[[], Awaitable[Any]]


class SequencerNode(Node):
    """Runs the task state machine (teach, learn, reproduce) and the demo segmenter."""

    kind = "sequencer"
    Config = SequencerConfig
    inputs = ("task_cmd", "skeleton_smoothed", "objects", "executor_result", "demo",
              "demo_verdict", "model", "trajectory", "fault", "alive", "clock")
    outputs = ("task_status", "task_segment", "executor_goal", "task_cmd", "fault")
    config: SequencerConfig

    async def setup(self) -> None:
        c = self.config
        self.machine = TaskMachine(self._on_transition, c.machine)
        self.segmenter = Segmenter(c.segmenter)
        self.pairer = StampPairer(c.pairing)
        self.clearance = ClearanceMeter()  # each demo's least clearance over obstacles
        self._run = f"{time.strftime('%Y%m%dT%H%M%S')}-{secrets.token_hex(2)}"  # unique ids per run
        self._jobs: asyncio.Queue[Job] = asyncio.Queue()
        self._entry = self.machine.token  # the state entry the node last acted on
        self._goal_id = ""  # goal of the current reproduction step ("" = none expected)
        self._goals = 0
        self._mode: ExecutorAction | None = None  # standing mode last sent (follow/hold)
        self._mode_goal = ""  # goal id of that standing mode
        self._timer: asyncio.Task[None] | None = None
        self._demo_id = ""  # demonstration being recorded ("" = none)
        self._demos = 0
        self._refused_id = ""  # the demo of the latest demo_refused transition
        self._frame_ns = 0  # stamp of the last skeleton frame (stamps a discarded demo's abort)
        self._alive: set[str] = set()
        self._clock: tuple[int, float] | None = None  # (sim ns, monotonic when received)
        self._seen_ns: int | None = None  # stamp the block was last seen
        self._watch_from: int | None = None  # first detection stamp in a watched state
        self._lost_sent = False  # object_lost reported for this state entry
        self._status = TaskStatus(state=self.machine.state, trigger="startup")
        self.status_pub = self.publisher(self.keys.task_status)
        self.segment_pub = self.publisher(self.keys.task_segment)
        self.goal_pub = self.publisher(self.keys.executor_goal)
        self.cmd_pub = self.publisher(self.keys.task_cmd)
        self.fault_pub = self.publisher(self.keys.fault(self.name))
        self.spawn(self._worker(), name="machine events")
        self._publish_status()
        self.subscribe(self.keys.task_cmd, self.on_command)
        # FIFO: the segmenter counts frames, so it must see every one; and every detection
        # is a point the block's position is interpolated between.
        self.subscribe(self.keys.skeleton_smoothed, self.on_skeleton, delivery="fifo", maxsize=300)
        self.subscribe(self.keys.objects, self.on_objects, delivery="fifo", maxsize=300)
        self.subscribe(self.keys.executor_result, self.on_result)
        self.subscribe(self.keys.pattern("demo"), self.on_demo)
        self.subscribe(self.keys.demo_verdict, self.on_verdict)
        self.subscribe(self.keys.model(c.skill), self.on_learned)
        self.subscribe(self.keys.trajectory, self.on_learned)
        self.subscribe(self.keys.fault(c.learner_node), self.on_learner_fault)
        self.subscribe(self.keys.clock, self.on_clock)
        # history=True: tokens that exist already arrive as puts, so the start set is known.
        self._alive_sub = self.session.liveliness().declare_subscriber(
            self.keys.pattern("alive"), self._on_alive_sample, history=True)

    async def teardown(self) -> None:
        state = self.machine.state
        if state.startswith(("teach", "reproduce")):
            self._send("hold")  # nobody sequences the robot any more: keep it still
        with contextlib.suppress(Exception):
            self._alive_sub.undeclare()

    async def main(self) -> None:
        assert self._stop is not None
        while not self._stop.is_set():
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stop.wait(), self.config.status_period_s)
            if not self._stop.is_set():
                self._publish_status(repeat=True)

    # ------------------------------------------------------------------ the event queue

    def _enqueue(self, job: Job) -> None:
        self._jobs.put_nowait(job)

    async def _worker(self) -> None:
        while True:
            job = await self._jobs.get()
            try:
                await job()
            except StaleEvent as err:  # a late result or timer: expected, harmless
                self.log.debug("%s", err)
            except TriggerRefused as err:
                self.log.info("%s", err)
            except asyncio.CancelledError:
                raise
            except Exception:
                self.log.exception("machine event failed")

    # ------------------------------------------------------------------ inputs

    def on_command(self, key: str, cmd: TaskCommand) -> None:
        if cmd.header.source == self.name:
            return  # our own "learn" for the learner
        self._enqueue(lambda: self._command(cmd))

    async def _command(self, cmd: TaskCommand) -> None:
        if cmd.command in ("teach", "learn", "reproduce") and cmd.skill != self.config.skill:
            self._refuse(cmd, f"skill {cmd.skill!r} is not this sequencer's ({self.config.skill!r})")
            return
        try:
            await self.machine.command(cmd.command)
        except TriggerRefused as err:
            self._refuse(cmd, str(err))

    def _refuse(self, cmd: TaskCommand, why: str) -> None:
        self.log.warning("command %s refused: %s", cmd.command, why)
        self.fault_pub.put(Fault(node=self.name, code="command_refused", message=why,
                                 key=self.keys.task_cmd))

    def on_demo(self, key: str, demo: Demonstration) -> None:
        if demo.skill != self.config.skill:
            return
        self._enqueue(lambda: self._if_state("teach/placed",
                                             lambda: self.machine.demo_stored(demo.demo_id)))

    def on_verdict(self, key: str, verdict: DemoVerdict) -> None:
        if verdict.skill != self.config.skill or verdict.accepted:
            return  # an accepted demo counts when it is stored (on_demo)
        why = "; ".join(verdict.reasons) or "refused by the learner"
        self._enqueue(lambda: self._if_state("teach/placed",
                                             lambda: self._demo_refused(verdict.demo_id, why)))

    async def _demo_refused(self, demo_id: str, why: str) -> None:
        self.log.warning("demo %s refused: %s; waiting for another demonstration", demo_id, why)
        self._refused_id = demo_id
        await self.machine.demo_refused(why)

    def on_learned(self, key: str, msg: SkillModel | Trajectory) -> None:
        if msg.skill != self.config.skill:
            return
        cause = f"{type(msg).__name__.lower()}_ready"
        self._enqueue(lambda: self._if_state("learn", lambda: self.machine.learned(True, cause)))

    def on_learner_fault(self, key: str, fault: Fault) -> None:
        if fault.code != "learn_failed":
            return  # e.g. a dropped demo: teaching goes on
        cause = f"learn_failed: {fault.message}"
        self._enqueue(lambda: self._if_state("learn", lambda: self.machine.learned(False, cause)))

    async def _if_state(self, state: str, event: Job) -> None:
        """Deliver an event only in ``state``; a repeat announcement elsewhere is no error."""
        if self.machine.state == state:
            await event()

    def on_result(self, key: str, res: ExecutorResult) -> None:
        if res.goal_id == self._mode_goal and self._mode == "follow" and not res.success \
                and res.cause.startswith(("deadman", "timeout")) \
                and self.machine.state.startswith("teach/"):
            # The teacher's targets went stale (out of view, a slow hop): the executor held
            # the arm and ended following. Teaching goes on, so following is asked for again;
            # it starts only on a fresh target. Reproduction never re-arms anything.
            self.log.info("follow ended (%s): asking the executor to follow again", res.cause)
            self._mode_goal = self._send("follow")
            return
        if not self._goal_id or res.goal_id != self._goal_id:
            return  # a standing goal's, a cancelled step's, or someone else's
        token = self._entry
        self._enqueue(lambda: self.machine.step_done(res.success, res.cause, token=token))

    def on_clock(self, key: str, msg: Any) -> None:
        self._clock = (msg.header.stamp_ns, time.monotonic())

    def _on_alive_sample(self, sample: zenoh.Sample) -> None:
        # A Zenoh thread: only hand over to the loop.
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        up = sample.kind == zenoh.SampleKind.PUT
        with contextlib.suppress(RuntimeError):  # loop closed at shutdown
            self.loop.call_soon_threadsafe(self._on_alive, name, up)

    def _on_alive(self, name: str, up: bool) -> None:
        if up:
            if name == self.config.executor_node and name not in self._alive \
                    and self._mode == "follow" and self.machine.state.startswith("teach/"):
                # The executor came back (restarted) while teaching: it has forgotten the
                # follow goal, so ask again (it starts on the next fresh target).
                self.log.info("%s is back: asking it to follow again", name)
                self._mode_goal = self._send("follow")
            self._alive.add(name)
            return
        self._alive.discard(name)
        if name in self.config.required_nodes:
            self._enqueue(lambda: self._node_lost(name))

    async def _node_lost(self, name: str) -> None:
        if self._reproducing():
            await self.machine.node_lost(name)

    def _reproducing(self) -> bool:
        m = self.machine
        return m.state.startswith("reproduce") or (
            m.state == "paused" and (m.paused_from or "").startswith("reproduce"))

    def on_objects(self, key: str, det: ObjectDetections) -> None:
        c = self.config
        if det.camera != c.camera:
            return
        stamp = det.header.stamp_ns
        if any(o.label == c.object_label for o in det.objects):
            self._seen_ns = stamp
        lost_ns = c.object_lost_s * 1e9
        visible = self._seen_ns is not None and stamp - self._seen_ns <= lost_ns
        state = self.machine.state
        if state == "teach/waiting" and visible:
            self._enqueue(lambda: self.machine.object_seen(c.object_label))
        elif state == "teach/armed" and not visible:
            self._enqueue(lambda: self.machine.object_lost(c.object_label))
        elif self._watched(state) and not self._lost_sent:
            if self._watch_from is None:
                self._watch_from = stamp  # the block must show up within object_lost_s
            if stamp - max(self._seen_ns or 0, self._watch_from) > lost_ns:
                self._lost_sent = True
                self._enqueue(lambda: self.machine.object_lost(c.object_label))
        if state.startswith("teach/"):  # pairing feeds the segmenter, which runs only then
            self.clearance.obstacles_seen(obstacle_boxes(det.objects),
                                          during_demo=self.segmenter.recording)
            blocks = [np.asarray(o.position) for o in det.objects if o.label == c.object_label]
            targets = [np.asarray(o.position) for o in det.objects if o.label == c.target_label]
            self._segment_frames(self.pairer.add_detection(
                stamp, blocks, targets, det.camera_position, det.camera_orientation))

    def _watched(self, state: str) -> bool:
        return _under(state, self.config.watch_object_states)

    def on_skeleton(self, key: str, frame: SkeletonFrame) -> None:
        if not self.machine.state.startswith("teach/"):
            return  # the segmenter runs only while teaching (and not while paused)
        c = self.config
        self._frame_ns = frame.header.stamp_ns
        j = JOINT_INDEX[c.hand_joint]
        tracked = frame.states.numpy()[j] >= c.min_tracking_state
        hand = frame.positions.numpy()[j] if tracked else None
        self._segment_frames(self.pairer.add_frame(frame.header.stamp_ns, hand,
                                                   in_base=frame.header.frame_id == "base"))

    def _segment_frames(self, frames: list[PairedFrame]) -> None:
        """Feed paired frames to the segmenter; its events go through the job queue."""
        for f in frames:
            if f.obj is not None:
                self.clearance.block_seen(f.stamp_ns, f.obj)
            for out in self.segmenter.update(f.stamp_ns, f.hand, f.obj, f.target):
                self._enqueue(lambda out=out, stamp=f.stamp_ns: self._on_segment(out, stamp))

    async def _on_segment(self, out: SegmentOutput, stamp: int) -> None:
        state = self.machine.state
        if out.kind == "start":
            if state not in ("teach/waiting", "teach/armed"):
                self.log.warning("grasp seen in %s: ignored", state)
                self.segmenter.reset()  # so no end follows for a demo never announced
                return
            self._demos += 1
            self._demo_id = f"{self.config.skill}-{self._run}-{self._demos:03d}"
            self._segment(out.kind, out, stamp)
            await self.machine.segment("start", out.reason)
        elif self._demo_id:
            demo_id = self._demo_id
            clearance = self._demo_clearance(out) if out.kind == "end" else None
            self._segment(out.kind, out, stamp, clearance=clearance)
            self._demo_id = ""
            if state == "teach/recording":
                await self.machine.segment(out.kind, out.reason)
                if out.kind == "end" and not self.config.wait_demo_stored:
                    await self.machine.demo_stored(demo_id)  # nobody will announce it

    def _demo_clearance(self, out: SegmentOutput) -> float | None:
        """The ending demo's least clearance over obstacles (statemachine/clearance.py), logged
        with what it rests on, or why there is none."""
        got = self.clearance.demo(out.start_stamp_ns, out.stamp_ns)
        if got.clearance_m is None:
            self.log.info("demo %s: no obstacle clearance (%s; block seen in %d frames)",
                          self._demo_id, got.why_none, got.samples)
        else:
            log = self.log.warning if got.clearance_m < 0 else self.log.info
            log("demo %s: least obstacle clearance %.1f mm (block seen over an obstacle in %d "
                "of its %d frames)%s", self._demo_id, 1e3 * got.clearance_m, got.samples_over,
                got.samples, "; below the obstacle's top: touched it, or a detection that far "
                "off" if got.clearance_m < 0 else "")
        return got.clearance_m

    def _segment(self, kind: str, out: SegmentOutput | None, stamp: int, reason: str = "",
                 clearance: float | None = None) -> None:
        ev = SegmentEvent(header=Header(stamp_ns=stamp), event=kind,  # type: ignore[arg-type]
                          demo_id=self._demo_id, arm=self.config.arm,
                          reason=out.reason if out else reason,
                          start_stamp_ns=out.start_stamp_ns if out else 0,
                          end_stamp_ns=out.stamp_ns if out and kind != "start" else 0,
                          thresholds=self.segmenter.config.thresholds(),
                          obstacle_clearance_m=clearance)
        self.segment_pub.put(ev)

    # ------------------------------------------------------------------ transitions

    def _on_transition(self, state: str, previous: str, trigger: str, cause: str) -> None:
        """The machine's listener: publish, then act on a new state entry. Never awaits."""
        m = self.machine
        entered = m.token != self._entry
        if entered:
            self._entry = m.token
            self._goal_id = ""  # whatever was running, its result no longer counts
            self._watch_from, self._lost_sent = None, False
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
        detail = self._detail()
        if trigger == "demo_refused":
            detail["refused_demo"] = self._refused_id
        self._status = TaskStatus(state=state, previous=previous, trigger=trigger, cause=cause,
                                  progress=self._progress(), detail=detail)
        self._publish_status()
        if not entered:
            return  # an internal transition (e.g. block merged with B after release)
        self._teaching(state, previous, trigger, cause)
        req = m.action
        if req is not None:
            self._goal_id = self._send(req.action, timeout_s=req.timeout_s or self.config.step_timeout_s,
                                       params={"attempt": float(req.attempt)})
            self._mode = None
        else:
            mode = standing_action_for(state)
            if mode != self._mode:
                if mode is not None:
                    self._mode_goal = self._send(mode)
                elif self._mode == "follow":
                    self._send("stop")
                self._mode = mode
        if (secs := m.timeout_s) is not None:
            sim = not _under(state, self.config.wall_clock_states)
            self._timer = self.spawn(self._time_limit(secs, m.token, sim), name=f"timer {state}")
        if state == "learn" and trigger == "demo_stored":
            # The learner fits on a learn command; when teaching ends by itself, say it.
            self.cmd_pub.put(TaskCommand(command="learn", skill=self.config.skill,
                                         args={"demo_ids": ",".join(m.demo_ids)}))
        if state.startswith("reproduce") and not previous.startswith("reproduce") \
                and previous != "paused":
            for name in self.config.required_nodes:
                if name not in self._alive:  # never start moving without the nodes it needs
                    self._enqueue(lambda name=name: self._node_lost(name))

    def _teaching(self, state: str, previous: str, trigger: str, cause: str) -> None:
        """Segmenter housekeeping on teach entries and exits."""
        if state.startswith("teach") and not previous.startswith("teach") and previous != "paused":
            self.segmenter.reset()  # a new teach session
            self.pairer.reset()
            self.clearance.reset()
        if self._demo_id and state not in ("teach/recording", "paused"):
            # Left recording other than by a segment end (timeout, abort, node lost): the
            # learner must drop the partial demo.
            self._segment("abort", None, self._frame_ns, reason=cause or trigger)
            self._demo_id = ""
            self.segmenter.reset()

    def _send(self, action: ExecutorAction, timeout_s: float | None = None,
              params: dict[str, float] | None = None) -> str:
        self._goals += 1
        goal_id = f"{self.name}-{self._run}-{self._goals}"
        self.goal_pub.put(ExecutorGoal(goal_id=goal_id, action=action, arm=self.config.arm,
                                       params=params or {},
                                       timeout_s=timeout_s or self.config.step_timeout_s))
        return goal_id

    async def _time_limit(self, seconds: float, token: int, use_sim: bool = True) -> None:
        """Wait ``seconds``, counted in sim time while a clock ticks (if ``use_sim``) and in
        wall time when it is silent (no simulator, or it stalled), then report the timeout."""
        def sim_now() -> int | None:
            return self._sim_ns() if use_sim else None

        elapsed, wall, clock = 0.0, time.monotonic(), sim_now()
        while elapsed < seconds:
            await asyncio.sleep(min(0.05, seconds - elapsed))
            now, sim = time.monotonic(), sim_now()
            if sim is not None and clock is not None:
                elapsed += max(0.0, (sim - clock) * 1e-9)  # a restarted sim never runs time back
            else:
                elapsed += now - wall
            wall, clock = now, sim
        self._enqueue(lambda: self.machine.timeout(token))

    def _sim_ns(self) -> int | None:
        """Latest sim time, or None when sim time is not in use or the clock is silent."""
        if not self.config.use_sim_clock or self._clock is None:
            return None
        stamp, received = self._clock
        return stamp if time.monotonic() - received < 1.0 else None

    def _progress(self) -> float:
        """Fraction of reproduction steps done (where it stopped, when paused or faulted)."""
        m = self.machine
        state = {"paused": m.paused_from, "fault": m.fault_state}.get(m.state, m.state) or ""
        if state == "done":
            return 1.0
        return STEPS.index(state) / len(STEPS) if state in STEPS else 0.0

    def _detail(self) -> dict[str, str]:
        m, c = self.machine, self.config
        d = {"skill": c.skill, "demos": f"{len(m.demo_ids)}/{c.machine.demos_to_learn}"}
        if m.action is not None:
            d.update(action=m.action.action, attempt=str(m.action.attempt))
        if m.paused_from:
            d["paused_from"] = m.paused_from
        if m.state == "fault":
            d["fault_state"] = m.fault_state
        if self._demo_id:
            d["demo_id"] = self._demo_id
        return d

    def _publish_status(self, repeat: bool = False) -> None:
        s = self._status
        detail = {**s.detail, "repeat": "1"} if repeat else s.detail
        self.status_pub.put(TaskStatus(state=s.state, previous=s.previous, trigger=s.trigger,
                                       cause=s.cause, progress=s.progress, detail=detail))
