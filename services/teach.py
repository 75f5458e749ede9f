"""``lfd teach``: a synthetic teaching session, segmented live (thesis §5.2.1).

One process, one loopback Zenoh bus, every node an asyncio task: the simulator bridge
(scene_teach), the synthetic teacher, the smoother, the mapper, the executor in follow mode
(it forwards the mapped joints through its safety layer), perception (the head camera sees the
person's red block and blue target) and a small segmenter node (below) that runs
:class:`statemachine.segmenter.Segmenter` on the smoothed hand and the detected blocks and
publishes ``task/segment``. A driver puts the executor into follow mode (again if a deadman
ends it), prints each demonstration's start, end and duration and exits 0 once ``--demos``
demonstrations have ended (1 on timeout, 2 when a node is missing).

Settings that differ from the nodes' defaults, and why (scene_teach as the head camera sees
it at 320x240): perception takes blue from saturation 150 up (the preset, 100, also takes the
puppet's trousers) and reports up to 3 blobs per colour (Baxter's arm is red too; the
segmenter node keeps the blob that is the person's block); the segmenter counts the hand as at
the block within 10 cm instead of 8 (see ``TeachSegmenterConfig.grasp_distance_m``).

``services/cli.py`` calls :func:`register` with its subparsers.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import logging
import math
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.kinect import JOINT_INDEX
from protocol.messages import (
    ExecutorGoal,
    ExecutorResult,
    Header,
    ObjectDetections,
    SegmentEvent,
    SkeletonFrame,
)
from services.runtime import DEFAULT_PORT, BusConfig, Node, NodeConfig
from sim_bridge.cameras import from_camera
from statemachine.segmenter import (
    Segmenter,
    SegmenterConfig,
    SegmentOutput,
    to_segment_event_fields,
)

log = logging.getLogger("lfd.teach")

_SEG = SegmenterConfig()
_KINECT_TO_OPTICAL = np.array([-1.0, -1.0, 1.0])  # Kinect = optical frame turned pi about z


def kinect_to_base(p_kinect: np.ndarray, cam_position: list[float],
                   cam_orientation: list[float]) -> np.ndarray:
    """A Kinect-frame point (3,) in the base frame, from the camera's optical-frame pose."""
    return from_camera(np.atleast_2d(p_kinect) * _KINECT_TO_OPTICAL, np.asarray(cam_position),
                       np.asarray(cam_orientation))[0]


# --------------------------------------------------------------------------- segmenter node


@dataclass
class TeachSegmenterConfig(NodeConfig):
    arm: str = "right"  # arm named in the segment events
    hand_joint: str = "HandRight"  # skeleton joint followed
    camera: str = "head_camera"  # detections (and the camera pose) from this camera
    object_label: str = "block_a"  # the person's block (red in scene_teach)
    target_label: str = "block_b"  # the block it is set on (blue)
    min_tracking_state: int = 1  # lowest joint tracking state used (1 inferred, 2 tracked)
    max_object_age_s: float = 0.5  # detections farther than this from a frame's stamp: none
    max_wait_s: float = 0.3  # a frame waits at most this long (in frame stamps) for the
    #   detection stamped after it
    track_gate_m: float = 0.15  # an object candidate this close to the last one is the same block
    target_clear_m: float = 0.10  # the target is re-measured only while the object is this far
    #   from it (x-y): the block sitting on it hides it and shifts its detection
    grasp_distance_m: float = 0.10  # hand-object distance counted as "at" it: 10 cm, not the
    #   segmenter's 8, because Kinect noise on an inferred hand plus the colour tracker's error
    #   on a half-hidden block reach 3 cm, and a hand joint on a block sits 4-5 cm from it
    grasp_frames: int = _SEG.grasp_frames  # N consecutive close frames before a grasp counts
    still_frames: int = _SEG.still_frames  # M still frames at the target that end a demo

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.hand_joint not in JOINT_INDEX:
            raise ValueError(f"hand_joint {self.hand_joint!r} is not a Kinect joint")
        if self.min_tracking_state not in (1, 2) or self.max_object_age_s < 0:
            raise ValueError("min_tracking_state must be 1 or 2, max_object_age_s >= 0")
        if not self.max_wait_s >= 0:
            raise ValueError("max_wait_s must be >= 0")
        self.segmenter_config()

    def segmenter_config(self) -> SegmenterConfig:
        return dataclasses.replace(_SEG, grasp_distance_m=self.grasp_distance_m,
                                   grasp_frames=self.grasp_frames, still_frames=self.still_frames)


