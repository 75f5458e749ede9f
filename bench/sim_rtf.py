"""Benchmark: Simulator.step against bare mujoco.mj_step on the same model, in the same run.

Measures steps per second (and the real-time factor at 1 kHz) for
  * bare ``mujoco.mj_step`` (one call per step, and ``nstep=10`` per call),
  * ``Simulator.step`` idle (1 and 10 steps per call) and with both arms moving (goals streamed
    at 100 Hz, as the executor does), cameras off,
  * the same moving run with cameras rendering at the default rates: head RGB-D at 15 Hz
    (320x240), both wrist cameras RGB at 5 Hz (320x240).
The cases run interleaved, ``--repeats`` rounds; rates are medians over rounds. The overhead
is the median over rounds of the CPU-time ratio of each Simulator case to its bare peer run
just before it (the machine is shared: back-to-back pairs and process CPU time make the
ratio steady; wall time is what the real-time factor means).

Then the bridge (``SimBridgeNode``, the real node: its simulation thread, message encoding
and publishing on a real Zenoh session on loopback), as fast as possible, against bare
``mj_step`` and the bare ``Simulator`` of the same model in the same run, interleaved over
``--bridge-repeats`` rounds, each bridge case right after its peer:
  * idle and moving (arms on the scripted motion, ``motion="scripted"``), cameras off, with
    a subscriber attached (a listener in another process subscribed to everything: the
    realistic case, Zenoh then serialises and sends every message),
  * moving, cameras off, with no subscriber (nobody else on the bus: Zenoh drops the
    messages at the source),
  * moving with the default cameras (head RGB-D 15 Hz 320x240, wrists RGB 5 Hz 160x120),
and a paced 1.0x run with default cameras: the real-time factor it holds (and its clock
messages report), the rates of joint states, endpoints and clock (held to 0.9-1.1x and
75-125 Hz: wall-clock checks that live here, not in the tests), and the latency
from a JointCommand put (by a probe node in this process) to the first joint state that
shows the arm moving (tick quantisation and rendering included).
The bridge's overhead is given two ways: the best steps/s over the rounds against the peer's
best (the least disturbed run of each: the machine is shared), and the median of the
per-round ratios; the sim thread's CPU time per step says the same without the other
processes' noise (process CPU adds Zenoh's I/O threads).
Prints tables and writes JSON to bench/results/sim_rtf.json (``--only-bridge``: the bridge
part alone, to bench/results/sim_rtf_bridge.json; the JSON keeps every round's figures).

    .venv/bin/python bench/sim_rtf.py [--scene assembly] [--seconds 0.5] [--repeats 21]
    .venv/bin/python bench/sim_rtf.py --only-bridge [--bridge-seconds 3] [--bridge-repeats 5]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocol import baxter  # noqa: E402
from protocol.arrays import NDArray  # noqa: E402
from protocol.messages import JointCommand  # noqa: E402
from services.runtime import BusConfig, Node, free_port  # noqa: E402
from sim_bridge.node import SimBridgeConfig, SimBridgeNode  # noqa: E402
from sim_bridge.sim import Simulator  # noqa: E402
from sim_bridge.sim_tools import scripted_targets  # noqa: E402

HEAD_HZ, WRIST_HZ = 15.0, 5.0
CAM_W, CAM_H = 320, 240
TARGET_OVERHEAD = 0.20
TARGET_RTF_CAMERAS = 1.0
# Paced at 1.0x (as deployed): the real-time factor it holds, its own and the one its clock
# messages report, and the rates of joint states, both endpoints and the clock (100 Hz in
# sim time). Asserted here, not in tests/integration/test_sim_bridge_node.py (wall clock).
TARGET_PACED_RTF = (0.9, 1.1)
TARGET_PACED_HZ = (75.0, 125.0)
BRIDGE_WRIST_W, BRIDGE_WRIST_H = 160, 120  # the bridge's default wrist image size


class Timer:
    """Wall and process-CPU time of a block."""

    def __enter__(self) -> Timer:
        self.wall0, self.cpu0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self.wall0
        self.cpu = time.process_time() - self.cpu0


def bare_steps(model: mujoco.MjModel, n: int, nstep: int, state: np.ndarray) -> Timer:
    """Bare mj_step from the same state the Simulator starts from."""
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(model, data)
    with Timer() as t:
        if nstep == 1:
            for _ in range(n):
                mujoco.mj_step(model, data)
        else:
            for _ in range(n // nstep):
                mujoco.mj_step(model, data, nstep=nstep)
    return t


def record_controls(sim: Simulator, goals: list[list[np.ndarray]]) -> np.ndarray:
    """The ctrl vector the Simulator writes in each 10 ms chunk of the moving run."""
    sim.reset(0)
    rows = []
    for right, left in goals:
        sim.set_joint_targets("right", right)
        sim.set_joint_targets("left", left)
        sim._update_rates(10)
        rows.append(sim.data.ctrl.copy())
        mujoco.mj_step(sim.model, sim.data, nstep=10)
    return np.array(rows)


def bare_moving(model: mujoco.MjModel, controls: np.ndarray, state: np.ndarray) -> Timer:
    """Bare mj_step replaying recorded controls: the same motion with no Python controller,
    so the physics cost of moving arms is in the baseline too."""
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(model, data)
    with Timer() as t:
        for row in controls:
            data.ctrl[:] = row
            mujoco.mj_step(model, data, nstep=10)
    return t


def sim_idle(sim: Simulator, n: int, per_call: int) -> Timer:
    sim.reset(0)
    with Timer() as t:
        for _ in range(n // per_call):
            sim.step(per_call)
    return t


def sim_moving(sim: Simulator, n: int, cameras: bool) -> Timer:
    """Both arms streaming goals at 100 Hz; with ``cameras`` render at the default rates.
    The goals are computed before timing: producing them is the executor's cost, not the
    sim's; taking them (``set_joint_targets``) is timed."""
    sim.reset(0)
    head_every = int(round(1000 / HEAD_HZ))  # in 1 ms steps (67 -> 14.9 Hz)
    wrist_every = int(round(1000 / WRIST_HZ))
    goals = command_goals(n)
    t = Timer().__enter__()
    for step in range(0, n, 10):
        right, left = goals[step // 10]
        sim.set_joint_targets("right", right)
        sim.set_joint_targets("left", left)
        sim.step(10)
        if cameras:
            # Frames due inside this 10 ms chunk (rates are not multiples of 10 ms).
            if (step // head_every) != ((step + 10) // head_every):
                sim.render("head_camera", CAM_W, CAM_H, depth=True)
            if (step // wrist_every) != ((step + 10) // wrist_every):
                sim.render("right_hand_camera", CAM_W, CAM_H)
                sim.render("left_hand_camera", CAM_W, CAM_H)
    t.__exit__()
    return t


def command_goals(n: int) -> list[list[np.ndarray]]:
    """Joint goals for both arms every 10 ms of an ``n``-step run."""
    return [[scripted_targets(arm, i * 0.01) for arm in baxter.ARMS] for i in range(n // 10)]


def render_ms(sim: Simulator, camera: str, depth: bool, n: int = 30) -> float:
    sim.render(camera, CAM_W, CAM_H, depth=depth)  # warm-up (context, scene buffers)
    t0 = time.perf_counter()
    for _ in range(n):
        sim.render(camera, CAM_W, CAM_H, depth=depth)
    return 1000.0 * (time.perf_counter() - t0) / n

# --------------------------------------------------------------------------- the bridge

def listen(port: int) -> int:
    """The listener process: hold the loopback anchor, subscribe to everything, count; print
    the counts as JSON on SIGTERM."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    session = zenoh.open(conf)
    counts: dict[str, int] = {}
    nbytes = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        counts[key] = counts.get(key, 0) + 1
        nbytes[0] += len(sample.payload)

    sub = session.declare_subscriber("lfd/**", on_sample)
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    print("ready", flush=True)
    while not stop:
        time.sleep(0.05)
    sub.undeclare()
    session.close()
    print(json.dumps({"counts": counts, "bytes": nbytes[0]}), flush=True)
    return 0


def bridge_config(scene: str, seconds: float, moving: bool, cameras: bool, **kw) -> SimBridgeConfig:
    return SimBridgeConfig(scene=scene, fast=True, duration_s=seconds, rtf_log_period_s=0,
                           motion="scripted" if moving else "",
                           head_rate_hz=HEAD_HZ if cameras else 0.0,
                           wrist_rate_hz=WRIST_HZ if cameras else 0.0, **kw)


def bridge_run(cfg: SimBridgeConfig, port: int) -> dict[str, float]:
    """Run the node until its duration is simulated; the sim thread's own stats (steps, wall
    time and process CPU over its loop, so start-up is not counted)."""
    node = SimBridgeNode(cfg, BusConfig(port=port))
    code = asyncio.run(node.run(install_signals=False))
    assert code == 0, f"bridge exited with {code}"
    return dict(node.stats)


class _Probe(Node):
    kind = "bench_probe"
    inputs = ("joint_states", "endpoint", "clock")
    outputs = ("cmd_joints",)

    async def setup(self) -> None:
        k = self.keys
        self.cmd = self.publisher(k.cmd_joints("right"))
        self.arrivals: list[tuple[float, float]] = []  # (wall time, |v s0|)
        self.subscribe(k.joint_states, self._on_state, delivery="fifo")
        self.counts: dict[str, int] = {}
        self.clock_rtf: list[float] = []  # the real-time factor each clock message reports
        for expr in (k.joint_states, k.pattern("endpoint"), k.clock):
            self.subscribe_raw(expr, self._count)
        self.subscribe(k.clock, lambda key, msg: self.clock_rtf.append(msg.real_time_factor),
                       delivery="fifo")

    def _count(self, key: str, payload: bytes) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def _on_state(self, key: str, msg) -> None:
        self.arrivals.append((time.perf_counter(), abs(float(msg.velocity.numpy()[0]))))


async def _paced_latency(scene: str, port: int, trials: int) -> dict[str, object]:
    """At 1.0x with default cameras: send a small single joint move from rest and time the
    first joint state that shows the joint moving; repeat."""
    bus = BusConfig(port=port)
    bridge = SimBridgeNode(SimBridgeConfig(scene=scene, rtf_log_period_s=0), bus)
    probe = _Probe(bus=bus)
    tasks = [asyncio.create_task(bridge.run(install_signals=False))]
    await asyncio.sleep(0.2)
    tasks.append(asyncio.create_task(probe.run(install_signals=False)))
    while probe._state != "running" or bridge._state != "running":
        await asyncio.sleep(0.02)
    await asyncio.sleep(0.5)
    names = list(baxter.arm_joint_names("right"))
    q = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
    lat = []
    counts0, t_counts0 = dict(probe.counts), time.perf_counter()
    probe.clock_rtf.clear()
    for i in range(trials):
        q = q.copy()
        q[0] = 0.05 if i % 2 == 0 else -0.05
        probe.arrivals.clear()
        t0 = time.perf_counter()
        probe.cmd.put(JointCommand(arm="right", names=names, positions=NDArray.of(q)))
        await asyncio.sleep(0.6)  # the move (~0.25 s) and settling
        moving = [t for t, v in probe.arrivals if t > t0 and v > 1e-3]
        if moving:
            lat.append(1000.0 * (moving[0] - t0))
    t_wall = time.perf_counter()
    k = probe.keys
    rates_hz = {k.relative(key): (probe.counts.get(key, 0) - counts0.get(key, 0)) / (t_wall - t_counts0)
                for key in (k.joint_states, k.endpoint("right"), k.endpoint("left"), k.clock)}
    clock_rtf = float(np.median(probe.clock_rtf)) if probe.clock_rtf else float("nan")
    for node in (probe, bridge):
        node.stop()
    await asyncio.gather(*tasks)
    st = bridge.stats
    return {"latency_ms": lat, "rtf": st["rtf"], "sim_s": st["steps"] * 1e-3, "wall_s": st["wall_s"],
            "trials": trials, "unix_end": t_wall, "rates_hz": rates_hz, "clock_rtf": clock_rtf}


def paced_ok(p: dict) -> bool:
    """The paced run holds real time, says so on its clock, and publishes at 100 Hz."""
    lo, hi = TARGET_PACED_RTF
    return (lo < p["rtf"] < hi and lo < p["clock_rtf"] < hi
            and all(TARGET_PACED_HZ[0] <= r <= TARGET_PACED_HZ[1] for r in p["rates_hz"].values()))


# Bridge cases compared with a peer run just before them: (bridge case, peer case).
BRIDGE_PAIRS = {
    "idle": ("bridge idle, cameras off", "bare mj_step idle (nstep=10)"),
    "moving": ("bridge moving, cameras off", "bare mj_step moving (nstep=10)"),
    "moving_vs_simulator": ("bridge moving, cameras off", "Simulator moving, cameras off"),
    "moving_vs_simulator_no_subscriber": ("bridge moving, cameras off, no subscriber",
                                          "Simulator moving, cameras off (2)"),
}
# Held to TARGET_OVERHEAD (steps/s, best against best).
BRIDGE_TARGETS = ("idle", "moving_vs_simulator", "moving_vs_simulator_no_subscriber")


def bridge_bench(scene: str, seconds: float, repeats: int, trials: int) -> dict[str, object]:
    port = free_port()
    listener = subprocess.Popen([sys.executable, __file__, "--listen", str(port)],
                                stdout=subprocess.PIPE, text=True)
    assert listener.stdout is not None
    assert listener.stdout.readline().strip() == "ready"
    time.sleep(0.3)
    try:
        sim = Simulator(scene)
        model = sim.model
        n = int(round(seconds / model.opt.timestep))
        controls = record_controls(sim, command_goals(n))
        sim.reset(0)
        state0 = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(model, sim.data, state0, mujoco.mjtState.mjSTATE_INTEGRATION)
        sim.close()

        def timed(fn: Callable[[], Timer]) -> dict[str, float]:
            t = fn()  # single-threaded: process CPU is the thread's
            return {"steps": n, "wall_s": t.wall, "cpu_s": t.cpu, "thread_cpu_s": t.cpu,
                    "physics_s": t.wall}

        sim = Simulator(scene)  # for the Simulator-only peer of the moving bridge

        def alone() -> dict[str, float]:
            """The bridge with nobody else on the bus: a port no one listens on."""
            return bridge_run(bridge_config(scene, seconds, True, False), free_port())

        # In this order each round: every bridge case right after its peer.
        runs: dict[str, Callable[[], dict[str, float]]] = {
            "bare mj_step idle (nstep=10)": lambda: timed(lambda: bare_steps(model, n, 10, state0)),
            "bridge idle, cameras off": lambda: bridge_run(bridge_config(scene, seconds, False, False), port),
            "bare mj_step moving (nstep=10)": lambda: timed(lambda: bare_moving(model, controls, state0)),
            "Simulator moving, cameras off": lambda: timed(lambda: sim_moving(sim, n, False)),
            "bridge moving, cameras off": lambda: bridge_run(bridge_config(scene, seconds, True, False), port),
            "Simulator moving, cameras off (2)": lambda: timed(lambda: sim_moving(sim, n, False)),
            "bridge moving, cameras off, no subscriber": alone,
            "bridge moving, default cameras": lambda: bridge_run(bridge_config(scene, seconds, True, True), port),
        }
        res: dict[str, list[dict[str, float]]] = {k: [] for k in runs}
        for _ in range(repeats):
            for name, run in runs.items():
                res[name].append(run())
        sim.close()
        latency = asyncio.run(_paced_latency(scene, port, trials))
    finally:
        listener.send_signal(signal.SIGTERM)
        out, _ = listener.communicate(timeout=10)
    heard = json.loads(out.strip().splitlines()[-1])

    rows = []
    for name, rs in res.items():
        steps = np.array([r["steps"] for r in rs])
        wall = np.array([r["wall_s"] for r in rs])
        cpu = np.array([r["cpu_s"] for r in rs])
        thread = np.array([r["thread_cpu_s"] for r in rs])
        physics = np.array([r["physics_s"] for r in rs])
        rows.append({"case": name, "steps_per_s": float(np.median(steps / wall)),
                     "steps_per_s_best": float(np.max(steps / wall)),
                     "rtf": float(np.median(steps / wall)) * 1e-3,
                     "cpu_us_per_step": float(np.median(1e6 * cpu / steps)),
                     "sim_thread_cpu_us_per_step": float(np.median(1e6 * thread / steps)),
                     "sim_thread_cpu_us_per_step_best": float(np.min(1e6 * thread / steps)),
                     # Wall time in the step call (for the peers: all of it), and the rest.
                     "physics_us_per_step": float(np.median(1e6 * physics / steps)),
                     "outside_physics_us_per_step": float(np.median(1e6 * (wall - physics) / steps))})

    def per_step(case: str, what: str) -> np.ndarray:
        return np.array([r[what] / r["steps"] for r in res[case]])

    def ratio(a: str, b: str, what: str) -> float:
        """Median over rounds of (a's cost per step / b's, same round) - 1."""
        return float(np.median(per_step(a, what) / per_step(b, what))) - 1.0

    def best_ratio(a: str, b: str, what: str) -> float:
        """a's least cost per step over the rounds / b's least - 1 (best steps/s against best)."""
        return float(per_step(a, what).min() / per_step(b, what).min()) - 1.0

    # Steps per second (wall) is the target's measure; CPU shows where the cost goes:
    # the sim thread's own, and the process's (Zenoh sends on its own threads, on the
    # other core, in parallel with the stepping).
    measures = {"wall": "wall_s", "sim_thread_cpu": "thread_cpu_s", "process_cpu": "cpu_s"}
    overhead = {f"overhead_{m}": {k: ratio(a, b, w) for k, (a, b) in BRIDGE_PAIRS.items()}
                for m, w in measures.items()}
    overhead_best = {f"overhead_best_{m}": {k: best_ratio(a, b, w) for k, (a, b) in BRIDGE_PAIRS.items()}
                     for m, w in measures.items()}
    cams = "bridge moving, default cameras"
    rtf_cams = float(np.median([r["steps"] / r["wall_s"] * 1e-3 for r in res[cams]]))
    return {"rows": rows, **overhead, **overhead_best,
            "rtf_default_cameras": rtf_cams, "paced": latency, "listener": heard,
            "seconds": seconds, "repeats": repeats, "runs": res}


def print_bridge(b: dict) -> tuple[bool, bool, bool]:
    print(f"\nsim_bridge node vs bare mj_step and Simulator - {b['seconds']:g} s simulated per case, "
          f"{b['repeats']} interleaved rounds, load {os.getloadavg()[0]:.2f}")
    print(f"{'case':<44}{'steps/s':>9}{'best':>9}{'RTF':>7}{'CPU us/step':>13}{'sim thread':>12}"
          f"{'best':>7}{'physics':>9}{'outside':>9}")
    for r in b["rows"]:
        print(f"{r['case']:<44}{r['steps_per_s']:>9.0f}{r['steps_per_s_best']:>9.0f}{r['rtf']:>7.2f}"
              f"{r['cpu_us_per_step']:>13.1f}{r['sim_thread_cpu_us_per_step']:>12.1f}"
              f"{r['sim_thread_cpu_us_per_step_best']:>7.1f}{r['physics_us_per_step']:>9.1f}"
              f"{r['outside_physics_us_per_step']:>9.1f}")
    print("(physics: wall us per step inside the step call, MuJoCo plus the Simulator's rate "
          "limiter for the bridge; outside: the rest of the loop, reading sensors and "
          "publishing)")
    print("bridge overhead, cameras off (+ = slower / more CPU per step; best against best, "
          "then the median of per-round ratios):")
    labels = {"idle": "idle vs bare mj_step", "moving": "moving vs bare mj_step",
              "moving_vs_simulator": "moving vs Simulator, subscriber",
              "moving_vs_simulator_no_subscriber": "moving vs Simulator, no subscriber"}
    for k, label in labels.items():
        print(f"  {label:<36} steps/s {100 * b['overhead_best_wall'][k]:+6.1f}% "
              f"(median {100 * b['overhead_wall'][k]:+6.1f}%)   sim-thread CPU "
              f"{100 * b['overhead_best_sim_thread_cpu'][k]:+6.1f}% "
              f"(median {100 * b['overhead_sim_thread_cpu'][k]:+6.1f}%)   process CPU "
              f"{100 * b['overhead_best_process_cpu'][k]:+6.1f}%")
    ok_overhead = all(b["overhead_best_wall"][k] <= TARGET_OVERHEAD for k in BRIDGE_TARGETS)
    print(f"  target: steps/s overhead (best against best) <= {100 * TARGET_OVERHEAD:.0f}% idle and "
          f"over the Simulator moving, with and without a subscriber: "
          f"{'PASS' if ok_overhead else 'FAIL'}")
    ok_rtf = b["rtf_default_cameras"] >= TARGET_RTF_CAMERAS
    print(f"bridge real-time factor with default cameras, arms moving, as fast as possible: "
          f"{b['rtf_default_cameras']:.2f} (target >= {TARGET_RTF_CAMERAS:.1f}): "
          f"{'PASS' if ok_rtf else 'FAIL'}")
    p = b["paced"]
    lat = np.array(p["latency_ms"])
    if lat.size:
        print(f"paced 1.0x with default cameras: held {p['rtf']:.3f}x over {p['sim_s']:.1f} s; "
              f"command -> joint state showing motion: median {np.median(lat):.1f} ms, "
              f"max {lat.max():.1f} ms ({lat.size}/{p['trials']} trials)")
    ok_paced = paced_ok(p)
    rates = ", ".join(f"{key} {hz:.0f}" for key, hz in p["rates_hz"].items())
    print(f"paced 1.0x: real-time factor {p['rtf']:.3f} (its clock says {p['clock_rtf']:.3f}; "
          f"target {TARGET_PACED_RTF[0]:g}-{TARGET_PACED_RTF[1]:g}); rates {rates} Hz (target "
          f"{TARGET_PACED_HZ[0]:.0f}-{TARGET_PACED_HZ[1]:.0f}): {'PASS' if ok_paced else 'FAIL'}")
    heard = b["listener"]
    print(f"listener process received {sum(heard['counts'].values())} messages, "
          f"{heard['bytes'] / 2**20:.0f} MiB, on {len(heard['counts'])} keys")
    return ok_overhead, ok_rtf, ok_paced


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="assembly")
    ap.add_argument("--seconds", type=float, default=0.5, help="simulated seconds per case and round")
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--bridge-seconds", type=float, default=3.0,
                    help="simulated seconds per bridge case and round")
    ap.add_argument("--bridge-repeats", type=int, default=5)
    ap.add_argument("--latency-trials", type=int, default=10)
    ap.add_argument("--only-bridge", action="store_true", help="skip the Simulator cases")
    ap.add_argument("--listen", type=int, help=argparse.SUPPRESS)  # the listener process
    ap.add_argument("--out", help="JSON results (default bench/results/sim_rtf.json, with "
                    "--only-bridge bench/results/sim_rtf_bridge.json)")
    args = ap.parse_args(argv)
    if args.listen:
        return listen(args.listen)
    results = ROOT / "bench" / "results"
    if args.only_bridge:
        b = bridge_bench(args.scene, args.bridge_seconds, args.bridge_repeats, args.latency_trials)
        ok = print_bridge(b)
        _write(Path(args.out or results / "sim_rtf_bridge.json"), {
            "bench": "sim_rtf --only-bridge", "scene": args.scene, "bridge": _bridge_json(b),
            "pass": {"bridge_overhead": ok[0], "bridge_rtf_default_cameras": ok[1], "paced": ok[2]},
            "machine": _machine(), "unix_time": time.time()})
        return 0 if all(ok) else 1

    sim = Simulator(args.scene)
    model = sim.model
    n = int(round(args.seconds / model.opt.timestep))
    dt = model.opt.timestep
    controls = record_controls(sim, command_goals(n))
    sim.reset(0)
    state0 = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_getState(model, sim.data, state0, mujoco.mjtState.mjSTATE_INTEGRATION)
    runs: dict[str, Callable[[], Timer]] = {
        "bare mj_step idle (1/call)": lambda: bare_steps(model, n, 1, state0),
        "Simulator.step idle (1/call)": lambda: sim_idle(sim, n, 1),
        "bare mj_step idle (nstep=10)": lambda: bare_steps(model, n, 10, state0),
        "Simulator.step idle (10/call)": lambda: sim_idle(sim, n, 10),
        "bare mj_step moving (nstep=10)": lambda: bare_moving(model, controls, state0),
        "Simulator moving, cameras off": lambda: sim_moving(sim, n, False),
        "Simulator moving, default cameras": lambda: sim_moving(sim, n, True),
    }
    # (Simulator case, its bare peer): run next to each other, compared round by round.
    pairs = {"idle": ("Simulator.step idle (1/call)", "bare mj_step idle (1/call)"),
             "idle_10": ("Simulator.step idle (10/call)", "bare mj_step idle (nstep=10)"),
             "moving": ("Simulator moving, cameras off", "bare mj_step moving (nstep=10)")}
    walls: dict[str, list[float]] = {k: [] for k in runs}
    cpus: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.repeats):  # interleaved, so load changes hit every case alike
        for name, run in runs.items():
            t = run()
            walls[name].append(t.wall)
            cpus[name].append(t.cpu)

    bare_cpu = float(np.median(cpus["bare mj_step idle (1/call)"]))
    rows = []
    for name in runs:
        wall, cpu = float(np.median(walls[name])), float(np.median(cpus[name]))
        sps = n / wall
        rows.append({"case": name, "steps_per_s": sps, "steps_per_s_best": n / min(walls[name]),
                     "rtf": sps * dt, "cpu_us_per_step": 1e6 * cpu / n, "cpu_vs_bare": cpu / bare_cpu})
    renders = {
        "head_rgbd_ms": render_ms(sim, "head_camera", True),
        "head_rgb_ms": render_ms(sim, "head_camera", False),
        "wrist_rgb_ms": render_ms(sim, "right_hand_camera", False),
    }
    sim.close()

    # Overhead: extra CPU per step over bare mj_step doing the same thing, as the median of
    # the per-round ratios (each pair ran back to back, so slow load drift cancels).
    overhead = {k: float(np.median(np.array(cpus[a]) / np.array(cpus[b]))) - 1.0 for k, (a, b) in pairs.items()}
    overhead_idle, overhead_moving = overhead["idle"], overhead["moving"]
    rtf_cams = n / float(np.median(walls["Simulator moving, default cameras"])) * dt
    print(f"\nSimulator.step vs bare mj_step - scene {args.scene}, {args.seconds:g} s simulated per case, "
          f"median of {args.repeats} interleaved rounds, load {os.getloadavg()[0]:.2f}")
    print(f"{'case':<36}{'steps/s':>10}{'best':>9}{'RTF':>8}{'CPU us/step':>13}{'CPU vs bare':>13}")
    for r in rows:
        print(f"{r['case']:<36}{r['steps_per_s']:>10.0f}{r['steps_per_s_best']:>9.0f}{r['rtf']:>8.2f}"
              f"{r['cpu_us_per_step']:>13.1f}{r['cpu_vs_bare']:>13.2f}")
    print(f"render 320x240: head RGB-D {renders['head_rgbd_ms']:.1f} ms, head RGB {renders['head_rgb_ms']:.1f} ms, "
          f"wrist RGB {renders['wrist_rgb_ms']:.1f} ms")
    ok_overhead = overhead_moving <= TARGET_OVERHEAD and overhead_idle <= TARGET_OVERHEAD
    ok_rtf = rtf_cams >= TARGET_RTF_CAMERAS
    print(f"sim overhead (CPU) over bare mj_step, cameras off: idle {100 * overhead_idle:.1f}%, "
          f"idle 10/call {100 * overhead['idle_10']:.1f}%, moving {100 * overhead_moving:.1f}% "
          f"(target <= {100 * TARGET_OVERHEAD:.0f}%): {'PASS' if ok_overhead else 'FAIL'}")
    print(f"real-time factor with default cameras: {rtf_cams:.2f} (target >= {TARGET_RTF_CAMERAS:.1f}): "
          f"{'PASS' if ok_rtf else 'FAIL'}")

    bridge = bridge_bench(args.scene, args.bridge_seconds, args.bridge_repeats, args.latency_trials)
    ok_bridge_overhead, ok_bridge_rtf, ok_paced = print_bridge(bridge)

    result = {
        "bench": "sim_rtf", "scene": args.scene, "sim_seconds": args.seconds, "repeats": args.repeats,
        "timestep": dt, "cases": rows, "render_ms_320x240": renders,
        "camera_rates_hz": {"head_rgbd": HEAD_HZ, "wrist_rgb": WRIST_HZ},
        "overhead": overhead, "rtf_default_cameras": rtf_cams,
        "targets": {"overhead_max": TARGET_OVERHEAD, "rtf_default_cameras_min": TARGET_RTF_CAMERAS},
        "pass": {"overhead": ok_overhead, "rtf_default_cameras": ok_rtf,
                 "bridge_overhead": ok_bridge_overhead, "bridge_rtf_default_cameras": ok_bridge_rtf,
                 "paced": ok_paced},
        "bridge": _bridge_json(bridge),
        "machine": _machine(),
        "unix_time": time.time(),
    }
    _write(Path(args.out or results / "sim_rtf.json"), result)
    return 0 if ok_overhead and ok_rtf and ok_bridge_overhead and ok_bridge_rtf and ok_paced else 1


def _bridge_json(b: dict) -> dict:
    return {**b, "camera_sizes": {"head": [CAM_W, CAM_H], "wrist": [BRIDGE_WRIST_W, BRIDGE_WRIST_H]},
            "targets": {"overhead_max_steps_per_s_best": TARGET_OVERHEAD, "held_to": list(BRIDGE_TARGETS),
                        "rtf_default_cameras_min": TARGET_RTF_CAMERAS}}


def _machine() -> dict:
    return {"python": platform.python_version(), "mujoco": mujoco.__version__,
            "cpus": os.cpu_count(), "loadavg": os.getloadavg()}


def _write(out: Path, result: dict) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    raise SystemExit(main())
