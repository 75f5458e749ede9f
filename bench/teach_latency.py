"""Teach-path latency (raw skeleton -> joint command) against three bare Zenoh hops, same run,
plus the smoother's per-frame cost and the followed hand's tracking error.

Latency. The smoother, mapper and executor run as ``lfd run`` subprocesses; this process
plays the Kinect (publishes ``sensors/skeleton/raw``) and the robot (publishes
``robot/joint_states``, receives ``cmd/right/joints``), so both ends are timed on one clock.
Frames come one at a time at the Kinect's 30 Hz (+-10 ms of jitter, so CPUs idle between
frames as they do in use) and move the arm by a few mrad each (the executor rate-limits
joint speed). A command is matched to its frame by content: the mapped targets of frame k
(``teach/mapped/right``, whose stamp is frame k's) equal the command's positions.

In follow mode the executor commands on joint states, at most once per state: a target
goes out as it arrives when the latest state has carried no command yet, else with the
next state; without new targets it repeats the last one at ``command_rate_hz`` (50 Hz) if the
safety layer cut it short, else after ``follow_keepalive_s`` (40 ms). So there are two
pipeline figures:

- ``event``: the robot publishes a joint state (advancing its clock by one frame) as soon as
  frame k's mapped targets arrive, so the executor's tick does not wait. Path: raw ->
  smoother -> mapper -> (here) -> joint state -> executor -> command: three processing hops
  and five transfers. Legs: raw -> mapped (as it reaches this process), and joint state ->
  command.
- ``clocked``: as deployed. Joint states stream at the simulator's 100 Hz on the wall clock;
  the latency includes, for a target that finds the latest state used, the wait for the
  next one (0-10 ms). Its commands are split into those sent as the targets arrived (the
  command carries the stamp of a joint state put before the targets arrived here: the three
  hops alone, the issue's path) and those that went out with a later state.

Peers (three relay processes forwarding bytes of each hop's message size, measured
interleaved with the pipeline): ``bare``: source -> r1 -> r2 -> r3 -> sink (three hops, four
transfers, the issue's peer); ``bare5``: the ``event`` topology with bytes (source -> r1 -> r2
-> sink, which sends the joint-state-sized bytes -> r3 -> sink); ``bare5_loop``: the same with
relays that hand each sample from the Zenoh thread to an asyncio loop before forwarding it, as
a node's subscription does (what is left between it and ``event`` is the nodes' own work).

Each figure is measured idle and with one core kept busy by a spinning process (the spinner
of bench/bus_latency.py). Smoother cost: bench/smoother_cost.py (wall time), run here under
the same conditions, and each node's own work per frame in thread CPU time (which a shared
machine inflates less): decode, Holt / map_frame / safety layer, encode.

Tracking: the simulator (scene teach), smoother, mapper and executor as subprocesses, the
synthetic teacher and a follow driver in this process; the error is the teacher's own
measure (its feedback log: the robot's hand on ``robot/right/endpoint`` against the
teacher's intended hand path), during the demonstrations, as in the e2e teaching test.

Prints a table and writes bench/results/teach_latency.json.

    MUJOCO_GL=egl .venv/bin/python bench/teach_latency.py [--n 400] [--demos 2]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import math
import multiprocessing as mp
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(BENCH))

import bus_latency  # noqa: E402  (its spinner: the same "loaded" condition)
import smoother_cost  # noqa: E402
import zenoh  # noqa: E402

from protocol import codec  # noqa: E402
from protocol.arrays import NDArray  # noqa: E402
from protocol.baxter import arm_joint_names  # noqa: E402
from protocol.keys import Keys  # noqa: E402
from protocol.kinect import N_JOINTS, TRACKED  # noqa: E402
from protocol.messages import (  # noqa: E402
    ExecutorGoal,
    ExecutorResult,
    Header,
    JointCommand,
    JointState,
    MappedJoints,
    SkeletonFrame,
)
from services.executor import ik  # noqa: E402
from services.executor.node import ExecutorConfig  # noqa: E402
from services.runtime import BusConfig, Node, free_port, open_session, zenoh_config  # noqa: E402
from services.runtime.supervisor import ChildProcess, ChildSpec, run_command  # noqa: E402

ARM = "right"
ROBOT_NAMES = list(arm_joint_names("right")) + list(arm_joint_names("left"))
FRAME_S = 1.0 / 30.0  # Kinect period: frames and bare pings are paced alike
JITTER_S = 0.010  # +- on each period: frames land at every phase of the executor's tick
STATE_S = 0.01  # the simulator's joint-state period (100 Hz)
WARMUP = 20  # pipeline samples dropped at the start of each block (follow starting, filter)
AMPLITUDE = 0.04  # rad per arm joint of the taught motion (about 3 mrad per frame)
MOTION_PERIOD = 90  # frames per cycle of it (S0; the other joints' periods are longer)
PERIOD_RATIOS = np.array([1.0, math.sqrt(2.0), math.sqrt(3.0), math.sqrt(5.0)])
MATCH_WINDOW_S = 0.5  # a command later than this after its frame is not matched to it
TARGET_RATIO = 2.0  # pipeline p50 <= this x bare three-hop p50
TARGET_P99_MS = 20.0
# After the last target: the commands stop changing within this, and the deadman hold is
# declared after deadman_s and within this of it (one command period, transport, load).
# Asserted here, not in tests/integration/test_executor_node.py: they are wall-clock figures.
TARGET_SETTLE_MS = 200.0
TARGET_DEADMAN_OVER_MS = 200.0
DEADMAN_MS = ExecutorConfig().deadman_s * 1e3
TARGET_SMOOTHER_US = smoother_cost.TARGET_US
SMOOTHER_CASE = "HoltFilter.update (all tracked)"
# The e2e teaching test's bounds on the same tracking measure (tests/e2e/test_teach_pipeline.py).
TRACKING_RMS_REF_M, TRACKING_P95_REF_M = 0.05, 0.09

# Bare peers, by key prefix (bench-only keys: nothing but the relays and this process uses
# them): "a" source -> r1 -> r2 -> r3 -> sink; "b" and "c" the event topology (r2's output
# goes to the sink, which sends joint-state-sized bytes on hj through r3); "c"'s relays hand
# each sample to an asyncio loop before forwarding it, as a node's subscription does.
PEERS = {"bare": "a", "bare5": "b", "bare5_loop": "c"}


def relay_main(index: int, port: int, size: int, variants: str, handoff: bool) -> int:
    """One bare hop: forward every sample as ``size`` bytes (a subprocess of the bench)."""
    bus = BusConfig(port=port)
    session = zenoh.open(zenoh_config(bus, ["tcp/127.0.0.1:0"], [f"tcp/127.0.0.1:{port}"]))
    payload = bytes(size)
    loop = asyncio.new_event_loop()
    stop = loop.create_future()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, lambda: stop.done() or stop.set_result(None))
    held: list[Any] = []
    # The third hop stands in for the executor: its output is a command (blocking, as there).
    cc = zenoh.CongestionControl.BLOCK if index == 3 else zenoh.CongestionControl.DROP
    for v in variants:
        key_in = (f"bench/{v}/h{index - 1}" if index < 3
                  else "bench/a/h2" if v == "a" else f"bench/{v}/hj")
        pub = session.declare_publisher(f"bench/{v}/h{index}", express=True,
                                        congestion_control=cc)
        if handoff:
            def forward(s: zenoh.Sample, p: Any = pub) -> None:
                with contextlib.suppress(RuntimeError):  # loop closed while stopping
                    loop.call_soon_threadsafe(p.put, payload)
        else:
            def forward(s: zenoh.Sample, p: Any = pub) -> None:
                p.put(payload)
        held += [pub, session.declare_subscriber(key_in, forward)]
    loop.run_until_complete(stop)
    for entity in reversed(held):
        with contextlib.suppress(Exception):
            entity.undeclare()
    loop.close()
    session.close()
    return 0


def start_relays(port: int, sizes: list[int], log_dir: Path) -> list[subprocess.Popen[bytes]]:
    """Six relay processes: three plain ones (peers a, b), three with a loop hand-off (c);
    ``sizes``: each hop's output size."""
    procs = []
    for variants, handoff in (("ab", False), ("c", True)):
        for i, size in enumerate(sizes, start=1):
            cmd = [sys.executable, __file__, "--relay", str(i), "--port", str(port),
                   "--relay-size", str(size), "--relay-variants", variants]
            with open(log_dir / f"relay{i}{variants}.log", "ab") as out:
                procs.append(subprocess.Popen(cmd + (["--relay-handoff"] if handoff else []),
                                              stdout=out, stderr=subprocess.STDOUT))
    return procs