@dataclass
class _Seen:
    """One detection message, reduced to what the segmenter needs."""

    stamp_ns: int
    obj: np.ndarray | None
    target: np.ndarray | None
    cam_position: list[float]
    cam_orientation: list[float]


class TeachSegmenterNode(Node):
    """Cuts demonstrations out of the smoothed hand and the detected blocks (object-hand
    distance, thesis listing C.2) and publishes them on task/segment.

    Skeleton frames (30 Hz) and detections (the head camera's rate, 15 Hz by default) are
    paired by their stamps, not by arrival: a frame waits (up to ``max_wait_s``) for the first
    detection stamped after it, and the block's position at the frame's stamp is interpolated
    between the two detections around it. Pairing by arrival would hand each frame a block
    one camera period plus the tracker's latency old, which makes the end of a demonstration
    (the block coming to rest) look a couple of frames late."""

    kind = "teach_segmenter"
    Config = TeachSegmenterConfig
    inputs = ("skeleton_smoothed", "objects")
    outputs = ("task_segment",)
    config: TeachSegmenterConfig

    async def setup(self) -> None:
        self.segmenter = Segmenter(self.config.segmenter_config())
        self.events: list[SegmentOutput] = []
        self.demos = 0
        self._seen: deque[_Seen] = deque(maxlen=8)
        self._frames: deque[SkeletonFrame] = deque()
        self._target: np.ndarray | None = None
        self._obj: np.ndarray | None = None
        self._hand: np.ndarray | None = None  # the last hand seen (picks the block)
        self.out = self.publisher(self.keys.task_segment)
        self.subscribe(self.keys.objects, self.on_objects, delivery="fifo")
        # FIFO: the segmenter counts frames, so it must see every one.
        self.subscribe(self.keys.skeleton_smoothed, self.on_skeleton, delivery="fifo", maxsize=600)

    # ------------------------------------------------------------------ inputs
    def on_objects(self, key: str, det: ObjectDetections) -> None:
        c = self.config
        if det.camera != c.camera or (self._seen and det.header.stamp_ns <= self._seen[-1].stamp_ns):
            return
        obj = self._pick([np.asarray(o.position) for o in det.objects
                          if o.label == c.object_label], self._hand)
        targets = [np.asarray(o.position) for o in det.objects if o.label == c.target_label]
        target = targets[0] if targets else None
        # The target does not move during a demonstration; it is re-measured only while
        # the block is clear of it (sitting on it, the block hides it and shifts it).
        if target is not None and (obj is None or self._target is None or np.linalg.norm(
                obj[:2] - target[:2]) > c.target_clear_m):
            self._target = target
        self._seen.append(_Seen(det.header.stamp_ns, obj, self._target, det.camera_position,
                                det.camera_orientation))
        self._drain()

    def on_skeleton(self, key: str, frame: SkeletonFrame) -> None:
        self._frames.append(frame)
        self._drain()

    def _pick(self, candidates: list[np.ndarray], hand: np.ndarray | None) -> np.ndarray | None:
        """The teacher's block among same-coloured blobs (Baxter's red arm is one too): the
        one nearest the last pick while it stays within the gate, else the one nearest the
        hand (the block the person handles), else the largest."""
        if not candidates:
            return None
        pick = None
        if self._obj is not None:
            d = [float(np.linalg.norm(p - self._obj)) for p in candidates]
            if min(d) < self.config.track_gate_m:
                pick = candidates[int(np.argmin(d))]
        if pick is None and hand is not None:
            pick = min(candidates, key=lambda p: float(np.linalg.norm(p - hand)))
        if pick is None:
            pick = candidates[0]
        self._obj = pick
        return pick

    # ------------------------------------------------------------------ pairing
    def _drain(self) -> None:
        """Feed every buffered frame whose detections are in (or waited for long enough)."""
        wait_ns = self.config.max_wait_s * 1e9
        while self._frames:
            stamp = self._frames[0].header.stamp_ns
            newest = self._seen[-1].stamp_ns if self._seen else None
            newest_frame = self._frames[-1].header.stamp_ns
            if (newest is None or newest < stamp) and newest_frame - stamp < wait_ns:
                return  # the detection after this frame is still on its way
            self._feed(self._frames.popleft())

    def _object_at(self, stamp: int) -> tuple[np.ndarray | None, np.ndarray | None, _Seen | None]:
        """Block (interpolated between the detections around ``stamp``), target, and the
        detection nearest ``stamp``; None where nothing recent enough was seen."""
        max_age = self.config.max_object_age_s * 1e9
        before = next((s for s in reversed(self._seen) if s.stamp_ns <= stamp), None)
        after = next((s for s in self._seen if s.stamp_ns > stamp), None)
        near = min((s for s in (before, after) if s is not None),
                   key=lambda s: abs(s.stamp_ns - stamp), default=None)
        if near is None or (max_age and abs(near.stamp_ns - stamp) > max_age):
            return None, None, near
        obj = near.obj
        if before is not None and after is not None and before.obj is not None \
                and after.obj is not None:
            f = (stamp - before.stamp_ns) / (after.stamp_ns - before.stamp_ns)
            obj = before.obj + f * (after.obj - before.obj)
        return obj, near.target, near

    def _feed(self, frame: SkeletonFrame) -> None:
        c = self.config
        stamp = frame.header.stamp_ns
        obj, target, seen = self._object_at(stamp)
        hand = None
        j = JOINT_INDEX[c.hand_joint]
        if seen is not None and frame.states.numpy()[j] >= c.min_tracking_state:
            p = frame.positions.numpy()[j]
            hand = p if frame.header.frame_id == "base" else kinect_to_base(
                p, seen.cam_position, seen.cam_orientation)
            self._hand = hand
        for out in self.segmenter.update(stamp, hand, obj, target):
            if out.kind == "start":
                self.demos += 1
            self.events.append(out)
            self.out.put(SegmentEvent(header=Header(stamp_ns=stamp),
                                      demo_id=f"demo-{self.demos:03d}", arm=self.config.arm,
                                      **to_segment_event_fields(out)))


