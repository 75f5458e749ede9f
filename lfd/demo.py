"""`lfd demo`: the whole mission on one machine, no configuration.

Teach N demonstrations (synthetic teacher, scene_teach), learn the skill (GMM/GMR), then
reproduce it on the assembly table (scene_assembly): pick A, carry it along the learned
trajectory, align above B, press it on under a force guard. Every node runs as its own
process on Zenoh in peer mode on loopback; this command only starts them, sends task
commands, watches `task/status` and writes the results.

Teaching and reproduction use two scenes: the teacher's side of the table (person,
their own blocks) and the robot's assembly table. The simulator bridge is restarted
between the two; every other node keeps running, so what was learned crosses over
through the bus and the learner's store, as it would between two sessions.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import shutil
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from lfd.sessions import check_session, session_file
from lfd.teach import TEACHER_CHOICES
from protocol import messages as m
from services.runtime import (
    DEFAULT_PORT,
    BusConfig,
    Node,
    anchor_is_up,
    free_port,
    open_session,
    run_node,
)
from services.runtime.registry import node_names
from services.runtime.supervisor import (
    ChildProcess,
    ChildSpec,
    exit_on_sigterm,
    run_command,
    stop_all,
)
from sim_bridge.teacher_node import TEACH_LAYOUTS

# The transport result's figures a summary keeps (services/executor/place.py transport()).
TRANSPORT_FIGURES = ("min_clearance_mm", "path_length_mm", "move_s", "out_of_range",
                     "baseline_would_touch", "learned_refused", "min_jerk_refused",
                     "obstacle_clearance_mm", "demo_clearance_mm", "learned_obstacle_clearance_mm",
                     "raised_mm", "raise_capped", "clearance_raise_failed")
SPARE_DEMOS = 2  # demonstrations the teacher gives beyond those asked for
TEACH_VIDEO = "teaching.mp4"  # --teach-video: the teaching phase, person and robot
DEMO_SESSION = session_file("demo")  # what lfd demo and lfd eval run beyond the nodes' defaults
# --scene: the reproduction scene -> the teaching scene, and the objects perception looks for
# in both (the obstacle scenes' wall is green; the executor's world model takes "obstacle").
SCENES = {
    "assembly": ("teach", ["block_a:red", "block_b:blue"]),
    "obstacle": ("obstacle_teach", ["block_a:red", "block_b:blue", "obstacle:green"]),
}

SKILLS = ("joint", "tp")  # --skill: the learner's and the executor's skill_kind
TRANSPORTS = ("learned", "min_jerk")  # --transport: the executor's transport


@dataclass
class DemoOptions:
    out: Path
    demos: int = 3
    seed: int = 1
    fast: bool = False
    port: int = DEFAULT_PORT
    timeout_s: float = 600.0
    video: bool = True
    teacher: str = "human"  # the teacher node's model: human or robot_inverse (a test tool)
    teach_video: bool = False  # also film the teaching (teaching.mp4 beside reproduction.mp4)
    scene: str = "assembly"  # the reproduction scene (SCENES): assembly, or obstacle (a wall between A and B)
    skill: str = "joint"  # the learned skill transport runs: joint (thesis) or tp (task-parameterised)
    transport: str = "learned"  # learned, or min_jerk (the baseline: the skill not used)
    teach_layouts: str = ""  # the human teacher's layouts: varied (a new one per demonstration, showing the skill's range) or fixed; "": varied for the human teacher, fixed for robot_inverse (it plans the robot's own A and B)
    nodes_log: Path = field(init=False)

    def __post_init__(self) -> None:
        if self.scene not in SCENES:
            raise ValueError(f"scene must be one of {', '.join(SCENES)}, got {self.scene!r}")
        if self.skill not in SKILLS:
            raise ValueError(f"skill must be one of {', '.join(SKILLS)}, got {self.skill!r}")
        if self.transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {', '.join(TRANSPORTS)}, "
                             f"got {self.transport!r}")
        if not self.teach_layouts:
            self.teach_layouts = "varied" if self.teacher == "human" else "fixed"
        if self.teach_layouts not in TEACH_LAYOUTS:
            raise ValueError(f"teach_layouts must be one of {', '.join(TEACH_LAYOUTS)}, "
                             f"got {self.teach_layouts!r}")
        self.nodes_log = self.out / "logs"

    @property
    def teach_scene(self) -> str:
        return SCENES[self.scene][0]


def _yaw(q: list[float]) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def pre_insert_error(truth: m.SimTruth) -> dict[str, float]:
    """Where A was over B when the press began (ground truth): the x-y offset in B's frame
    (mm, x along B's long side) and the yaw difference (deg; a brick looks the same turned
    half a turn). What the alignment left for the guarded insert to cope with."""
    poses = {o.name: o for o in truth.objects}
    a, b = poses.get("block_a"), poses.get("block_b")
    if a is None or b is None:
        return {}
    yb = _yaw(b.orientation)
    d = np.asarray(a.position[:2]) - np.asarray(b.position[:2])
    c, si = math.cos(yb), math.sin(yb)
    dyaw = math.remainder(_yaw(a.orientation) - yb, math.pi)
    return {"x_mm": round(1e3 * (c * d[0] + si * d[1]), 2),
            "y_mm": round(1e3 * (-si * d[0] + c * d[1]), 2),
            "yaw_deg": round(math.degrees(dyaw), 2)}


class Watcher(Node):
    """The demo's own node: listens for what the demo reports (status, forces, truth,
    detections, health, liveliness) and sends the operator's task commands. It runs on its
    own asyncio loop in a thread, so the demo's driver stays plain sequential code."""

    kind = "lfd_demo"
    inputs = ("task_status", "truth", "endpoint", "objects", "health", "alive", "executor_result")
    outputs = ("task_cmd",)

    def __init__(self, bus: BusConfig) -> None:
        super().__init__(bus=bus)
        self.status: queue.Queue[m.TaskStatus] = queue.Queue()
        self.lock = threading.Lock()
        self.last_truth: m.SimTruth | None = None
        self.pre_insert_truth: m.SimTruth | None = None  # as the press began (diagnostics)
        self.force_log: list[tuple[float, str, float]] = []  # (t, state, |force z|)
        self.state = ""
        self.alive: set[str] = set()
        self.last_objects: tuple[float, set[str]] = (0.0, set())
        self.health_of: dict[str, m.Health] = {}
        self.transport: m.ExecutorResult | None = None  # the latest transport's result (its path)
        self._thread = threading.Thread(target=self._serve, name="lfd-demo watcher", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 30.0
        while self._state != "running":
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the demo's watcher node did not start on the bus")
            time.sleep(0.01)

    def _serve(self) -> None:
        run_node(self.run(install_signals=False))

    async def setup(self) -> None:
        k = self.keys
        self.cmd_pub = self.publisher(k.task_cmd)
        # FIFO for status and forces: every transition and every force sample counts.
        self.subscribe(k.task_status, self._status, delivery="fifo")
        self.subscribe(k.endpoint("right"), self._force, delivery="fifo")
        self.subscribe(k.truth, self._truth)
        self.subscribe(k.objects, self._objects)
        self.subscribe(k.pattern("health"), self._health, delivery="fifo")
        # FIFO: the transport's result is followed within milliseconds by align's.
        self.subscribe(k.executor_result, self._result, delivery="fifo")
        self._declared.append(self.session.liveliness().declare_subscriber(
            k.pattern("alive"), self._live, history=True))

    def _status(self, key: str, msg: m.TaskStatus) -> None:
        if msg.detail.get("repeat") or msg.trigger == "startup":
            return  # the once-a-second repeat for late joiners, not a transition
        self.status.put(msg)
        self.state = msg.state
        if msg.state == "reproduce/insert/descend":
            with self.lock:
                self.pre_insert_truth = self.last_truth

    def _objects(self, key: str, msg: m.ObjectDetections) -> None:
        with self.lock:
            self.last_objects = (time.monotonic(), {o.label for o in msg.objects})

    def _result(self, key: str, msg: m.ExecutorResult) -> None:
        if msg.action == "transport":
            with self.lock:
                self.transport = msg

    def _health(self, key: str, msg: m.Health) -> None:
        with self.lock:
            self.health_of[msg.node] = msg

    def received(self, node: str, key: str) -> int:
        with self.lock:
            h = self.health_of.get(node)
        return h.msgs_in.get(key, 0) if h else 0

    def wait_receiving(self, nodes: list[str], key: str, timeout: float) -> list[str]:
        """Wait until each node's health shows ``key`` arriving (counts growing): a restarted
        peer needs a moment before every other peer has a link to it. Returns the laggards."""
        base = {n: self.received(n, key) for n in nodes}
        deadline = time.monotonic() + timeout
        waiting = list(nodes)
        while waiting and time.monotonic() < deadline:
            time.sleep(0.2)
            waiting = [n for n in waiting if self.received(n, key) <= base[n]]
        return waiting

    def wait_objects(self, labels: set[str], since: float, timeout: float) -> bool:
        """Wait for a detection made after ``since`` (monotonic) that has all ``labels``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                t, seen = self.last_objects
            if t > since and labels <= seen:
                return True
            time.sleep(0.05)
        return False

    def _truth(self, key: str, msg: m.SimTruth) -> None:
        with self.lock:
            self.last_truth = msg

    def _force(self, key: str, msg: m.EndpointState) -> None:
        with self.lock:
            self.force_log.append((time.monotonic(), self.state, abs(msg.force[2])))

    def _live(self, sample: zenoh.Sample) -> None:  # a Zenoh thread: only the lock
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.alive.discard(name)
            else:
                self.alive.add(name)

    def wait_state(self, states: set[str], timeout: float) -> bool:
        """Wait until the last reported state is one of ``states``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.state in states:
                return True
            time.sleep(0.05)
        return False

    def wait_alive(self, names: set[str], timeout: float) -> set[str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                missing = names - self.alive
            if not missing:
                return set()
            time.sleep(0.1)
        return missing

    def command(self, verb: str, **args: str) -> None:
        self.cmd_pub.put(m.TaskCommand(command=verb, args=args))  # type: ignore[arg-type]

    def close(self) -> None:
        self.stop()
        self._thread.join(15.0)


class Demo:
    def __init__(self, opt: DemoOptions) -> None:
        self.opt = opt
        self.bus = BusConfig(port=opt.port)
        self.children: dict[str, ChildProcess] = {}
        self.t0 = time.monotonic()
        self.stages: list[dict] = []
        self.summary: dict = {"success": False, "seated": False, "n_demos": 0}

    # --------------------------------------------------------------- processes
    def common(self) -> list[str]:
        """Every node's flags: the bus port and the session file (each node reads its table)."""
        return ["--port", str(self.opt.port), "--config", str(DEMO_SESSION)]

    def start(self, node: str, *args: str) -> None:
        spec = ChildSpec(node, list(args))
        child = ChildProcess(spec, run_command(spec, self.common()), self.opt.nodes_log)
        child.start()
        self.children[node] = child

    def stop(self, *nodes: str) -> None:
        stop_all([self.children.pop(n) for n in nodes if n in self.children])

    def sim_args(self, scene: str, seed: int, **extra: str) -> list[str]:
        args = ["--scene", scene, "--seed", str(seed)]
        if self.opt.fast:
            args += ["--fast", "true"]
        if self.opt.video and scene == self.opt.scene:
            args += ["--video-path", str(self.opt.out / self.video_name(seed))]
        if self.opt.teach_video and scene == self.opt.teach_scene:
            args += ["--video-path", str(self.opt.out / TEACH_VIDEO)]
        for name, value in extra.items():
            args += [f"--{name.replace('_', '-')}", value]
        return args

    def video_name(self, seed: int) -> str:
        return "reproduction.mp4"

    def progress(self, text: str) -> None:
        print(f"[{time.monotonic() - self.t0:6.1f}s] {text}", flush=True)

    # --------------------------------------------------------------- run
    def run(self) -> int:
        opt = self.opt
        data = opt.out / "data"
        if data.exists():
            shutil.rmtree(data)  # a demo run starts from nothing learned
        opt.out.mkdir(parents=True, exist_ok=True)
        self.progress(f"bus on tcp/127.0.0.1:{opt.port}; logs in {opt.nodes_log}")
        anchor = open_session(self.bus)  # hold the meeting point for the whole run
        watcher = Watcher(self.bus)
        try:
            self.start("recorder", "--output", str(opt.out / "session.mcap"))
            self.start_core(data)
            cause = self.teach_and_learn(watcher)
            if cause:
                return self.fail(cause)
            self.summary["n_demos"] = self.count_demos(data)
            self.progress(f"learned from {self.summary['n_demos']} demonstrations; "
                          "switching to the assembly table")
            ok, cause = self.reproduce(watcher, opt.seed)
            self.evaluate(watcher)
            if not ok:
                return self.fail(cause)
            return self.finish()
        finally:
            watcher.close()
            stop_all(list(self.children.values()), grace_s=10)
            self.children.clear()
            anchor.close()

    def core_args(self, data: Path) -> dict[str, list[str]]:
        """The nodes both scenes share, with the flags of this run beyond common() (the
        rest of their settings is in deploy/sessions/demo.toml)."""
        opt = self.opt
        return {"perception": ["--objects", ",".join(SCENES[opt.scene][1])],
                "executor": ["--skill-kind", opt.skill, "--transport", opt.transport],
                "learner": ["--data-dir", str(data), "--seed", str(opt.seed),
                            "--skill-kind", opt.skill],
                "sequencer": ["--machine.demos-to-learn", str(self.opt.demos)]}

    def teacher_args(self) -> list[str]:
        """The teacher node's flags beyond common(): its model, and spare demonstrations (one
        the segmenter discards, tracking lost behind the arm, must not leave the run
        waiting; the teacher stops once learning is done)."""
        return ["--model", self.opt.teacher, "--demos", str(self.opt.demos + SPARE_DEMOS),
                "--seed", str(self.opt.seed), "--scene", self.opt.teach_scene,
                "--layouts", self.opt.teach_layouts]

    def start_core(self, data: Path) -> None:
        """The nodes both scenes share: perception, executor, learner, sequencer."""
        check_session(DEMO_SESSION, node_names())  # a bad table fails here, before any start
        for node, args in self.core_args(data).items():
            self.start(node, *args)

    def teach_and_learn(self, watcher: Watcher) -> str:
        """Teach on scene_teach until the sequencer has learned; "" or the failure's cause.
        Leaves the teacher and the simulator stopped."""
        opt = self.opt
        self.start("sim_bridge", *self.sim_args(opt.teach_scene, opt.seed))
        self.start("smoother")
        self.start("mapper")
        self.start("teacher", *self.teacher_args())
        missing = watcher.wait_alive(set(self.children), 90)
        if missing:
            return f"nodes did not come up: {', '.join(sorted(missing))}"
        self.progress("all nodes alive; teaching")
        watcher.command("teach")
        ok, cause = self.follow(watcher, until={"idle"}, after_any={"learn"}, phase="teach+learn")
        self.stop("teacher", "sim_bridge")
        return "" if ok else cause

    def reproduce(self, watcher: Watcher, seed: int, **sim: str) -> tuple[bool, str]:
        """(Re)start the simulator on the assembly table with layout ``seed`` and reproduce
        the learned skill once; (ok, cause). The simulator keeps running for the truth."""
        self.stop("sim_bridge")
        restarted = time.monotonic()
        self.start("sim_bridge", *self.sim_args(self.opt.scene, seed, **sim))
        missing = watcher.wait_alive({"sim_bridge", *self.children}, 60)
        if missing:
            return False, f"nodes not alive for reproduction: {', '.join(sorted(missing))}"
        labels = {entry.split(":")[0] for entry in SCENES[self.opt.scene][1]}
        if not watcher.wait_objects(labels, restarted, 60):
            return False, (f"perception did not see {', '.join(sorted(labels))} on the "
                           f"{self.opt.scene} table")
        late = watcher.wait_receiving(["executor"], watcher.keys.joint_states, 30)
        if late:
            return False, f"{', '.join(late)} not receiving the restarted simulator"
        time.sleep(0.5)
        if watcher.state not in ("", "idle", "done"):
            watcher.command("reset")  # a fault left by the previous trial
            watcher.wait_state({"idle"}, 10)
        watcher.command("reproduce")
        return self.follow(watcher, until={"done"}, phase="reproduce")

    def follow(self, w: Watcher, until: set[str], phase: str,
               after_any: set[str] | None = None) -> tuple[bool, str]:
        """Print each transition until a state in ``until`` (reached after one of
        ``after_any`` when given); a fault ends it with its cause."""
        deadline = time.monotonic() + self.opt.timeout_s
        seen_after = after_any is None
        entered = time.monotonic()
        last_state = ""
        while time.monotonic() < deadline:
            for name, child in self.children.items():
                if not child.running():
                    return False, f"node {name} exited (see {self.opt.nodes_log / (name + '.log')})"
            try:
                st = w.status.get(timeout=0.5)
            except queue.Empty:
                continue
            now = time.monotonic()
            if last_state:
                self.stages.append({"state": last_state, "duration_s": round(now - entered, 3),
                                    "phase": phase})
            last_state, entered = st.state, now
            cause = f" ({st.cause})" if st.cause else ""
            self.progress(f"{st.previous or '-'} -> {st.state}{cause}")
            top = st.state.split("/", 1)[0]
            if top == "fault":
                return False, st.cause or "fault"
            if after_any and top in after_any:
                seen_after = True
            if seen_after and top in until:
                return True, ""
        return False, f"timeout after {self.opt.timeout_s:.0f} s in {phase}"

    # --------------------------------------------------------------- results
    def count_demos(self, data: Path) -> int:
        from services.learner.store import DemoStore

        return len(DemoStore(data).list_demos())

    def evaluate(self, w: Watcher) -> None:
        with w.lock:
            truth = w.last_truth
            forces = [f for _, state, f in w.force_log if state.startswith("reproduce/insert")]
            transport = w.transport
        self.summary["peak_force_n"] = round(max(forces), 2) if forces else None
        # Which way the carry went: "learned", "min_jerk" (the fallback) and why; None when
        # no transport ran.
        self.summary["transport_path"] = transport.path if transport is not None else None
        self.summary["transport_reason"] = (transport.path_reason if transport is not None
                                            else "no transport result received")
        # The carry's figures: its clearance by the world check, length, time, and whether
        # the layout lay outside what the demonstrations covered.
        self.summary["transport_detail"] = ({k: transport.detail[k] for k in TRANSPORT_FIGURES
                                             if k in transport.detail}
                                            if transport is not None else {})
        if truth is None:
            self.summary["cause_truth"] = "no ground truth received"
            return
        if truth.obstacle is not None:  # what touched the wall, by ground truth
            o = truth.obstacle
            self.summary["obstacle"] = {
                "contact_samples": dict(o.contact_samples), "sample_s": o.sample_s,
                "max_penetration_mm": round(o.max_penetration * 1e3, 2),
                "max_force_n": round(o.max_force, 2),
                "min_clearance_mm": (None if o.min_clearance is None
                                     else round(o.min_clearance * 1e3, 1))}
        poses = {o.name: np.array(o.position) for o in truth.objects}
        a, b = poses.get("block_a"), poses.get("block_b")
        if a is None or b is None:
            return
        from sim_bridge.scene import seated

        ok, dz, dxy = seated(a, b)
        self.summary["alignment_error_mm"] = round(dxy * 1e3, 2)
        self.summary["height_error_mm"] = round(dz * 1e3, 2)
        self.summary["seated"] = ok
        with w.lock:
            before = w.pre_insert_truth
        if before is not None:
            self.summary["pre_insert"] = pre_insert_error(before)

    def metrics_and_plots(self) -> None:
        """M1/M2/M3 of the learned trajectory against the stored demonstrations (on the
        model's normalised time grid, in seconds of the mean demo), and the plots."""
        from services.learner import metrics as lm
        from services.learner.gmm import GMMParams
        from services.learner.gmr import GMR
        from services.learner.resample import DemoArrays, stack
        from services.learner.store import DemoStore

        store = DemoStore(self.opt.out / "data")
        models = store.list_models()
        if not models:
            return
        model = store.load_model(models[0])
        params = GMMParams.from_skill_model(model)
        joints = list(model.variables[1:])
        demos = []
        for demo_id in store.list_demos():
            d = store.load_demo(demo_id)
            cols = [d.joint_names.index(j) for j in joints]
            demos.append(DemoArrays(demo_id, d.times.numpy(), d.positions.numpy()[:, cols], joints))
        stacked = stack(demos, 100, time="normalised")
        u = np.linspace(0.0, 1.0, 100)
        mean, _ = GMR.from_params(params).predict(u)
        seconds = u * float(np.mean(stacked.durations))
        grid = list(stacked.demos()[:, :, 1:])
        self.summary["n_states"] = model.n_states
        self.summary["metrics"] = {k: round(float(v), 5)
                                   for k, v in lm.summary(mean, seconds, grid).items()}
        for png in (self.opt.out / "data" / "plots").glob("*.png"):
            shutil.copy(png, self.opt.out / f"learned_{png.name}")

    def write_summary(self) -> None:
        self.summary["stages"] = self.stages
        self.summary["wall_s"] = round(time.monotonic() - self.t0, 1)
        path = self.opt.out / "summary.json"
        path.write_text(json.dumps(self.summary, indent=1))
        self.progress(f"wrote {path}")

    def fail(self, cause: str) -> int:
        self.summary["success"] = False
        self.summary["cause"] = cause
        self._safe_metrics()
        self.write_summary()
        print(f"lfd demo: FAILED: {cause}", file=sys.stderr)
        return 1

    def finish(self) -> int:
        self._safe_metrics()
        self.summary["success"] = bool(self.summary["seated"])
        if not self.summary["success"]:
            self.summary["cause"] = (f"block not seated: {self.summary.get('height_error_mm')} mm "
                                     f"from the seated height, {self.summary.get('alignment_error_mm')} mm off")
        self.write_summary()
        verdict = "SEATED" if self.summary["success"] else "NOT SEATED"
        self.progress(f"{verdict}: peak force {self.summary.get('peak_force_n')} N, "
                      f"alignment {self.summary.get('alignment_error_mm')} mm")
        return 0 if self.summary["success"] else 1

    def _safe_metrics(self) -> None:
        try:
            self.metrics_and_plots()
        except Exception as err:  # results must still be written
            self.summary["metrics_error"] = repr(err)


def run_port(requested: int) -> int:
    """The bus port of a self-contained run: the one asked for, else 7447 unless something
    else holds it (then a free one, so this run keeps to itself)."""
    if requested:
        return requested
    return free_port() if anchor_is_up(DEFAULT_PORT) else DEFAULT_PORT


def cmd_demo(args: argparse.Namespace) -> int:
    exit_on_sigterm()  # a killed run still stops the nodes it started
    opt = DemoOptions(out=Path(args.out), demos=args.demos, seed=args.seed, fast=args.fast,
                      port=run_port(args.port), timeout_s=args.timeout, video=not args.no_video,
                      teacher=args.teacher.replace("-", "_"), teach_video=args.teach_video,
                      scene=args.scene, skill=args.skill,
                      transport=args.transport.replace("-", "_"), teach_layouts=args.teach_layouts)
    return Demo(opt).run()


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="teach, learn and reproduce the assembly in simulation",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--demos", type=int, default=3, help="demonstrations to teach (default 3)")
    p.add_argument("--seed", type=int, default=1, help="seed for the teacher and the layout")
    p.add_argument("--fast", action="store_true", help="run the simulator faster than real time")
    p.add_argument("--out", default="lfd-demo-out", help="results directory")
    p.add_argument("--port", type=int, default=0, help="bus port (default 7447, or a free one)")
    p.add_argument("--timeout", type=float, default=600.0, help="give up after S seconds per phase")
    p.add_argument("--no-video", action="store_true", help="skip reproduction.mp4")
    p.add_argument("--teacher", choices=TEACHER_CHOICES, default="human",
                   help="who teaches: human (the default) or robot-inverse (a test tool)")
    p.add_argument("--teach-video", action="store_true",
                   help=f"also film the teaching to {TEACH_VIDEO} (person and robot)")
    add_run_flags(p)
    p.set_defaults(func=cmd_demo)


def add_run_flags(p: argparse.ArgumentParser) -> None:
    """``--scene``, ``--skill`` and ``--transport``, shared by ``lfd demo`` and ``lfd eval``."""
    p.add_argument("--scene", choices=sorted(SCENES), default="assembly",
                   help="reproduce on the assembly table (default) or with a wall between A "
                        "and B (obstacle; taught in obstacle_teach, the person carrying over "
                        "their own wall)")
    p.add_argument("--skill", choices=SKILLS, default="joint",
                   help="the learned skill the carry runs: joint (the thesis's joint-space "
                        "GMM/GMR, retargeted; default) or tp (task-parameterised in the frames "
                        "of A and B, IK back to joints)")
    p.add_argument("--transport", choices=("learned", "min-jerk"), default="learned",
                   help="learned (default), or min-jerk: the baseline, a min-jerk joint carry "
                        "whatever was learned, its world check reported but not enforced")
    p.add_argument("--teach-layouts", choices=TEACH_LAYOUTS, default="",
                   help="the human teacher's layouts: varied (the default for the human "
                        "teacher: a new block start and target each demonstration, to show "
                        "the skill's range) or fixed (one layout, the block put back to "
                        "+-1 cm; robot-inverse's only choice)")