def stop_relays(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM each relay by its pid, SIGKILL what has not exited after 5 s."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


# --------------------------------------------------------------------------- nodes


def start_nodes(specs: list[ChildSpec], port: int, log_dir: Path) -> list[ChildProcess]:
    """``lfd run`` subprocesses (the supervisor's own command line and stop logic)."""
    children = []
    for spec in specs:
        child = ChildProcess(spec, run_command(spec, ["--port", str(port)]), log_dir)
        child.start()
        children.append(child)
    return children


def stop_nodes(children: list[ChildProcess]) -> None:
    for child in children:
        child.signal_stop()
    deadline = time.monotonic() + 10.0
    for child in children:
        child.wait_stopped(deadline)


def wait_alive(session: zenoh.Session, keys: Keys, names: list[str], timeout: float) -> None:
    """Until every node in ``names`` holds its liveliness token; raises on timeout."""
    t_end = time.monotonic() + timeout
    missing = set(names)
    while missing:
        if time.monotonic() > t_end:
            raise RuntimeError(f"nodes did not come up: {sorted(missing)} (see the logs)")
        for r in session.liveliness().get(keys.pattern("alive"), timeout=0.5):
            if r.ok is not None:
                missing.discard(str(r.ok.key_expr).rsplit("/", 1)[-1])
        time.sleep(0.2)


# --------------------------------------------------------------------------- the motion


class Motion:
    """Kinect frames of a person whose mapping gives the robot's arm a slow small sinusoid
    about the synthetic teacher's rest pose (every frame distinct, a few mrad apart)."""

    def __init__(self) -> None:
        from sim_bridge.robot_inverse_teacher import Teacher, TeacherConfig

        self.teacher = Teacher(config=TeacherConfig(noise=False), demos=0)
        self.q_rest = self.teacher.q_rest.copy()
        self.states = NDArray.of(np.full(N_JOINTS, TRACKED, np.uint8))
        self.k = 0

    def q_arm(self, k: int) -> np.ndarray:
        """The arm's seven targets the mapper gives for frame ``k``."""
        # Incommensurate periods: the motion never repeats, so matching by content cannot
        # pair a frame with a command from a later cycle.
        phase = 2 * math.pi * k / (MOTION_PERIOD * PERIOD_RATIOS) + np.arange(4) * 0.9
        return np.concatenate([self.q_rest + AMPLITUDE * np.sin(phase), self.teacher.wrist])

    def frame(self, stamp_ns: int) -> bytes:
        self.k += 1
        kinect = self.teacher.to_kinect(self.teacher.skeleton(self.q_arm(self.k)[:4]))
        return codec.encode(SkeletonFrame(
            header=Header(stamp_ns=stamp_ns, frame_id="kinect", seq=self.k, source="teacher"),
            positions=NDArray.of(kinect), states=self.states, body_id=1))


# --------------------------------------------------------------------------- the rig


class Rig:
    """This process's side of the latency runs: Kinect, robot, bare source and sink."""

    def __init__(self, session: zenoh.Session, keys: Keys, motion: Motion, raw_size: int,
                 seed: int = 0) -> None:
        self.session, self.keys, self.motion = session, keys, motion
        self.rng = random.Random(seed)
        self.q_robot = np.concatenate([motion.q_arm(0), ik.neutral_down("left")])
        self.robot_ns = time.time_ns()  # the robot's clock: monotonic across every block
        self.js_seq = 0
        self.goals = 0
        drop, block = zenoh.CongestionControl.DROP, zenoh.CongestionControl.BLOCK
        # Express where the nodes' publishers are (teacher, smoother, mapper, executor);
        # joint states not, as in sim_bridge.
        self.raw_pub = session.declare_publisher(keys.skeleton_raw, express=True,
                                                 congestion_control=drop)
        self.js_pub = session.declare_publisher(keys.joint_states, congestion_control=drop)
        self.goal_pub = session.declare_publisher(keys.executor_goal, congestion_control=block)
        self.bare_pub = {v: session.declare_publisher(f"bench/{v}/h0", express=True,
                                                      congestion_control=drop) for v in "abc"}
        self.hj_pub = {v: session.declare_publisher(f"bench/{v}/hj", congestion_control=drop)
                       for v in "bc"}
        self.bare_payload = bytes(raw_size)
        self.hj_payload = bytes(len(self.joint_state(0)))  # the robot's own message size
        # Filled by Zenoh threads, read by the main thread after an event.
        self.event = threading.Event()
        self.mode = ""
        self.armed_js: bytes | None = None  # event mode: the joint state the mapped output releases
        self.t_js = 0
        self.mapped: dict[int, tuple[int, np.ndarray]] = {}  # stamp -> (arrival ns, targets)
        self.cmds: list[tuple[int, int, np.ndarray]] = []  # (arrival ns, stamp, positions)
        self.t_sink = 0
        self.subs = [
            session.declare_subscriber(keys.mapped(ARM), self._on_mapped),
            session.declare_subscriber(keys.cmd_joints(ARM), self._on_cmd),
            *[session.declare_subscriber(f"bench/{v}/h3", self._on_sink) for v in "abc"],
            *[session.declare_subscriber(f"bench/{v}/h2", self._on_bare_mid) for v in "bc"],
            session.declare_subscriber(keys.executor_result, self._on_result),
        ]
        self.refollows = 0
        self.t_drain_result = 0  # clocked mode: the deadman result after the last frame
        self.miss_reasons: dict[str, int] = {}  # event mode
        self.clocked_misses: dict[str, int] = {}
        self._state_stop: threading.Event | None = None
        self._state_thread: threading.Thread | None = None
        self.clock: Callable[[], int] = time.time_ns  # robot time while states stream
        self.state_times: list[tuple[int, int]] = []  # clocked mode: (stamp, put ns) of each state

    def close(self) -> None:
        self.stop_states()
        for entity in [*self.subs, self.raw_pub, self.js_pub, self.goal_pub,
                       *self.hj_pub.values(), *self.bare_pub.values()]:
            with contextlib.suppress(Exception):
                entity.undeclare()

    # ---- callbacks (Zenoh threads): time first, then anything else
    def _on_mapped(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter_ns()
        js = self.armed_js
        if js is not None:
            self.armed_js = None
            self.t_js = time.perf_counter_ns()
            self.js_pub.put(js)
        msg = codec.decode(sample.payload.to_bytes(), MappedJoints)
        if msg.ok:
            self.mapped[msg.header.stamp_ns] = (t, msg.positions.numpy().astype(float))
        self.event.set()

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter_ns()
        msg = codec.decode(sample.payload.to_bytes(), JointCommand)
        q = msg.positions.numpy().astype(float)
        self.q_robot[:7] = q  # a perfect robot: it is where it was last told to be
        self.cmds.append((t, msg.header.stamp_ns, q))
        self.event.set()

    def _on_result(self, sample: zenoh.Sample) -> None:
        msg = codec.decode(sample.payload.to_bytes(), ExecutorResult)
        # As the teach driver does: a follow goal that ended (deadman, lost states) is renewed.
        if self.mode in ("event", "clocked") and msg.goal_id == f"bench-follow-{self.goals}":
            self.refollows += 1
            self.follow()
        elif self.mode == "drain" and not self.t_drain_result:
            self.t_drain_result = time.perf_counter_ns()
        self.event.set()

    def _on_sink(self, sample: zenoh.Sample) -> None:
        self.t_sink = time.perf_counter_ns()
        self.event.set()

    def _on_bare_mid(self, sample: zenoh.Sample) -> None:
        v = PEERS.get(self.mode)
        if v in self.hj_pub:
            self.hj_pub[v].put(self.hj_payload)

    # ---- robot
    def joint_state(self, stamp_ns: int) -> bytes:
        self.js_seq += 1
        return self.joint_state_bytes(self.q_robot.copy(), stamp_ns, self.js_seq)

    @staticmethod
    def joint_state_bytes(q: np.ndarray, stamp_ns: int, seq: int) -> bytes:
        n = len(ROBOT_NAMES)
        return codec.encode(JointState(
            header=Header(stamp_ns=stamp_ns, seq=seq, source="sim_bridge"), names=ROBOT_NAMES,
            position=NDArray.of(q), velocity=NDArray.of(np.zeros(n)),
            effort=NDArray.of(np.zeros(n))))

    def start_states(self) -> None:
        """Joint states at 100 Hz on the wall clock, as the simulator at speed 1."""
        self._state_stop = stop = threading.Event()
        base, mono0 = self.robot_ns + int(STATE_S * 1e9), time.monotonic_ns()
        self.clock = lambda: base + time.monotonic_ns() - mono0

        def loop() -> None:
            due = time.monotonic()
            while not stop.is_set():
                due += STATE_S
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                self.robot_ns = self.clock()
                js = self.joint_state(self.robot_ns)
                self.state_times.append((self.robot_ns, time.perf_counter_ns()))
                self.js_pub.put(js)

        self._state_thread = threading.Thread(target=loop, name="joint states", daemon=True)
        self._state_thread.start()

    def stop_states(self) -> None:
        if self._state_stop is not None and self._state_thread is not None:
            self._state_stop.set()
            self._state_thread.join(2)
        self._state_stop = self._state_thread = None

    def follow(self) -> None:
        self.goals += 1
        self.goal_pub.put(codec.encode(ExecutorGoal(
            header=Header(stamp_ns=time.time_ns(), seq=self.goals, source="bench"),
            goal_id=f"bench-follow-{self.goals}", action="follow", arm=ARM, timeout_s=30.0)))

    # ---- pacing
    def _paced(self, n: int) -> Iterator[int]:
        due = time.monotonic()
        for i in range(n):
            due += FRAME_S + self.rng.uniform(-JITTER_S, JITTER_S)
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                due = time.monotonic()  # late (a slow sample): restart the schedule
            yield i

    def _wait(self, done: Callable[[], Any], timeout: float) -> Any:
        """Wait on the callbacks' event until ``done()`` gives something, or None."""
        t_end = time.monotonic() + timeout
        while True:
            result = done()
            if result is not None:
                return result
            remaining = t_end - time.monotonic()
            if remaining <= 0:
                return None
            self.event.wait(remaining)
            self.event.clear()

    # ---- measurements (lists of ms; misses counted)
    def bare(self, variant: str, n: int) -> tuple[list[float], int]:
        """One of the ``PEERS``, one ping in flight."""
        self.mode = variant
        pub = self.bare_pub[PEERS[variant]]
        out, lost = [], 0
        for _ in self._paced(n):
            self.t_sink = 0
            self.event.clear()
            t0 = time.perf_counter_ns()
            pub.put(self.bare_payload)
            if self._wait(lambda: self.t_sink or None, 1.0) is None:
                lost += 1
                continue
            out.append((self.t_sink - t0) * 1e-6)
        self.mode = ""
        return out, lost

    def event_mode(self, n: int) -> tuple[dict[str, list[float]], int]:
        """Pipeline, the robot's tick released by the mapped output (see module doc)."""
        self.mode = "event"
        self.follow()
        time.sleep(0.1)
        res: dict[str, list[float]] = {"e2e": [], "to_mapped": [], "state_to_cmd": []}
        missed = 0
        prev: np.ndarray | None = None  # the last targets commanded
        for i in self._paced(n + WARMUP):
            self.robot_ns += int(FRAME_S * 1e9)  # one frame of robot time: the tick is due
            stamp = self.robot_ns
            frame = self.motion.frame(stamp)
            self.mapped.clear()
            self.cmds.clear()
            self.event.clear()
            self.armed_js = self.joint_state(stamp)
            t0 = time.perf_counter_ns()
            self.raw_pub.put(frame)

            def match(stamp: int = stamp) -> tuple[int, int] | None:
                m = self.mapped.get(stamp)
                if m is None:
                    return None
                for t, s, q in list(self.cmds):
                    # The executor stamps with robot time through a float: ns are rounded.
                    if abs(s - stamp) < 1000 and np.allclose(q, m[1], rtol=0, atol=1e-9):
                        return m[0], t
                return None

            got = self._wait(match, 0.25)
            self.armed_js = None
            if i < WARMUP:
                if got is not None:
                    prev = self.mapped[stamp][1]
                continue
            if got is None:
                missed += 1
                tick = [q for _, s, q in list(self.cmds) if abs(s - stamp) < 1000]
                why = ("no mapped targets" if stamp not in self.mapped else "no command" if not tick
                       else "state overtook the targets (previous ones sent)"
                       if prev is not None and np.allclose(tick[0], prev, rtol=0, atol=1e-9)
                       else "tick carried other targets")
                self.miss_reasons[why] = self.miss_reasons.get(why, 0) + 1
                continue
            t_m, t_c = got
            prev = self.mapped[stamp][1]
            res["e2e"].append((t_c - t0) * 1e-6)
            res["to_mapped"].append((t_m - t0) * 1e-6)
            res["state_to_cmd"].append((t_c - self.t_js) * 1e-6)
        self.mode = ""
        return res, missed

    def clocked_mode(self, n: int) -> tuple[dict[str, list[float]], int]:
        """Pipeline with 100 Hz joint states on the wall clock (as deployed). Frames stream at
        30 Hz without waiting (several may be in flight, as from a Kinect) and are matched
        afterwards; a frame whose targets were replaced before a tick used them is a miss."""
        self.mode = "clocked"
        self.mapped.clear()
        self.cmds.clear()
        self.state_times.clear()
        self.start_states()
        time.sleep(0.05)
        self.follow()
        time.sleep(0.1)
        sent: list[tuple[int, int]] = []  # (stamp, publish ns)
        try:
            for i in self._paced(n + WARMUP):
                stamp = self.clock()
                frame = self.motion.frame(stamp)
                t0 = time.perf_counter_ns()
                self.raw_pub.put(frame)
                if i >= WARMUP:
                    sent.append((stamp, t0))
            self.t_drain_result = 0
            self.mode = "drain"  # the deadman that follows the last frame is not renewed
            self._wait(lambda: self.t_drain_result or None, 2.0)  # the last frames' commands, the hold
        finally:
            self.stop_states()
            self.mode = ""
        res: dict[str, list[float]] = {"e2e": [], "to_mapped": [], "ticks_waited": [],
                                       "on_arrival": [], "with_state": [], "settle_ms": [],
                                       "deadman_ms": []}
        cmds = list(self.cmds)
        # The executor stamps a command with the joint state it went out on (robot time).
        state_stamp = np.array([st for st, _ in self.state_times], dtype=np.int64)
        state_put = np.array([t for _, t in self.state_times], dtype=np.int64)
        if not cmds:
            return res, len(sent)
        t_cmd = np.array([c[0] for c in cmds])
        q_cmd = np.stack([c[2] for c in cmds])
        self._hold_figures(res, t_cmd, q_cmd)
        missed = 0
        window = int(MATCH_WINDOW_S * 1e9)
        for stamp, t0 in sent:
            m = self.mapped.get(stamp)
            if m is None:
                missed += 1
                self.clocked_misses["not mapped (dropped or coalesced upstream)"] = \
                    self.clocked_misses.get("not mapped (dropped or coalesced upstream)", 0) + 1
                continue
            hits = np.flatnonzero((t_cmd > t0) & (t_cmd < t0 + window)
                                  & np.all(np.abs(q_cmd - m[1]) <= 1e-9, axis=1))
            if not len(hits):
                missed += 1
                why = "never commanded (superseded or rate-limited)"
                self.clocked_misses[why] = self.clocked_misses.get(why, 0) + 1
                continue
            t_c = t_cmd[hits[0]]
            s_c = cmds[hits[0]][1]
            res["e2e"].append((t_c - t0) * 1e-6)
            res["to_mapped"].append((m[0] - t0) * 1e-6)
            # Commands between the targets' arrival here and theirs (0: the next tick).
            res["ticks_waited"].append(float(np.sum((t_cmd > m[0]) & (t_cmd < t_c))))
            # Sent as the targets arrived (the three hops alone): stamped with a state put
            # before they reached this process (as they reached the executor). Otherwise it
            # waited for, and went out with, a later state.
            k = int(np.argmin(np.abs(state_stamp - s_c))) if len(state_stamp) else -1
            on_arrival = k >= 0 and abs(int(state_stamp[k]) - s_c) < 1000 and state_put[k] < m[0]
            res["on_arrival" if on_arrival else "with_state"].append((t_c - t0) * 1e-6)
        return res, missed

    def _hold_figures(self, res: dict[str, list[float]], t_cmd: np.ndarray,
                      q_cmd: np.ndarray) -> None:
        """After the last target arrived here: when the commands stopped changing (settle)
        and when the deadman result came (the executor holds once targets are stale)."""
        if not self.mapped:
            return
        t_last = max(t for t, _ in self.mapped.values())
        changed = np.flatnonzero(np.any(np.abs(np.diff(q_cmd, axis=0)) > 1e-9, axis=1)) + 1
        late = t_cmd[changed][t_cmd[changed] > t_last]
        res["settle_ms"] = [((late[-1] if late.size else t_last) - t_last) * 1e-6]
        if self.t_drain_result:
            res["deadman_ms"] = [(self.t_drain_result - t_last) * 1e-6]


# --------------------------------------------------------------------------- conditions


@contextlib.contextmanager
def condition(loaded: bool) -> Iterator[None]:
    """Idle, or one core kept busy by a spinning process (bus_latency's spinner)."""
    if not loaded:
        yield
        return
    ctx = mp.get_context("spawn")  # no fork of a process running Zenoh threads
    stop = ctx.Event()
    spinner = ctx.Process(target=bus_latency._spin, args=(stop,), daemon=True)
    spinner.start()
    time.sleep(0.5)  # the spawned interpreter is importing until then
    try:
        yield
    finally:
        stop.set()
        spinner.join(2)
        if spinner.is_alive():
            spinner.terminate()
            spinner.join(2)


def stats(values: list[float]) -> dict[str, float]:
    if not values:
        return {"n": 0, "p50_ms": math.nan, "p99_ms": math.nan, "mean_ms": math.nan,
                "min_ms": math.nan, "max_ms": math.nan}
    return {"n": len(values), "p50_ms": float(np.percentile(values, 50)),
            "p99_ms": float(np.percentile(values, 99)), "mean_ms": float(np.mean(values)),
            "min_ms": float(np.min(values)), "max_ms": float(np.max(values))}


def smoother_us() -> dict[str, float]:
    """bench/smoother_cost.py's rows (its own table silenced; its JSON as usual)."""
    path = REPO / "bench" / "results" / "teach_latency_smoother.json"
    with contextlib.redirect_stdout(io.StringIO()):
        smoother_cost.main(["--frames", "2000", "--repeats", "5", "--json", str(path)])
    rows = json.loads(path.read_text())["rows"]
    return {r["case"]: r["median_us"] for r in rows} | {
        f"{r['case']} min": r["min_us"] for r in rows}


def stage_cpu_us(motion: Motion, frames: int = 300, repeats: int = 5) -> dict[str, float]:
    """Median CPU us per frame of each node's own work on the critical path (decode, compute,
    encode; this process, no bus, no asyncio)."""
    from services.executor.safety import SafetyState, make_safe_command
    from services.executor.settings import ActionSettings
    from services.mapper.skeleton_map import MapperConfig, map_frame
    from services.smoother.holt import HoltFilter

    raw = [motion.frame(10**9 + k * 33_333_333) for k in range(frames)]
    decoded = [codec.decode(b, SkeletonFrame) for b in raw]
    mapping = MapperConfig()
    qs = [motion.q_arm(k) for k in range(frames)]
    names = list(arm_joint_names(ARM))
    mapped = [codec.encode(MappedJoints(arm=ARM, names=names, positions=NDArray.of(q)))
              for q in qs]
    limits = ActionSettings().safety_limits()
    state = SafetyState(measured=qs[0], last_sent=qs[0], last_sent_stamp=0.0)
    js = Rig.joint_state_bytes(np.zeros(len(ROBOT_NAMES)), 1, 1)

    def smoother() -> None:
        for b in raw:
            codec.encode(codec.decode(b, SkeletonFrame))

    def mapper() -> None:
        for b, q in zip(raw, qs, strict=True):
            f = codec.decode(b, SkeletonFrame)
            map_frame(f.positions.numpy(), f.states.numpy(), mapping)
            codec.encode(MappedJoints(arm=ARM, names=names, positions=NDArray.of(q),
                                      hand_position=[0.1, 0.2, 1.9]))

    def executor() -> None:
        for k, b in enumerate(mapped):
            codec.decode(js, JointState)
            q = codec.decode(b, MappedJoints).positions.numpy()
            now = 0.02 * (k + 1)
            cmd = make_safe_command(q, state.with_measured(qs[k]).with_target_stamp(now), now,
                                    limits)
            codec.encode(JointCommand(header=Header(stamp_ns=int(now * 1e9)), arm=ARM,
                                      names=names, positions=NDArray.of(np.asarray(cmd.positions_sent))))

    def holt() -> None:
        f = HoltFilter()
        for k, d in enumerate(decoded):
            f.update(k / 30.0, d.positions.numpy(), d.states.numpy())

    cases: dict[str, Callable[[], None]] = {
        "Holt update": holt,
        "smoother decode+encode": smoother,
        "mapper": mapper,
        "executor": executor,
        "map_frame alone": lambda: [map_frame(f.positions.numpy(), f.states.numpy(), mapping)
                                    for f in decoded],
    }
    out = {}
    for name, fn in cases.items():
        fn()  # warm up
        samples = []
        for _ in range(repeats):
            # CPU time of this thread, not wall time: on a shared machine the wall clock also
            # counts the time other processes had the core.
            t0 = time.thread_time_ns()
            fn()
            samples.append((time.thread_time_ns() - t0) / frames * 1e-3)
        out[name] = float(np.median(samples))
    return out


def measure_latency(n: int, log_dir: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    port = free_port()
    bus = BusConfig(port=port)
    session = open_session(bus)  # holds the anchor: the nodes and relays connect to it
    keys = Keys(bus.robot)
    motion = Motion()
    sample_q = motion.q_arm(1)
    raw = motion.frame(time.time_ns())
    sizes = {
        "raw": len(raw),
        "mapped": len(codec.encode(MappedJoints(
            header=Header(stamp_ns=time.time_ns(), frame_id="kinect", seq=1, source="mapper"),
            arm=ARM, names=list(arm_joint_names(ARM)), positions=NDArray.of(sample_q),
            hand_position=[0.1, 0.2, 1.9]))),
        "cmd": len(codec.encode(JointCommand(
            header=Header(stamp_ns=time.time_ns(), seq=1, source="executor"), arm=ARM,
            names=list(arm_joint_names(ARM)), positions=NDArray.of(sample_q)))),
    }
    rig = Rig(session, keys, motion, sizes["raw"])
    sizes["state"] = len(rig.hj_payload)
    # Relay outputs: the smoothed frame, the mapped targets, the command.
    relays = start_relays(port, [sizes["raw"], sizes["mapped"], sizes["cmd"]], log_dir)
    nodes = start_nodes([ChildSpec("smoother"), ChildSpec("mapper", ["--arms", ARM]),
                         ChildSpec("executor", ["--arm", ARM])], port, log_dir)
    rows: list[dict[str, Any]] = []
    try:
        wait_alive(session, keys, ["smoother", "mapper", "executor"], 60.0)
        for variant in PEERS:  # routes through all the relays are up
            for _ in range(100):
                if rig.bare(variant, 1)[0]:
                    break
            else:
                raise RuntimeError(f"the {variant} relay chain does not answer")
        rig.event_mode(10)  # routes and the executor's subscriptions settle
        for loaded in (False, True):
            with condition(loaded):
                refollows = rig.refollows
                rig.miss_reasons, rig.clocked_misses = {}, {}
                acc: dict[str, list[float]] = {}
                missed: dict[str, int] = {}
                # Halves, interleaved: drifting load (other jobs on the machine) hits all alike.
                for _ in range(2):
                    for name, run in (("bare", lambda: rig.bare("bare", n // 2)),
                                      ("bare5", lambda: rig.bare("bare5", n // 2)),
                                      ("bare5_loop", lambda: rig.bare("bare5_loop", n // 2)),
                                      ("event", lambda: rig.event_mode(n // 2)),
                                      ("clocked", lambda: rig.clocked_mode(n // 2))):
                        got, miss = run()
                        series = {name: got} if isinstance(got, list) else {
                            f"{name}.{k}": v for k, v in got.items()}
                        for k, v in series.items():
                            acc.setdefault(k, []).extend(v)
                        missed[name] = missed.get(name, 0) + miss
                cost = smoother_us()
                cpu = stage_cpu_us(motion)
            rows.append(summarise("loaded" if loaded else "idle", acc, missed, cost))
            rows[-1]["stage_cpu_us"] = cpu
            rows[-1]["follow_renewed"] = rig.refollows - refollows
            rows[-1]["event_miss_reasons"] = dict(rig.miss_reasons)
            rows[-1]["clocked_miss_reasons"] = dict(rig.clocked_misses)
            print(f"  {rows[-1]['condition']}: done (load average {os.getloadavg()[0]:.1f})",
                  flush=True)
    finally:
        stop_nodes(nodes)
        stop_relays(relays)
        rig.close()
        session.close()
    return rows, {"sizes_bytes": sizes}


def summarise(cond: str, acc: dict[str, list[float]], missed: dict[str, int],
              cost: dict[str, float]) -> dict[str, Any]:
    row: dict[str, Any] = {"condition": cond, "loadavg_1min": os.getloadavg()[0],
                           "missed": missed, "smoother_us": cost}
    for k, v in acc.items():
        if k == "clocked.ticks_waited":
            row["clocked_first_command_share"] = float(np.mean(np.asarray(v) == 0)) if v else math.nan
            continue
        row[k] = stats(v)
    bare, ev, cl = row["bare"], row["event.e2e"], row["clocked.e2e"]
    row["ratio_event_p50_vs_bare"] = ev["p50_ms"] / bare["p50_ms"]
    row["ratio_event_p50_vs_bare5"] = ev["p50_ms"] / row["bare5"]["p50_ms"]
    row["ratio_clocked_p50_vs_bare"] = cl["p50_ms"] / bare["p50_ms"]
    row["ratio_clocked_on_arrival_p50_vs_bare"] = row["clocked.on_arrival"]["p50_ms"] / bare["p50_ms"]
    n_cl = row["clocked.on_arrival"]["n"] + row["clocked.with_state"]["n"]
    row["clocked_on_arrival_share"] = row["clocked.on_arrival"]["n"] / n_cl if n_cl else math.nan
    row["ratio_event_p50_vs_bare5_loop"] = ev["p50_ms"] / row["bare5_loop"]["p50_ms"]
    row["smoother_update_us"] = cost.get(SMOOTHER_CASE, math.nan)
    row["smoother_update_min_us"] = cost.get(f"{SMOOTHER_CASE} min", math.nan)
    return row


# --------------------------------------------------------------------------- tracking


class FollowDriver(Node):
    """Keeps the executor in follow mode: a new follow goal whenever the last one ended (as
    the teach session's driver does)."""

    kind = "bench_follow"
    inputs = ("executor_result",)
    outputs = ("executor_goal",)

    async def setup(self) -> None:
        self.goals = 0
        self.ended: list[str] = []  # causes of follow goals that ended
        self.goal_out = self.publisher(self.keys.executor_goal)
        self.subscribe(self.keys.executor_result, self.on_result)

    def follow(self) -> None:
        self.goals += 1
        self.goal_out.put(ExecutorGoal(goal_id=f"bench-teach-{self.goals}", action="follow",
                                       arm=ARM, timeout_s=60.0))

    def on_result(self, key: str, msg: ExecutorResult) -> None:
        if msg.action == "follow" and msg.goal_id == f"bench-teach-{self.goals}":
            self.ended.append(msg.cause or "ok")
            self.follow()

    async def main(self) -> None:
        await asyncio.sleep(0.5)  # routes to the executor settle
        self.follow()
        await asyncio.Event().wait()


async def _teach(port: int, demos: int, seed: int) -> tuple[Any, list[str], int]:
    from sim_bridge.teacher_node import TeacherNode, TeacherNodeConfig

    bus = BusConfig(port=port)
    lines: list[str] = []
    teacher = TeacherNode(TeacherNodeConfig(seed=seed, demos=demos, arm=ARM), bus)
    driver = FollowDriver(bus=bus)
    tasks = [asyncio.create_task(driver.run(install_signals=False))]
    await asyncio.sleep(1.0)  # the driver's first follow goal goes out after 0.5 s
    tasks.append(asyncio.create_task(teacher.run(install_signals=False)))
    renewed = 0
    try:
        t_end = time.monotonic() + 120.0 + 4.0 * demos * 12.0
        while time.monotonic() < t_end:
            await asyncio.sleep(0.2)
            if any(t.done() for t in tasks):
                lines.append("a node stopped early")
                break
            te = teacher.teacher
            # end_time needs every plan: ask only once the node has made them all (asking
            # earlier would plan the rest here, on the loop the teacher shares).
            if (teacher.t0_ns is not None and te.planned == te.demos
                    and te.next_time > te.end_time + 0.5):
                break
        else:
            lines.append("timeout: the teacher did not finish")
        # Counted before the teacher stops: its silence then ends the last goal (deadman).
        renewed = len(driver.ended)
        lines += [f"follow goal ended: {c}" for c in driver.ended]
    finally:
        teacher.stop()
        driver.stop()
        await asyncio.gather(*tasks, return_exceptions=True)
    return teacher, lines, renewed


def measure_tracking(demos: int, seed: int, log_dir: Path) -> dict[str, Any]:
    """The followed hand against the teacher's intended path, real simulator in real time."""
    port = free_port()
    bus = BusConfig(port=port)
    session = open_session(bus)
    keys = Keys(bus.robot)
    sim_args = ["--scene", "teach", "--seed", str(seed), "--head-rate-hz", "0",
                "--wrist-rate-hz", "0", "--rtf-log-period-s", "0", "--publish-truth", "false"]
    nodes = start_nodes([ChildSpec("sim_bridge", sim_args), ChildSpec("smoother"),
                         ChildSpec("mapper", ["--arms", ARM]),
                         ChildSpec("executor", ["--arm", ARM])], port, log_dir)
    try:
        wait_alive(session, keys, ["sim_bridge", "smoother", "mapper", "executor"], 90.0)
        teacher, lines, renewed = asyncio.run(_teach(port, demos, seed))
    finally:
        stop_nodes(nodes)
        session.close()
    te = teacher.teacher
    out: dict[str, Any] = {"demos": demos, "seed": seed, "notes": lines,
                           "follow_goals": renewed + 1}
    if not te.feedback_log:
        return out | {"samples": 0}
    t, err = te.feedback_log.arrays()
    during = np.array([te.active(float(x))[0] >= 0 for x in t])
    e = err[during]
    if not e.size:
        return out | {"samples": 0}
    return out | {"samples": int(e.size), "rms_mm": float(np.sqrt(np.mean(e**2)) * 1e3),
                  "p95_mm": float(np.percentile(e, 95) * 1e3), "max_mm": float(e.max() * 1e3),
                  "lag_estimate_s": float(te.lag_estimate), "lead_s": float(te.lead)}


# --------------------------------------------------------------------------- report


def verdict(ok: bool) -> str:
    return "ok" if ok else "MISSED"


def hold_ok(r: dict[str, Any]) -> bool:
    """The executor's hold after the last target, within its targets (every sample)."""
    settle, deadman = r["clocked.settle_ms"], r["clocked.deadman_ms"]
    return (settle["n"] > 0 and deadman["n"] > 0 and settle["max_ms"] < TARGET_SETTLE_MS
            and deadman["min_ms"] >= DEADMAN_MS
            and deadman["max_ms"] < DEADMAN_MS + TARGET_DEADMAN_OVER_MS)


def hold_line(r: dict[str, Any]) -> str:
    settle, deadman = r["clocked.settle_ms"], r["clocked.deadman_ms"]
    over = deadman["p50_ms"] - DEADMAN_MS
    return (f"after the last target: commands settled within max {settle['max_ms']:.0f} ms "
            f"(target < {TARGET_SETTLE_MS:g}); deadman hold declared {deadman['min_ms']:.0f}-"
            f"{deadman['max_ms']:.0f} ms after it (target {DEADMAN_MS:g} to "
            f"{DEADMAN_MS + TARGET_DEADMAN_OVER_MS:g}; p50 {over:.1f} ms past the deadman, "
            f"x{over / r['bare']['p50_ms']:.1f} of bare) over {deadman['n']} goals: "
            f"{verdict(hold_ok(r))}")


def report(rows: list[dict[str, Any]], tracking: dict[str, Any] | None) -> None:
    hdr = f"{'figure':<44} {'p50 ms':>8} {'p99 ms':>8} {'n':>5}  target"
    for r in rows:
        print(f"\n[{r['condition']}] load average {r['loadavg_1min']:.1f}; misses {r['missed']}; "
              f"follow goals renewed {r['follow_renewed']}")
        print(f"  event misses: {r['event_miss_reasons'] or 'none'}; clocked misses: "
              f"{r['clocked_miss_reasons'] or 'none'}")
        print(hdr)
        print("-" * len(hdr))
        bare = r["bare"]["p50_ms"]
        lines = [
            ("bare: 3 relays, 4 transfers", "bare", ""),
            ("bare5: 3 relays, event topology (5)", "bare5", ""),
            ("bare5_loop: same, relays hand off to asyncio", "bare5_loop", ""),
            ("pipeline event: raw -> command", "event.e2e",
             f"p50 <= {TARGET_RATIO:g}x bare ({TARGET_RATIO * bare:.3f}): "
             f"{verdict(r['event.e2e']['p50_ms'] <= TARGET_RATIO * bare)} "
             f"(x{r['ratio_event_p50_vs_bare']:.2f}; x{r['ratio_event_p50_vs_bare5']:.2f} of bare5, "
             f"x{r['ratio_event_p50_vs_bare5_loop']:.2f} of bare5_loop); "
             f"p99 <= {TARGET_P99_MS:g}: {verdict(r['event.e2e']['p99_ms'] <= TARGET_P99_MS)}"),
            ("  leg: raw -> mapped (smoother, mapper)", "event.to_mapped", ""),
            ("  leg: joint state -> command (executor)", "event.state_to_cmd", ""),
            ("pipeline clocked (states at 100 Hz): raw -> command", "clocked.e2e",
             f"p50 x{r['ratio_clocked_p50_vs_bare']:.1f} of bare; p99 <= {TARGET_P99_MS:g}: "
             f"{verdict(r['clocked.e2e']['p99_ms'] <= TARGET_P99_MS)}"),
            ("  leg: raw -> mapped", "clocked.to_mapped", ""),
            ("  sent as the targets arrived (3 hops)", "clocked.on_arrival",
             f"{r['clocked_on_arrival_share'] * 100:.0f}% of commands; p50 "
             f"x{r['ratio_clocked_on_arrival_p50_vs_bare']:.2f} of bare"),
            ("  sent with a joint state", "clocked.with_state", ""),
        ]
        for label, key, target in lines:
            s = r[key]
            print(f"{label:<44} {s['p50_ms']:8.3f} {s['p99_ms']:8.3f} {s['n']:5d}  {target}")
        print(hold_line(r))
        share = r.get("clocked_first_command_share", math.nan)
        print(f"clocked: the first tick after the targets arrived carried them in "
              f"{share * 100:.0f}% of samples (else rate-limited or reordered)")
        cpu = r["stage_cpu_us"]
        total = sum(v for k, v in cpu.items() if k != "map_frame alone")
        print(f"nodes' CPU per frame (thread CPU time, no bus): {total:.0f} us = "
              + " + ".join(f"{k} {v:.0f}" for k, v in cpu.items() if k != "map_frame alone")
              + f" (of which map_frame {cpu['map_frame alone']:.0f})")
        us, us_min = r["smoother_update_us"], r["smoother_update_min_us"]
        # The CPU row also takes the decoded message's two NDArray -> numpy views and runs
        # on frames fresh from the decoder (smoother_cost.py reuses warm arrays).
        print(f"smoother cost: Holt update {cpu['Holt update']:.2f} us CPU/frame (with the "
              f"message's numpy views); "
              f"bench/smoother_cost.py ({SMOOTHER_CASE}, wall time) median {us:.2f}, min "
              f"{us_min:.2f} us; target <= {TARGET_SMOOTHER_US:g} us: "
              f"{verdict(cpu['Holt update'] <= TARGET_SMOOTHER_US)} (CPU), "
              f"{verdict(us <= TARGET_SMOOTHER_US)} (wall median)")
    if tracking is None:
        return
    print(f"\n[tracking] simulator scene teach, {tracking['demos']} demonstrations, seed "
          f"{tracking['seed']}, follow goals {tracking['follow_goals']}")
    if not tracking.get("samples"):
        print("no endpoint samples during demonstrations:", tracking.get("notes"))
        return
    print(f"robot hand vs the teacher's intended path: RMS {tracking['rms_mm']:.1f} mm, p95 "
          f"{tracking['p95_mm']:.1f} mm, max {tracking['max_mm']:.1f} mm over "
          f"{tracking['samples']} endpoint samples; lag estimate {tracking['lag_estimate_s']:.2f} "
          f"s, lead {tracking['lead_s']:.2f} s (e2e test bounds: RMS < "
          f"{TRACKING_RMS_REF_M * 1e3:.0f}, p95 < {TRACKING_P95_REF_M * 1e3:.0f} mm: "
          f"{verdict(tracking['rms_mm'] < TRACKING_RMS_REF_M * 1e3 and tracking['p95_mm'] < TRACKING_P95_REF_M * 1e3)})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=400, help="samples per figure and condition")
    ap.add_argument("--demos", type=int, default=2, help="demonstrations in the tracking run (0: skip)")
    ap.add_argument("--seed", type=int, default=1, help="teacher seed of the tracking run")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "teach_latency.json"))
    ap.add_argument("--relay", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--relay-size", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--relay-variants", default="ab", help=argparse.SUPPRESS)
    ap.add_argument("--relay-handoff", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.relay:
        return relay_main(args.relay, args.port, args.relay_size, args.relay_variants,
                          args.relay_handoff)
    os.environ.setdefault("MUJOCO_GL", "egl")
    out = Path(args.out)
    log_dir = out.parent / "teach_latency_logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    print(f"teach latency: {args.n} samples per figure and condition, logs in {log_dir}", flush=True)
    rows, info = measure_latency(args.n, log_dir)
    tracking = None
    if args.demos > 0:
        print("  tracking run (simulator in real time)...", flush=True)
        tracking = measure_tracking(args.demos, args.seed, log_dir)
    report(rows, tracking)
    out.write_text(json.dumps({
        "rows": rows, "tracking": tracking, "n": args.n, "cpu_count": os.cpu_count(),
        "loadavg_start": load0, "loadavg_end": os.getloadavg(), **info,
        "targets": {"event_p50_ratio_vs_bare": TARGET_RATIO, "p99_ms": TARGET_P99_MS,
                    "smoother_us": TARGET_SMOOTHER_US, "settle_ms": TARGET_SETTLE_MS,
                    "deadman_ms": [DEADMAN_MS, DEADMAN_MS + TARGET_DEADMAN_OVER_MS]},
        "hold_pass": {r["condition"]: hold_ok(r) for r in rows},
        "notes": "times in ms; bare = source->3 relays->sink (4 transfers); bare5 = the event "
                 "topology; bare5_loop = bare5 with relays handing off to asyncio; event = joint state released by the mapped output; clocked = "
                 "100 Hz joint states, executor ticks at 50 Hz"}, indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