# --------------------------------------------------------------------------- driver


class TeachDriver(Node):
    """Puts the executor in follow mode (again whenever a follow goal ends), prints the
    segments and finishes after ``demos`` ends."""

    kind = "teach_driver"
    inputs = ("task_segment", "executor_result")
    outputs = ("executor_goal",)

    def __init__(self, demos: int, arm: str = "right", timeout_s: float = 0.0,
                 printer: Callable[[str], None] = print, bus: BusConfig | None = None) -> None:
        super().__init__(NodeConfig(name="teach_driver"), bus)
        self.want = demos
        self.arm = arm
        self.timeout_s = timeout_s
        self.printer = printer
        self.segments: list[SegmentEvent] = []
        self.ends = 0
        self.follow_goals = 0
        self._starts: dict[str, int] = {}
        self._done = asyncio.Event()
        self._refollow = asyncio.Event()

    async def setup(self) -> None:
        self._done = asyncio.Event()
        self._refollow = asyncio.Event()
        self.goal_out = self.publisher(self.keys.executor_goal)
        self.subscribe(self.keys.task_segment, self.on_segment)
        self.subscribe(self.keys.executor_result, self.on_result)

    def _follow(self) -> None:
        self.follow_goals += 1
        self.goal_out.put(ExecutorGoal(goal_id=f"teach-follow-{self.follow_goals}",
                                       action="follow", arm=self.arm, timeout_s=60.0))

    def on_result(self, key: str, msg: ExecutorResult) -> None:
        if msg.action == "follow" and msg.goal_id == f"teach-follow-{self.follow_goals}":
            self.printer(f"executor left follow mode ({msg.cause or 'ok'}); following again")
            self._refollow.set()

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
            if self.ends >= self.want:
                self._done.set()

    async def main(self) -> int:
        await asyncio.sleep(0.5)  # routes to the executor settle
        self._follow()
        deadline = time.monotonic() + self.timeout_s if self.timeout_s else math.inf
        while not self._done.is_set():
            if time.monotonic() > deadline:
                self.printer(f"timeout: {self.ends} of {self.want} demonstrations segmented")
                return 1
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._refollow.wait(), 0.5)
            if self._refollow.is_set():
                self._refollow.clear()
                self._follow()
        return 0


