"""``lfd teach``: a synthetic teaching session, segmented live (thesis §5.2.1).

One process, one loopback Zenoh bus, every node an asyncio task: the simulator bridge
(scene_teach), the synthetic teacher (``--teacher``: the human one or the robot-inverse test
tool; ``--no-feedback``: the person does not adapt to the robot), the smoother, the mapper,
the executor (it forwards
the mapped joints through its safety layer while following), perception (the head camera
sees the person's red block and blue target) and the sequencer, which runs the teach state
of the task machine: it puts the executor in follow mode (again if a deadman ends it),
pairs smoothed skeletons with detections by stamp, segments them
(:mod:`statemachine.pairing`, :mod:`statemachine.segmenter`) and publishes ``task/segment``.
The learner cuts each demonstration out of the mapped joints and checks that the robot can
reproduce it safely (:mod:`services.learner.feasibility`: joint limits, table, speed); a
refused one is not counted, and the sequencer waits for another. A small operator node sends
the ``teach`` command, prints each demonstration's start, end, duration and verdict (a
refusal with its reasons) and exits 0 once ``--demos`` demonstrations have been accepted (1
on timeout or when the teacher has finished with demonstrations still missing, 2 when a node
is missing).

The learner's store is a temporary directory, removed at the end (``TeachOptions.data_dir``
keeps it); after the last demonstration the sequencer enters ``learn`` and says so once on
``task/cmd``, and the session ends right after that anyway.

Settings that differ from the nodes' defaults are in ``deploy/sessions/teach.toml``, each
with its why (perception's colours and blob count for scene_teach, no wrist cameras); the
command's options go on top (:func:`build_nodes`). ``--video``
films the session the way ``lfd follow --video`` does: the simulator bridge writes its
overview camera (``video_path``), which in scene_teach shows the person across the table
beside the robot.

``lfd/cli.py`` calls :func:`register` with its subparsers.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from lfd.sessions import check_session, make_config, session_file
from protocol.messages import SegmentEvent, TaskCommand, TaskStatus
from services.runtime import DEFAULT_PORT, BusConfig, Node, NodeConfig, run_node
from services.runtime.registry import node_class

log = logging.getLogger("lfd.teach")

# Wall seconds the operator waits for missing ends after the teacher has finished: its last
# end is segmented about half a second after the block is set down, and the teacher
# withdraws and rests for seconds after that.
FINISHED_GRACE_S = 10.0


# --------------------------------------------------------------------------- operator


class TeachOperator(Node):
    """Starts teaching (the ``teach`` command, again until the sequencer is in teach), prints
    the segments and the verdicts, and finishes after ``demos`` accepted demonstrations (the
    sequencer's ``demo_stored`` transitions; a ``demo_refused`` one is printed with its
    reasons and not counted)."""

    kind = "teach_operator"
    inputs = ("task_segment", "task_status")
    outputs = ("task_cmd",)

    def __init__(self, demos: int, skill: str = "assembly", timeout_s: float = 0.0,
                 printer: Callable[[str], None] = print, bus: BusConfig | None = None,
                 teacher_finished: Callable[[], bool] | None = None,
                 grace_s: float = FINISHED_GRACE_S) -> None:
        super().__init__(NodeConfig(name="teach_operator"), bus)
        self.want = demos
        self.skill = skill
        self.timeout_s = timeout_s
        self.printer = printer
        # Once the teacher has made all its demonstrations, the ends still missing will not
        # come (one was aborted, say): give up after grace_s rather than wait for the timeout.
        self.teacher_finished = teacher_finished
        self.grace_s = grace_s
        self.segments: list[SegmentEvent] = []
        self.ends = 0
        self.accepted: list[str] = []  # demo ids the learner stored
        self.refused: list[tuple[str, str]] = []  # (demo id, why) of the refused ones
        self._starts: dict[str, int] = {}
        self.teaching = asyncio.Event()  # the sequencer reported a teach state
        self.armed = asyncio.Event()  # ... and perception sees the block (teach/armed)
        self._done = asyncio.Event()

    async def setup(self) -> None:
        self.cmd_out = self.publisher(self.keys.task_cmd)
        self.subscribe(self.keys.task_segment, self.on_segment)
        self.subscribe(self.keys.task_status, self.on_status)

    def on_status(self, key: str, msg: TaskStatus) -> None:
        if msg.state.startswith("teach"):
            self.teaching.set()
        if msg.state == "teach/armed":
            self.armed.set()
        if msg.detail.get("repeat") == "1":
            return  # the periodic repeat of a status already seen
        if msg.trigger == "demo_stored":
            self.accepted.append(msg.cause)
            self.printer(f"{msg.cause}: accepted ({len(self.accepted)} of {self.want})")
            if len(self.accepted) >= self.want:
                self._done.set()
        elif msg.trigger == "demo_refused":
            demo_id = msg.detail.get("refused_demo", "")
            self.refused.append((demo_id, msg.cause))
            n = list(self._starts).index(demo_id) + 1 if demo_id in self._starts else "?"
            self.printer(f"demonstration {n} ({demo_id}) refused: {msg.cause}; "
                         "demonstrate again")

    def on_segment(self, key: str, ev: SegmentEvent) -> None:
        self.segments.append(ev)
        if ev.event == "start":
            self._starts[ev.demo_id] = ev.start_stamp_ns
            self.printer(f"{ev.demo_id}: start {ev.start_stamp_ns * 1e-9:9.3f} s ({ev.reason})")
            return
        start = self._starts.get(ev.demo_id, ev.start_stamp_ns)
        self.printer(f"{ev.demo_id}: {ev.event:5s} {ev.end_stamp_ns * 1e-9:9.3f} s ({ev.reason}), "
                     f"duration {(ev.end_stamp_ns - start) * 1e-9:.3f} s")
        if ev.event == "end":
            self.ends += 1

    async def main(self) -> int:
        deadline = time.monotonic() + self.timeout_s if self.timeout_s else math.inf
        finished_at = math.inf  # when the teacher was first seen finished
        while not self._done.is_set():
            now = time.monotonic()
            if now > deadline:
                self.printer(f"timeout: {self.ends} of {self.want} demonstrations segmented, "
                             f"{len(self.accepted)} accepted")
                return 1
            if self.teacher_finished is not None and self.teacher_finished():
                finished_at = min(finished_at, now)
                if now - finished_at >= self.grace_s:
                    self.printer(f"the teacher has finished its demonstrations: {self.ends} of "
                                 f"{self.want} segmented, {len(self.accepted)} accepted "
                                 f"({self._aborts()})")
                    return 1
            if not self.teaching.is_set():
                # Repeated until the sequencer says it teaches: the first one may go out
                # before the routes to it are up.
                self.cmd_out.put(TaskCommand(command="teach", skill=self.skill))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._done.wait(), min(1.0, max(self.grace_s, 0.05)))
        return 0

    def _aborts(self) -> str:
        aborts = [ev.reason for ev in self.segments if ev.event == "abort"]
        text = f"aborted: {', '.join(aborts)}" if aborts else "none aborted"
        return f"{text}, {len(self.refused)} refused" if self.refused else text


# --------------------------------------------------------------------------- assembly


SESSION_NODES = ("sim_bridge", "teacher", "smoother", "mapper", "executor", "perception",
                 "learner", "sequencer")  # what a teaching session runs, by registry name


@dataclass
class TeachOptions:
    """What ``lfd teach`` runs."""

    demos: int = 3
    seed: int = 1
    scene: str = "teach"
    fast: bool = False  # sim faster than real time (the teacher follows the sim clock)
    speed: float = 1.0
    arm: str = "right"
    noise: bool = True
    teacher: str = "human"  # the teacher node's model: human or robot_inverse (a test tool)
    feedback: bool = True  # the person adapts to what the robot does
    pause_s: float = 2.0
    timeout_s: float = 0.0  # wall seconds (0: derived from the number of demos)
    data_dir: str = ""  # the learner's store ("": a temporary directory, removed at the end)
    video: str = ""  # film the teaching (overview camera: person and robot) to this mp4


TEACH_SESSION = session_file("teach")


def sequencer_config(opt: TeachOptions) -> NodeConfig:
    """The sequencer of a teaching session: teach, the learner judging each demonstration."""
    return make_config(TEACH_SESSION, "sequencer", arm=opt.arm,
                       hand_joint="HandRight" if opt.arm == "right" else "HandLeft",
                       machine={"demos_to_learn": opt.demos})


def node_configs(opt: TeachOptions) -> dict[str, NodeConfig]:
    """The config of every node of a teaching session, by registry name: its table in
    deploy/sessions/teach.toml plus the options."""
    check_session(TEACH_SESSION, SESSION_NODES)
    options: dict[str, dict[str, Any]] = {
        "sim_bridge": {"scene": opt.scene, "seed": opt.seed, "fast": opt.fast,
                       "speed": opt.speed, "video_path": opt.video},
        "mapper": {"arms": [opt.arm]},
        "executor": {"arm": opt.arm},
        "learner": {"arm": opt.arm, **({"data_dir": opt.data_dir} if opt.data_dir else {})},
        "teacher": {"model": opt.teacher, "seed": opt.seed, "demos": opt.demos, "arm": opt.arm,
                    "noise": opt.noise, "feedback": opt.feedback, "pause_s": opt.pause_s},
    }
    return {name: sequencer_config(opt) if name == "sequencer"
            else make_config(TEACH_SESSION, name, **options.get(name, {}))
            for name in SESSION_NODES}


def build_nodes(opt: TeachOptions, bus: BusConfig) -> dict[str, Node]:
    """Every node of a teaching session (the operator aside), not yet running."""
    configs = node_configs(opt)
    return {name: node_class(name)(configs[name], bus)
            for name in ("sim_bridge", "smoother", "mapper", "executor", "perception",
                         "learner", "sequencer", "teacher")}


async def run_session(opt: TeachOptions, bus: BusConfig,
                      printer: Callable[[str], None] = print) -> tuple[int, dict[str, Node]]:
    """Run a teaching session until ``opt.demos`` demonstrations were accepted; (exit code,
    the nodes by name, the operator included)."""
    scratch = None if opt.data_dir else tempfile.mkdtemp(prefix="lfd-teach-")
    try:
        return await _run_session(replace(opt, data_dir=opt.data_dir or str(scratch)), bus,
                                  printer)
    finally:
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)


async def _run_session(opt: TeachOptions, bus: BusConfig,
                       printer: Callable[[str], None]) -> tuple[int, dict[str, Node]]:
    nodes = build_nodes(opt, bus)
    timeout = opt.timeout_s or 60.0 + 20.0 * opt.demos / (opt.speed if not opt.fast else 1.0)
    skill = getattr(nodes["sequencer"].config, "skill", "assembly")
    person = nodes["teacher"].teacher  # type: ignore[attr-defined]
    nodes["operator"] = operator = TeachOperator(opt.demos, skill, timeout, printer, bus,
                                                 teacher_finished=lambda: person.finished)
    tasks: dict[str, asyncio.Task[int]] = {}
    try:
        for name in ["sim_bridge", "smoother", "mapper", "executor", "perception", "learner",
                     "sequencer", "operator"]:
            tasks[name] = asyncio.create_task(nodes[name].run(install_signals=False))
            await wait_running(nodes[name], tasks[name])
        # The teacher starts once the sequencer is teaching and perception sees the block
        # (teach/armed): a grasp made before detections flow would be segmented late.
        armed = asyncio.create_task(operator.armed.wait())
        await asyncio.wait({armed, tasks["operator"]}, return_when=asyncio.FIRST_COMPLETED)
        armed.cancel()
        if operator.armed.is_set():
            tasks["teacher"] = asyncio.create_task(nodes["teacher"].run(install_signals=False))
            await wait_running(nodes["teacher"], tasks["teacher"])
        done, _ = await asyncio.wait(set(tasks.values()), return_when=asyncio.FIRST_COMPLETED)
        code = tasks["operator"].result() if tasks["operator"] in done else 1
        for name, task in tasks.items():
            if task in done and name != "operator" and not task.cancelled():
                exc = task.exception()
                printer(f"node {name} stopped early: {exc!r}" if exc else f"node {name} stopped")
    finally:
        # Upstream first, each awaited, so no node publishes into one already gone.
        for name in ["teacher", "sequencer", "learner", "smoother", "mapper", "executor",
                     "perception", "sim_bridge", "operator"]:
            nodes[name].stop()
            if name in tasks:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(asyncio.shield(tasks[name]), 15.0)
        await asyncio.gather(*tasks.values(), return_exceptions=True)
    return code, nodes


async def wait_running(node: Node, task: asyncio.Task[Any], timeout: float = 60.0) -> None:
    t_end = time.monotonic() + timeout
    while node._state != "running":
        if task.done():
            raise RuntimeError(f"{node.name} failed to start: {task.exception()!r}")
        if time.monotonic() > t_end:
            raise RuntimeError(f"{node.name} did not start within {timeout:g} s")
        await asyncio.sleep(0.02)


def tracking_summary(nodes: dict[str, Node]) -> str:
    """RMS and max of the robot hand's distance from the teacher's intended path during the
    demonstrations (from the teacher's feedback log)."""
    teacher = getattr(nodes.get("teacher"), "teacher", None)
    if teacher is None or not teacher.feedback_log:
        return "robot tracking: no endpoint feedback received"
    t, e = teacher.feedback_log.arrays()
    during = np.array([teacher.active(float(x))[0] >= 0 for x in t])
    if not during.any():
        return "robot tracking: no feedback during the demonstrations"
    e = e[during]
    return (f"robot hand vs the teacher's intended path: RMS {np.sqrt(np.mean(e**2)) * 1000:.1f} mm, "
            f"p95 {np.percentile(e, 95) * 1000:.1f} mm, max {e.max() * 1000:.1f} mm "
            f"({e.size} endpoint samples)")


# --------------------------------------------------------------------------- command line


TEACHER_CHOICES = ("human", "robot-inverse")  # --teacher, as the teacher node's models


def teach_options(args: argparse.Namespace) -> TeachOptions:
    """The session ``lfd teach ARGS`` runs (an error names a bad --video)."""
    if args.video and Path(args.video).suffix.lower() != ".mp4":
        raise ValueError(f"--video takes an .mp4 file, got {args.video!r}")
    return TeachOptions(demos=args.demos, seed=args.seed, scene=args.scene, fast=args.fast,
                        speed=args.speed, arm=args.arm, noise=not args.no_noise,
                        teacher=args.teacher.replace("-", "_"), feedback=not args.no_feedback,
                        pause_s=args.pause, timeout_s=args.timeout, video=args.video)


def cmd_teach(args: argparse.Namespace) -> int:
    try:
        opt = teach_options(args)
    except ValueError as err:
        print(f"lfd teach: {err}", file=sys.stderr)
        return 2
    bus = BusConfig(port=args.port)
    print(f"lfd teach: {opt.demos} demonstrations by the {args.teacher} teacher (feedback "
          f"{'on' if opt.feedback else 'off'}), seed {opt.seed}, scene {opt.scene}, "
          f"bus tcp/127.0.0.1:{args.port}", flush=True)
    code, nodes = run_node(run_session(opt, bus, lambda s: print(s, flush=True)))
    ends = sum(e.event == "end" for e in getattr(nodes["operator"], "segments", []))
    print(tracking_summary(nodes), flush=True)
    print(f"lfd teach: {ends} of {opt.demos} demonstrations segmented", flush=True)
    if opt.video:
        print(f"lfd teach: filmed the teaching to {opt.video}", flush=True)
    return code


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``teach`` to the ``lfd`` command line."""
    p = subparsers.add_parser(
        "teach", help="a synthetic teaching session, segmented live",
        description="Run the simulator (scene_teach), the synthetic teacher, smoother, mapper, "
                    "executor in follow mode, perception and the sequencer (teaching and "
                    "segmenting) in one process on a loopback Zenoh bus; print each "
                    "demonstration's start, end and duration. Exit 0 once --demos "
                    "demonstrations are segmented.")
    p.add_argument("--scene", default="teach", help="simulator scene (default teach)")
    p.add_argument("--demos", type=int, default=3, help="demonstrations to give (default 3)")
    p.add_argument("--seed", type=int, default=1, help="teacher and layout seed (default 1)")
    p.add_argument("--fast", action="store_true",
                   help="run the simulator as fast as possible (the teacher follows its clock)")
    p.add_argument("--speed", type=float, default=1.0, help="sim speed factor (default 1)")
    p.add_argument("--arm", choices=("right", "left"), default="right", help="robot arm taught")
    p.add_argument("--pause", type=float, default=2.0, help="rest between demonstrations (s)")
    p.add_argument("--no-noise", action="store_true", help="exact skeletons (no Kinect noise)")
    p.add_argument("--teacher", choices=TEACHER_CHOICES, default="human",
                   help="who teaches: human (a person's own arm and motion; the default) or "
                        "robot-inverse (the robot's IK path inverted into a skeleton; a test "
                        "tool)")
    p.add_argument("--no-feedback", action="store_true",
                   help="the person does not adapt to what the robot does")
    p.add_argument("--video", default="", metavar="FILE.mp4",
                   help="film the teaching (overview camera: the person and the robot side "
                        "by side) to FILE.mp4")
    p.add_argument("--timeout", type=float, default=0.0, help="give up after S wall seconds")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="bus port on 127.0.0.1")
    p.set_defaults(func=cmd_teach)
