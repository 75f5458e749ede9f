"""The sim_bridge node: the simulated Baxter on the bus.

Threading. A dedicated simulation thread owns the robot (:class:`MujocoRobot`; its EGL
context is created there, so rendering happens there too). It steps physics in 10 ms ticks
of ten 1 ms steps (the simulator's control chunk), sleeping before each tick until the wall
clock x speed catches up (or not at all with ``fast``), applies the commands the asyncio
handlers validated and queued (a ``queue.SimpleQueue``: the only hand-over between the two
threads), and publishes straight from that thread (Zenoh publishers are thread-safe). The
asyncio loop only decodes, validates, refuses (Fault) and queues. MuJoCo holds the GIL while
it steps or renders, so a 20 ms head-camera render delays the loop by that much; with the
default rates the loop stays responsive because the thread sleeps most of the time.

Cost. Everything the thread does between physics ticks slows the physics, so the 100 Hz
streams (joint states, two endpoints, clock) and the truth are not built as validated
``msgspec`` structs (construction-time validation alone cost ~130 us per 10 ms tick, a
quarter of the physics): they are encoded from plain dicts with the messages' field names
(:class:`~sim_bridge.fast_streams.RawOut`: one reused header dict, counts folded into the
health counters when they are read rather than a lock per message; a byte template
rewritten in place measured slower). Receivers validate on decode as always; ``tests/integration/test_sim_bridge_node.py``
decodes every stream. What is left per tick, measured on the sim thread (cameras off): the
endpoint maths (~8 us for both arms), the joint state (~2.5 us), the scripted motion when
asked for (~4 us), and the Zenoh puts: ~1 us each with nobody subscribed, but with a
subscriber the first put of a tick wakes Zenoh's I/O thread, ~25-30 us (median, on a 2-vCPU
VM) before the others find it awake (~2 us). Neither putting the tick's messages in one
burst nor a sender thread of our own (the wake-up just moves to its queue, plus GIL
hand-overs) measured better, so the thread publishes itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from protocol import baxter
from protocol.messages import (
    CameraFrame,
    Fault,
    GripperCommand,
    Header,
    JointCommand,
    PuppetState,
)
from services.runtime import BusConfig, Node, NodeConfig
from sim_bridge.commands import (
    CommandRefused,
    check_gripper_command,
    check_joint_command,
    puppet_points,
)
from sim_bridge.fast_streams import RawOut, StreamCounters, array_dict
from sim_bridge.obstacle_truth import ObstacleWatch
from sim_bridge.robot import MujocoRobot, RobotInterface
from sim_bridge.scene import LAYOUTS
from sim_bridge.sim import STREAM_GAP_S

TICK_STEPS = 10  # physics steps per loop tick: the simulator's control chunk (10 ms)
STEP_S = 0.001
STEP_NS = 1_000_000
MAX_LAG_S = 0.5  # paced runs this far behind the wall clock stop trying to catch up
FAULT_REPEAT_S = 0.5  # the same fault on the same key is published at most this often
HEAD_CAMERA = "head_camera"
WRIST_CAMERAS = ("right_hand_camera", "left_hand_camera")
MOTIONS = ("", "scripted")


@dataclass
class SimBridgeConfig(NodeConfig):
    scene: str = "assembly"  # scene: assembly, teach, grasp, or a path to an MJCF file
    seed: int = 0  # seed of the randomised block layout
    speed: float = 1.0  # sim seconds per wall second (1.0 = real time)
    fast: bool = False  # run as fast as possible (speed is ignored)
    duration_s: float = 0.0  # stop after this much sim time (0 = run until stopped)
    state_rate_hz: float = 100.0  # robot/joint_states and robot/{arm}/endpoint (at most 100)
    clock_rate_hz: float = 100.0  # clock messages (at most 100)
    head_rate_hz: float = 15.0  # head RGB-D frames (0 disables the head camera)
    # 480 x 360: a block 1.2 m away spans ~150 px; at 320 x 240 (~70 px) its yaw was off by
    # over 2 degrees on 1 layout in 5 (40 eval layouts, seeds 100-139), enough to land A on
    # B's stud tops (1 mm clearance). A Kinect v2 gives 512 x 424 depth.
    head_width: int = 480  # head image width (px)
    head_height: int = 360  # head image height (px)
    head_depth: bool = True  # publish the head depth image (32FC1, metres) with the RGB
    wrist_rate_hz: float = 5.0  # RGB frames of both wrist cameras (0 disables them)
    wrist_width: int = 160  # wrist image width (px)
    wrist_height: int = 120  # wrist image height (px)
    publish_truth: bool = True  # ground-truth object poses on sim/truth (evaluation only)
    truth_rate_hz: float = 10.0  # sim/truth rate
    command_timeout_s: float = 0.5  # an arm moving with no command for this long holds (0 = never)
    limit_tolerance_rad: float = 1e-3  # joint goals this far past a limit are clamped; further: refused
    motion: str = ""  # "scripted": arms no command has reached follow a demo motion
    rtf_log_period_s: float = 5.0  # wall seconds between real-time-factor log lines (0 = never)
    video_path: str = ""  # write an mp4 of the overview camera here (empty = no video)
    video_rate_hz: float = 15.0  # video frames per sim second
    video_width: int = 480  # video size (px)
    video_height: int = 360
    layout: str = "default"  # where the blocks may be placed: default, or eval (lfd eval's wider ranges)
    sensor_noise: bool = False  # sim.SensorNoise on camera RGB and depth, joint angles and wrist F/T
    controller_lead_s: float = 0.05  # faster than real time: sim s the physics may run ahead of the newest streamed joint command's stamp (0 = never wait)
    controller_wait_s: float = 0.5  # wall s to wait for that command before running on (the controller paused); below the executor's 1 s joint-state timeout

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed must be a positive number, got {self.speed}")
        for name in ("state_rate_hz", "clock_rate_hz"):
            if not 0 < getattr(self, name) <= 1000 / TICK_STEPS:
                raise ValueError(f"{name} must be in (0, {1000 // TICK_STEPS}] Hz "
                                 f"(one {TICK_STEPS} ms tick), got {getattr(self, name)}")
        for name in ("head_rate_hz", "wrist_rate_hz", "truth_rate_hz", "video_rate_hz"):
            if not 0 <= getattr(self, name) <= 1000 / TICK_STEPS:
                raise ValueError(f"{name} must be in [0, {1000 // TICK_STEPS}] Hz, "
                                 f"got {getattr(self, name)}")
        for name, most in (("head_width", 1280), ("head_height", 960), ("wrist_width", 1280),
                           ("wrist_height", 960)):  # the scenes' offscreen buffer
            if not 0 < getattr(self, name) <= most:
                raise ValueError(f"{name} must be in (0, {most}] px, got {getattr(self, name)}")
        for name in ("duration_s", "command_timeout_s", "limit_tolerance_rad", "rtf_log_period_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {self.layout!r}")
        for name in ("controller_lead_s", "controller_wait_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.motion not in MOTIONS:
            raise ValueError(f"motion must be one of {MOTIONS}, got {self.motion!r}")


@dataclass
class _Stream:
    """Something published every ``period`` physics steps (due times kept as floats so that
    rates that are not whole ticks keep their average)."""

    period: float
    publish: Any
    next_due: float = 0.0


class _Pacer:
    """Keeps sim time at ``speed`` x the wall clock (``None``: as fast as possible)."""

    def __init__(self, speed: float | None) -> None:
        self.speed = speed
        self.wall0, self.step0 = time.perf_counter(), 0

    def wait_until(self, step: int) -> None:
        """Sleep until the wall clock reaches physics step ``step`` (called before stepping
        to it: states are then published a step's compute time late, never early)."""
        if self.speed is None:
            return
        target = self.wall0 + (step - self.step0) * STEP_S / self.speed
        now = time.perf_counter()
        if target > now:
            time.sleep(target - now)
        elif now - target > MAX_LAG_S:
            self.wall0, self.step0 = now, step  # too far behind: carry on from here


class _RateMeter:
    """The real-time factor over 1 s wall windows (for the clock), logged every
    ``log_period`` wall seconds."""

    def __init__(self, log_period: float, log: Any) -> None:
        self.start = self.win_wall = self.log_wall = time.perf_counter()
        self.win_step = self.log_step = 0
        self.rtf = 0.0
        self._period, self._log = log_period, log

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def update(self, step: int) -> bool:
        """True when a new window closed (``rtf`` updated)."""
        now = time.perf_counter()
        if self._period and now - self.log_wall >= self._period:
            self._log.info("sim t=%.1f s, real-time factor %.2f", step * STEP_S,
                           (step - self.log_step) * STEP_S / (now - self.log_wall))
            self.log_wall, self.log_step = now, step
        if now - self.win_wall < 1.0:
            return False
        self.rtf = (step - self.win_step) * STEP_S / (now - self.win_wall)
        self.win_wall, self.win_step = now, step
        return True


class _ScriptedMotion:
    """``sim_tools.scripted_targets`` for both arms in one go, bit for bit (the sine is
    shared, the left arm's sign flips are folded into its amplitudes, np.clip is spelled
    minimum/maximum): about 2.5 us a tick instead of 8."""

    def __init__(self) -> None:
        # sim_tools imports OpenCV: only when a scripted motion is asked for.
        from sim_bridge.sim_tools import _AMPLITUDE, _NEUTRAL, _PERIOD

        self._neutral, self._period = _NEUTRAL, _PERIOD
        # Multiplying by +-1 is exact, so folding the signs in first changes no bit.
        self._amp = np.array([_AMPLITUDE * np.array([s, 1, s, 1, s, 1, s])
                              for s in (1.0 if arm == "right" else -1.0 for arm in baxter.ARMS)])

    def targets(self, t: float) -> np.ndarray:
        """Goals (2, 7) at time ``t``, rows in ``baxter.ARMS`` order."""
        q = self._neutral + self._amp * np.sin(2.0 * math.pi * t / self._period)
        return np.minimum(np.maximum(q, baxter.LOWER), baxter.UPPER)


# --------------------------------------------------------------------------- the node

class SimBridgeNode(Node):
    """The simulated Baxter (MuJoCo): takes cmd/{arm}/joints and cmd/{arm}/gripper, publishes
    joint states, endpoints (hand pose, wrist wrench, gripper), head and wrist camera frames,
    the sim clock and ground truth. Bad commands are refused with a Fault and the arm holds;
    an arm left moving without commands for command_timeout_s holds. Runs at real time, at a
    speed factor, or as fast as possible."""

    kind = "sim_bridge"
    Config = SimBridgeConfig
    inputs = ("cmd_joints", "cmd_gripper", "puppet")
    outputs = ("joint_states", "endpoint", "camera_rgb", "camera_depth", "clock", "truth", "fault")
    config: SimBridgeConfig

    def __init__(self, config: SimBridgeConfig | None = None, bus: BusConfig | None = None) -> None:
        super().__init__(config, bus)
        self.counters = StreamCounters(self._bad_payload_seen, self.keys.counted)
        self._commands: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self._halt = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._sim_ns = 0
        self._fault_last: dict[tuple[str, str], float] = {}
        self._raw: list[RawOut] = []
        self._missing_bodies: set[str] = set()  # mocap bodies sim/puppet named, not in the scene
        self.robot: RobotInterface | None = None
        # Filled by the simulation thread; read by tests, logs and the benchmark.
        # cpu_s: the whole process (Zenoh's I/O threads too); thread_cpu_s: the sim thread.
        # physics_s: wall time inside the simulator's step (MuJoCo and its rate limiter).
        self.stats: dict[str, float] = {"steps": 0, "wall_s": 0.0, "cpu_s": 0.0,
                                        "thread_cpu_s": 0.0, "physics_s": 0.0, "rtf": 0.0, "holds": 0,
                                        "controller_waits_expired": 0}

    def now_ns(self) -> int:
        """Sim time: everything this node publishes is stamped with it."""
        return self._sim_ns

    # ------------------------------------------------------------------ setup / teardown
    async def setup(self) -> None:
        k = self.keys
        self._done = asyncio.Event()
        self.fault_pub = self.publisher(k.fault(self.name))
        self.subscribe(k.pattern("cmd_joints"), self.on_joint_command, delivery="fifo")
        self.subscribe(k.pattern("cmd_gripper"), self.on_gripper_command, delivery="fifo")
        self.subscribe(k.puppet, self.on_puppet, delivery="latest")
        c = self.config
        self._cam_out = {}
        cams = ([HEAD_CAMERA] if c.head_rate_hz else []) + (list(WRIST_CAMERAS) if c.wrist_rate_hz else [])
        for cam in cams:
            self._cam_out[cam, "rgb"] = self.publisher(k.camera(cam, "rgb"))
        if c.head_rate_hz and c.head_depth:
            self._cam_out[HEAD_CAMERA, "depth"] = self.publisher(k.camera(HEAD_CAMERA, "depth"))
        self._truth_out: RawOut | None = None  # declared with the other sim-thread streams
        self._obstacle: ObstacleWatch | None = None  # the scene's obstacle's contacts, if one
        self._thread = threading.Thread(target=self._sim_thread, name=f"{self.name}-sim", daemon=True)
        self._thread.start()
        await asyncio.to_thread(self._ready.wait, 60.0)
        if self._error is not None:
            raise RuntimeError(f"simulator failed to start: {self._error!r}") from self._error

    def _declare_streams(self, joint_names: tuple[str, ...]) -> None:
        """The 100 Hz outputs and the truth (called once the robot has told its joint names)."""
        k, c = self.keys, self.config
        self._names = msgspec.Raw(msgspec.msgpack.encode(list(joint_names)))  # encoded once
        self._js_out = RawOut(self, k.joint_states)
        self._ep_out = {arm: RawOut(self, k.endpoint(arm), "base") for arm in baxter.ARMS}
        self._clock_out = RawOut(self, k.clock)
        self._raw += [self._js_out, self._clock_out, *self._ep_out.values()]
        if c.publish_truth and c.truth_rate_hz:
            self._truth_out = RawOut(self, k.truth, "base")
            self._raw.append(self._truth_out)

    async def main(self) -> int:
        await self._done.wait()
        if self._error is not None:
            raise RuntimeError(f"simulation thread failed: {self._error!r}") from self._error
        return 0

    async def teardown(self) -> None:
        self._halt.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 30.0)
            if self._thread.is_alive():
                self.log.error("simulation thread did not stop within 30 s")
        for out in self._raw:
            out.undeclare()

    # ------------------------------------------------------------------ handlers (asyncio loop)
    def on_joint_command(self, key: str, msg: JointCommand) -> None:
        try:
            q = check_joint_command(self._key_arm(key), msg, self.config.limit_tolerance_rad)
        except CommandRefused as err:
            self._refuse(key, err)
            return
        self._commands.put(("joints", msg.arm, q, msg.header.stamp_ns * 1e-9))

    def on_gripper_command(self, key: str, msg: GripperCommand) -> None:
        try:
            arm, verb, opening = check_gripper_command(self._key_arm(key), msg)
        except CommandRefused as err:
            self._refuse(key, err)
            return
        self._commands.put(("gripper", arm, verb, opening))

    def on_puppet(self, key: str, msg: PuppetState) -> None:
        self._commands.put(("puppet", puppet_points(msg), msg.block_position,
                            msg.target_position, msg.wall_pose))

    def _key_arm(self, key: str) -> str:
        return self.keys.parse(key)[1]["arm"]

    def _refuse(self, key: str, err: CommandRefused) -> None:
        if err.hold is not None:
            self._commands.put(("hold", err.hold))
        held = f"; the {err.hold} arm holds" if err.hold else ""
        self.fault(err.code, f"refused: {err}{held}", key)

    def fault(self, code: str, message: str, key: str = "") -> None:
        """Publish a Fault (asyncio loop only), at most once per FAULT_REPEAT_S per key and
        code so a flood of bad commands does not become a flood of faults."""
        now = time.monotonic()
        if now - self._fault_last.get((key, code), -math.inf) < FAULT_REPEAT_S:
            return
        self._fault_last[key, code] = now
        self.log.warning("%s: %s", code, message)
        self.fault_pub.put(Fault(node=self.name, code=code, message=message, key=key))

    def _bad_payload_seen(self, key: str, reason: str) -> None:
        """Runs on a Zenoh thread: an undecodable command (NaN, garbage) also stops the arm."""
        try:
            spec, params = self.keys.parse(key)
        except LookupError:
            return
        if spec.name not in ("cmd_joints", "cmd_gripper") or self.loop is None:
            return
        arm = params.get("arm")
        err = CommandRefused("bad_payload", f"undecodable command ({reason})",
                             arm if arm in baxter.ARMS else None)
        with contextlib.suppress(RuntimeError):  # loop closed during shutdown
            self.loop.call_soon_threadsafe(self._refuse, key, err)

    # ------------------------------------------------------------------ simulation thread
    def _sim_thread(self) -> None:
        c = self.config
        self._video = None  # cv2.VideoWriter, opened by the first video frame
        try:
            robot = MujocoRobot(c.scene, seed=c.seed, layout=c.layout, sensor_noise=c.sensor_noise)
            robot.connect()  # here: the EGL context belongs to this thread
            self._declare_streams(robot.read_joints().names)
            if self._cam_out:  # the first render creates the GL context (~0.4 s): not mid-run
                robot.read_camera(HEAD_CAMERA, 8, 8)
        except BaseException as err:  # reported by setup()
            self._error = err
            self._ready.set()
            return
        self.robot = robot
        # What touches the obstacle (a scene with one): ground truth for the eval's scoring.
        self._obstacle = ObstacleWatch.of(robot.sim.model) if robot.sim is not None else None
        self._ready.set()
        try:
            self._run(robot)
        except BaseException as err:
            self._error = err
            self.log.exception("simulation thread failed")
        finally:
            if self._video is not None:
                self._video.release()
            robot.disconnect()
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(self._done.set)

    def _streams(self, robot: MujocoRobot) -> list[_Stream]:
        c = self.config
        streams = [_Stream(1000.0 / c.state_rate_hz, self._publish_state),
                   _Stream(1000.0 / c.clock_rate_hz, self._publish_clock)]
        if self._truth_out is not None:
            streams.append(_Stream(1000.0 / c.truth_rate_hz, self._publish_truth))
        if c.head_rate_hz:
            streams.append(_Stream(1000.0 / c.head_rate_hz, self._publish_head))
        if c.wrist_rate_hz:
            streams.append(_Stream(1000.0 / c.wrist_rate_hz, self._publish_wrists))
        if c.video_path and c.video_rate_hz:
            streams.append(_Stream(1000.0 / c.video_rate_hz, self._video_frame))
        for s in streams:
            s.next_due = TICK_STEPS  # the first of each after the first tick
        return streams

    def _run(self, robot: MujocoRobot) -> None:
        c = self.config
        self._last_cmd = {arm: -math.inf for arm in baxter.ARMS}
        self._watch: set[str] = set()  # arms commanded and not yet timed out
        self._commanded: set[str] = set()
        self._last_stamp = {arm: -math.inf for arm in baxter.ARMS}  # newest command's stamp (s)
        self._stream_gap = {arm: math.inf for arm in baxter.ARMS}  # between its last two stamps
        self._rtf = 0.0
        streams = self._streams(robot)
        scripted = c.motion == "scripted"
        if scripted:
            self._script = _ScriptedMotion()
        end = int(round(c.duration_s / STEP_S)) if c.duration_s else None
        t0_ns = robot.time_ns()
        pacer = _Pacer(None if c.fast else c.speed)
        # At real time the robot never waits for its controller (hardware would not); faster
        # than that, it must not outrun one, or a force-guarded press would react later (in
        # sim time) the faster the machine is: see _wait_for_controller.
        lockstep = c.controller_lead_s > 0 and (c.fast or c.speed > 1.0)
        meter = _RateMeter(c.rtf_log_period_s, self.log)
        cpu0, thread0 = time.process_time(), time.thread_time()
        self.log.info("simulating %s (seed %d) %s", c.scene, c.seed,
                      "as fast as possible" if c.fast else f"at {c.speed:g}x real time")
        step = 0
        physics = 0.0  # wall seconds inside robot.step: what the loop costs beyond it shows
        while not self._halt.is_set() and (end is None or step < end):
            self._apply_commands(robot)
            if scripted:
                self._scripted(robot, step * STEP_S)
            pacer.wait_until(step + TICK_STEPS)
            if lockstep:
                self._wait_for_controller(robot, (t0_ns + step * STEP_NS) * 1e-9)
            t_physics = time.perf_counter()
            robot.step(TICK_STEPS)
            physics += time.perf_counter() - t_physics
            if self._obstacle is not None:
                self._obstacle.tick(robot.sim.data)  # type: ignore[union-attr]
            step += TICK_STEPS
            t_ns = t0_ns + step * STEP_NS
            self._sim_ns = t_ns
            for s in streams:
                if step >= s.next_due:
                    s.publish(robot, t_ns)
                    while s.next_due <= step:
                        s.next_due += s.period
            if self._watch:
                self._watchdog(robot, step * STEP_S)
            if meter.update(step):
                self._rtf = meter.rtf
                self.stats["steps"], self.stats["wall_s"] = step, meter.elapsed()
        wall = meter.elapsed()
        self.stats.update(steps=step, wall_s=wall, cpu_s=time.process_time() - cpu0,
                          thread_cpu_s=time.thread_time() - thread0, physics_s=physics,
                          rtf=step * STEP_S / wall if wall > 0 else 0.0)
        self.log.info("simulated %.2f s in %.2f s wall: real-time factor %.2f; sim thread CPU "
                      "%.2f s, of which physics %.2f s", step * STEP_S, wall, self.stats["rtf"],
                      self.stats["thread_cpu_s"], physics)

    def _apply_commands(self, robot: MujocoRobot) -> None:
        if self._commands.empty():  # the usual case: cheaper than get_nowait's exception
            return
        while True:
            try:
                cmd = self._commands.get_nowait()
            except queue.Empty:
                return
            self._apply(robot, cmd)

    def _apply(self, robot: MujocoRobot, cmd: tuple[Any, ...]) -> None:
        """One queued command (sim thread)."""
        kind = cmd[0]
        if kind == "joints":
            _, arm, q, stamp = cmd
            # A stamp on another clock (a wall-clock sender) is no use for the speed.
            known = abs(stamp - self._sim_ns * 1e-9) < 1.0
            robot.send_joint_targets(arm, q, stamp if known else None)
            self._stream_gap[arm] = stamp - self._last_stamp[arm] if known else math.inf
            self._last_stamp[arm] = stamp if known else -math.inf
            self._last_cmd[arm] = self._sim_ns * 1e-9
            self._watch.add(arm)
            self._commanded.add(arm)
        elif kind == "gripper":
            robot.send_gripper(cmd[1], cmd[2], cmd[3])
        elif kind == "hold":
            robot.hold(cmd[1])
            self._watch.discard(cmd[1])
            self.stats["holds"] += 1
        elif kind == "puppet":
            robot.pose_puppet(cmd[1])
            if cmd[2] is not None and robot.has_body("teacher_block"):
                robot.set_mocap("teacher_block", cmd[2])
            # The person's layout, when it changes between demonstrations (varied layouts).
            for body, pose in (("teacher_target", cmd[3]), ("teacher_obstacle", cmd[4])):
                if pose is None:
                    continue
                if not robot.has_body(body):
                    if body not in self._missing_bodies:  # a teacher set up for another scene
                        self._missing_bodies.add(body)
                        self.log.error("sim/puppet moves %r, which scene %r does not have: "
                                       "ignored", body, self.config.scene)
                    continue
                yaw = pose[3] if len(pose) > 3 else None
                robot.set_mocap(body, pose[:3], None if yaw is None else
                                [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])

    def _wait_for_controller(self, robot: MujocoRobot, t: float) -> None:
        """Faster than real time, hold the physics while a controller streaming joint
        commands (stamps <= STREAM_GAP_S apart) is more than controller_lead_s behind sim time
        ``t``: the controller then sees the robot with at most that delay however fast the
        simulation runs, as it would at real time. A stream that pauses for controller_wait_s
        of wall time (the controller waits, or died: the watchdog handles that) is let go."""
        c = self.config
        deadline = None
        while True:
            behind = [a for a in baxter.ARMS if self._stream_gap[a] <= STREAM_GAP_S
                      and t - self._last_stamp[a] > c.controller_lead_s]
            if not behind or self._halt.is_set():
                return
            now = time.monotonic()
            deadline = deadline or now + c.controller_wait_s
            if now >= deadline:
                for arm in behind:
                    self._stream_gap[arm] = math.inf  # until it streams again
                self.stats["controller_waits_expired"] += 1
                return
            try:
                cmd = self._commands.get(timeout=deadline - now)
            except queue.Empty:
                continue
            self._apply(robot, cmd)
            self._apply_commands(robot)  # and any that came with it

    def _watchdog(self, robot: MujocoRobot, t: float) -> None:
        """An arm whose commands stopped ``command_timeout_s`` ago holds if still moving."""
        timeout = self.config.command_timeout_s
        if not timeout:
            return
        for arm in list(self._watch):
            if t - self._last_cmd[arm] > timeout:
                self._watch.discard(arm)
                if robot.is_moving(arm):
                    robot.hold(arm)
                    self.stats["holds"] += 1
                    msg = (f"no command for the moving {arm} arm for {timeout:g} s "
                           f"(sim time {t:.3f} s): the arm holds")
                    with contextlib.suppress(RuntimeError):
                        self.loop.call_soon_threadsafe(self.fault, "command_timeout", msg,
                                                       self.keys.cmd_joints(arm))

    def _scripted(self, robot: MujocoRobot, t: float) -> None:
        goals = self._script.targets(t)
        for i, arm in enumerate(baxter.ARMS):
            if arm not in self._commanded:
                robot.send_joint_targets(arm, goals[i])

    # ------------------------------------------------------------------ video (sim thread)
    def _video_frame(self, robot: MujocoRobot, t_ns: int) -> None:
        """One overview frame into the mp4 (opened on first use, closed at shutdown)."""
        import cv2

        c = self.config
        if self._video is None:
            Path(c.video_path).parent.mkdir(parents=True, exist_ok=True)
            self._video = cv2.VideoWriter(c.video_path, cv2.VideoWriter_fourcc(*"mp4v"),
                                          c.video_rate_hz, (c.video_width, c.video_height))
        camera = "overview" if "overview" in robot.cameras else HEAD_CAMERA
        frame = robot.read_camera(camera, c.video_width, c.video_height).rgb
        self._video.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))

    # ------------------------------------------------------------------ publishing (sim thread)
    def _publish_state(self, robot: MujocoRobot, t_ns: int) -> None:
        js = robot.read_joints()
        self._js_out.put({"names": self._names, "position": array_dict(js.positions),
                          "velocity": array_dict(js.velocities), "effort": array_dict(js.efforts)}, t_ns)
        for arm, ep in robot.read_endpoints().items():
            self._ep_out[arm].put({
                "arm": arm, "position": ep.position, "orientation": ep.quaternion,
                "force": ep.force, "torque": ep.torque, "force_hand": ep.force_hand,
                "gripper_opening": ep.gripper_opening}, t_ns)

    def _publish_clock(self, robot: MujocoRobot, t_ns: int) -> None:
        self._clock_out.put({"real_time_factor": self._rtf}, t_ns)

    def _publish_truth(self, robot: MujocoRobot, t_ns: int) -> None:
        assert self._truth_out is not None
        # SimTruth's fields, as ObjectPose dicts (structs here cost ~5 us a message).
        truth: dict[str, object] = {"objects": [{"name": n, "position": p, "orientation": q}
                                                for n, (p, q) in robot.truth().items()]}
        if self._obstacle is not None:
            truth["obstacle"] = self._obstacle.summary()
        self._truth_out.put(truth, t_ns)

    def _publish_head(self, robot: MujocoRobot, t_ns: int) -> None:
        c = self.config
        self._publish_camera(robot, HEAD_CAMERA, c.head_width, c.head_height, c.head_depth, t_ns)

    def _publish_wrists(self, robot: MujocoRobot, t_ns: int) -> None:
        c = self.config
        for cam in WRIST_CAMERAS:
            self._publish_camera(robot, cam, c.wrist_width, c.wrist_height, False, t_ns)

    def _publish_camera(self, robot: MujocoRobot, cam: str, w: int, h: int, depth: bool,
                        t_ns: int) -> None:
        r = robot.read_camera(cam, w, h, depth=depth)
        i = r.intrinsics
        common = {"header": Header(stamp_ns=t_ns, frame_id=f"{cam}_optical"), "camera": cam,
                  "width": w, "height": h, "fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy,
                  "position": r.position.tolist(), "orientation": r.quaternion.tolist()}
        self._cam_out[cam, "rgb"].put(CameraFrame(encoding="rgb8", step=3 * w,
                                                  data=r.rgb.tobytes(), **common))
        if depth and r.depth is not None:
            common["header"] = Header(stamp_ns=t_ns, frame_id=f"{cam}_optical")
            self._cam_out[cam, "depth"].put(CameraFrame(
                encoding="32FC1", step=4 * w, data=r.depth.astype("<f4").tobytes(), **common))