# --------------------------------------------------------------------------- assembly


MODULES = {
    "sim_bridge": ("sim_bridge.node", "SimBridgeNode"),
    "teacher": ("sim_bridge.teacher_node", "TeacherNode"),
    "smoother": ("services.smoother.node", "SmootherNode"),
    "mapper": ("services.mapper.node", "MapperNode"),
    "executor": ("services.executor.node", "ExecutorNode"),
    "perception": ("services.perception.node", "PerceptionNode"),
}


class MissingNodeError(RuntimeError):
    """A node this session needs is not built yet."""


def node_class(name: str) -> type[Node]:
    """The node class, or MissingNodeError naming the module that is not there."""
    import importlib

    module_name, cls_name = MODULES[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and module_name.startswith(err.name):
            raise MissingNodeError(f"{module_name} is not built yet") from None
        raise
    try:
        return getattr(module, cls_name)
    except AttributeError:
        raise MissingNodeError(f"{module_name} has no {cls_name} yet") from None


def make_config(cls: type[Node], **values: Any) -> NodeConfig:
    """``cls.Config`` from the fields it has (others are left out with a warning, so a
    renamed field in a node under construction does not stop the session)."""
    known = {f.name for f in dataclasses.fields(cls.Config)}
    unknown = sorted(set(values) - known)
    if unknown:
        log.warning("%s has no config fields %s; using its defaults", cls.__name__, unknown)
    return cls.Config(**{k: v for k, v in values.items() if k in known})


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
    closed_loop: bool = True
    pause_s: float = 2.0
    timeout_s: float = 0.0  # wall seconds (0: derived from the number of demos)
    head_width: int = 320
    head_height: int = 240


def build_nodes(opt: TeachOptions, bus: BusConfig) -> dict[str, Node]:
    """Every node of a teaching session (the driver and segmenter included), not yet running."""
    cls = {name: node_class(name) for name in MODULES}
    nodes: dict[str, Node] = {
        "sim_bridge": cls["sim_bridge"](make_config(
            cls["sim_bridge"], scene=opt.scene, seed=opt.seed, fast=opt.fast, speed=opt.speed,
            head_width=opt.head_width, head_height=opt.head_height, wrist_rate_hz=0.0,
            rtf_log_period_s=0.0), bus),
        "smoother": cls["smoother"](make_config(cls["smoother"]), bus),
        "mapper": cls["mapper"](make_config(cls["mapper"], arms=[opt.arm]), bus),
        "executor": cls["executor"](make_config(cls["executor"], arm=opt.arm), bus),
        # Blue from S 150 up: the preset (S >= 100) also takes the puppet's trousers.
        "perception": cls["perception"](make_config(
            cls["perception"], colors={"blue": [[100, 150, 50, 130, 255, 255]]},
            max_objects=3), bus),  # red: the teacher's block and parts of Baxter's red arm
        "segmenter": TeachSegmenterNode(TeachSegmenterConfig(
            arm=opt.arm, hand_joint="HandRight" if opt.arm == "right" else "HandLeft"), bus),
        "teacher": cls["teacher"](make_config(
            cls["teacher"], seed=opt.seed, demos=opt.demos, arm=opt.arm, noise=opt.noise,
            closed_loop=opt.closed_loop, pause_s=opt.pause_s), bus),
    }
    return nodes


async def run_session(opt: TeachOptions, bus: BusConfig,
                      printer: Callable[[str], None] = print) -> tuple[int, dict[str, Node]]:
    """Run a teaching session until ``opt.demos`` demonstrations ended; (exit code, nodes)."""
    nodes = build_nodes(opt, bus)
    timeout = opt.timeout_s or 60.0 + 20.0 * opt.demos / (opt.speed if not opt.fast else 1.0)
    driver = TeachDriver(opt.demos, opt.arm, timeout, printer, bus)
    tasks: dict[str, asyncio.Task[int]] = {}
    order = ["sim_bridge", "smoother", "mapper", "executor", "perception", "segmenter"]
    try:
        for name in order:
            tasks[name] = asyncio.create_task(nodes[name].run(install_signals=False))
            await _wait_running(nodes[name], tasks[name])
        tasks["driver"] = asyncio.create_task(driver.run(install_signals=False))
        await _wait_running(driver, tasks["driver"])
        tasks["teacher"] = asyncio.create_task(nodes["teacher"].run(install_signals=False))
        await _wait_running(nodes["teacher"], tasks["teacher"])
        done, _ = await asyncio.wait(set(tasks.values()), return_when=asyncio.FIRST_COMPLETED)
        code = tasks["driver"].result() if tasks["driver"] in done else 1
        for name, task in tasks.items():
            if task in done and name != "driver" and not task.cancelled():
                exc = task.exception()
                printer(f"node {name} stopped early: {exc!r}" if exc else f"node {name} stopped")
    finally:
        # Upstream first, each awaited, so no node publishes into one already gone.
        for name in ["teacher", "smoother", "mapper", "executor", "segmenter", "perception",
                     "sim_bridge", "driver"]:
            node = driver if name == "driver" else nodes[name]
            node.stop()
            if name in tasks:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(asyncio.shield(tasks[name]), 15.0)
        await asyncio.gather(*tasks.values(), return_exceptions=True)
    nodes["driver"] = driver
    return code, nodes


async def _wait_running(node: Node, task: asyncio.Task[Any], timeout: float = 60.0) -> None:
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
    t, e = np.array(teacher.feedback_log).T
    during = np.array([teacher.active(float(x))[0] >= 0 for x in t])
    if not during.any():
        return "robot tracking: no feedback during the demonstrations"
    e = e[during]
    return (f"robot hand vs the teacher's intended path: RMS {np.sqrt(np.mean(e**2)) * 1000:.1f} mm, "
            f"p95 {np.percentile(e, 95) * 1000:.1f} mm, max {e.max() * 1000:.1f} mm "
            f"({e.size} endpoint samples)")


# --------------------------------------------------------------------------- command line


def cmd_teach(args: argparse.Namespace) -> int:
    opt = TeachOptions(demos=args.demos, seed=args.seed, scene=args.scene, fast=args.fast,
                       speed=args.speed, arm=args.arm, noise=not args.no_noise,
                       closed_loop=not args.open_loop, pause_s=args.pause,
                       timeout_s=args.timeout)
    bus = BusConfig(port=args.port)
    print(f"lfd teach: {opt.demos} demonstrations, seed {opt.seed}, scene {opt.scene}, "
          f"bus tcp/127.0.0.1:{args.port}", flush=True)
    try:
        code, nodes = asyncio.run(run_session(opt, bus, lambda s: print(s, flush=True)))
    except MissingNodeError as err:
        print(f"lfd teach: {err}", file=sys.stderr)
        return 2
    seg = nodes["segmenter"]
    print(tracking_summary(nodes), flush=True)
    print(f"lfd teach: {sum(e.kind == 'end' for e in getattr(seg, 'events', []))} of "
          f"{opt.demos} demonstrations segmented", flush=True)
    return code


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``teach`` to the ``lfd`` command line."""
    p = subparsers.add_parser(
        "teach", help="a synthetic teaching session, segmented live",
        description="Run the simulator (scene_teach), the synthetic teacher, smoother, mapper, "
                    "executor in follow mode, perception and a segmenter in one process on a "
                    "loopback Zenoh bus; print each demonstration's start, end and duration. "
                    "Exit 0 once --demos demonstrations are segmented.")
    p.add_argument("--scene", default="teach", help="simulator scene (default teach)")
    p.add_argument("--demos", type=int, default=3, help="demonstrations to give (default 3)")
    p.add_argument("--seed", type=int, default=1, help="teacher and layout seed (default 1)")
    p.add_argument("--fast", action="store_true",
                   help="run the simulator as fast as possible (the teacher follows its clock)")
    p.add_argument("--speed", type=float, default=1.0, help="sim speed factor (default 1)")
    p.add_argument("--arm", choices=("right", "left"), default="right", help="robot arm taught")
    p.add_argument("--pause", type=float, default=2.0, help="rest between demonstrations (s)")
    p.add_argument("--no-noise", action="store_true", help="exact skeletons (no Kinect noise)")
    p.add_argument("--open-loop", action="store_true", help="teacher ignores the robot's hand")
    p.add_argument("--timeout", type=float, default=0.0, help="give up after S wall seconds")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="bus port on 127.0.0.1")
    p.set_defaults(func=cmd_teach)
