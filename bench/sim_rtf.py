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
Prints a table and writes JSON to bench/results/sim_rtf.json.

    .venv/bin/python bench/sim_rtf.py [--scene assembly] [--seconds 5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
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
from sim_bridge.sim import Simulator  # noqa: E402
from sim_bridge.sim_tools import scripted_targets  # noqa: E402

HEAD_HZ, WRIST_HZ = 15.0, 5.0
CAM_W, CAM_H = 320, 240
TARGET_OVERHEAD = 0.20
TARGET_RTF_CAMERAS = 1.0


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="assembly")
    ap.add_argument("--seconds", type=float, default=0.5, help="simulated seconds per case and round")
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "sim_rtf.json"))
    args = ap.parse_args(argv)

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

    result = {
        "bench": "sim_rtf", "scene": args.scene, "sim_seconds": args.seconds, "repeats": args.repeats,
        "timestep": dt, "cases": rows, "render_ms_320x240": renders,
        "camera_rates_hz": {"head_rgbd": HEAD_HZ, "wrist_rgb": WRIST_HZ},
        "overhead": overhead, "rtf_default_cameras": rtf_cams,
        "targets": {"overhead_max": TARGET_OVERHEAD, "rtf_default_cameras_min": TARGET_RTF_CAMERAS},
        "pass": {"overhead": ok_overhead, "rtf_default_cameras": ok_rtf},
        "machine": {"python": platform.python_version(), "mujoco": mujoco.__version__,
                    "cpus": os.cpu_count(), "loadavg": os.getloadavg()},
        "unix_time": time.time(),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0 if ok_overhead and ok_rtf else 1


if __name__ == "__main__":
    raise SystemExit(main())
