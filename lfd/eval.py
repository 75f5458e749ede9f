"""`lfd eval`: seeded reproduction trials, as the thesis' Table 3.1 does for picking.

Teaches once (or reuses the model in a learner data directory, ``--model DIR``), then runs
``--trials`` reproductions on the assembly table, each with its own seed: block A and
block B placed at random around their nominal places (A within +/-25 cm, B within +/-10
cm, both yaws within +/-15 degrees, inside the table area the head camera sees and the
right arm reaches) and camera RGB and depth noise on. Each trial restarts only the simulator; the
executor, perception, learner and sequencer keep running, as they would on a real cell.
Writes ``results.json`` and prints a table with the success rate.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from lfd.demo import Demo, DemoOptions, Watcher, add_run_flags, run_port
from lfd.teach import TEACHER_CHOICES
from services.runtime import open_session
from services.runtime.supervisor import exit_on_sigterm, stop_all


class Eval(Demo):
    def __init__(self, opt: DemoOptions, trials: int, model_dir: Path | None) -> None:
        super().__init__(opt)
        self.trials = trials
        self.model_dir = model_dir
        self.results: list[dict] = []

    def video_name(self, seed: int) -> str:
        return f"trial-{seed}.mp4"

    def run(self) -> int:
        opt = self.opt
        opt.out.mkdir(parents=True, exist_ok=True)
        data = opt.out / "data"
        if self.model_dir is not None:
            if not (self.model_dir / "models").is_dir():
                print(f"lfd eval: {self.model_dir} holds no learned model (no models/ in it)",
                      file=sys.stderr)
                return 2
            if data.resolve() != self.model_dir.resolve():
                if data.exists():
                    shutil.rmtree(data)
                shutil.copytree(self.model_dir, data)  # the original stays as it was
        elif data.exists():
            shutil.rmtree(data)
        self.progress(f"bus on tcp/127.0.0.1:{opt.port}; logs in {opt.nodes_log}")
        anchor = open_session(self.bus)
        watcher = Watcher(self.bus)
        try:
            self.start_core(data)
            if self.model_dir is None:
                cause = self.teach_and_learn(watcher)
                if cause:
                    print(f"lfd eval: teaching failed: {cause}", file=sys.stderr)
                    return 1
            for i in range(self.trials):
                seed = opt.seed + i
                self.progress(f"trial {i + 1}/{self.trials} (seed {seed})")
                self.results.append(self.trial(watcher, seed))
                self.write_results()
                self.print_row(self.results[-1])
        finally:
            watcher.close()
            stop_all(list(self.children.values()), grace_s=10)
            self.children.clear()
            anchor.close()
        self.print_table()
        return 0

    def trial(self, watcher: Watcher, seed: int) -> dict:
        t0 = time.monotonic()
        self.summary = {"seated": False}
        with watcher.lock:
            watcher.force_log.clear()
            watcher.last_truth = None
            watcher.transport = None
        ok, cause = self.reproduce(watcher, seed, layout="eval", sensor_noise="true")
        time.sleep(0.5)  # the released block settles; truth arrives
        self.evaluate(watcher)
        seated = bool(self.summary.get("seated"))
        if ok and not seated:
            cause = (f"block not seated: {self.summary.get('height_error_mm')} mm from the "
                     f"seated height, {self.summary.get('alignment_error_mm')} mm off")
        return {"seed": seed, "success": ok and seated, "seated": seated,
                "peak_force_n": self.summary.get("peak_force_n"),
                "alignment_error_mm": self.summary.get("alignment_error_mm"),
                "pre_insert": self.summary.get("pre_insert", {}),
                "transport_path": self.summary.get("transport_path"),
                "transport_reason": self.summary.get("transport_reason", ""),
                "transport_detail": self.summary.get("transport_detail", {}),
                "obstacle": self.summary.get("obstacle"),
                "time_s": round(time.monotonic() - t0, 1), "cause": "" if ok and seated else cause}

    def success_rate(self) -> float:
        return sum(r["success"] for r in self.results) / len(self.results) if self.results else 0.0

    def write_results(self) -> None:
        path = self.opt.out / "results.json"
        taught_by = f"model {self.model_dir}" if self.model_dir else self.opt.teacher
        opt = self.opt
        path.write_text(json.dumps({"trials": self.results, "success_rate": self.success_rate(),
                                    "n_trials": len(self.results), "taught_by": taught_by,
                                    "scene": opt.scene, "skill": opt.skill,
                                    "transport": opt.transport}, indent=1))

    @staticmethod
    def print_row(r: dict) -> None:
        force = "-" if r["peak_force_n"] is None else f"{r['peak_force_n']:.1f}"
        align = "-" if r["alignment_error_mm"] is None else f"{r['alignment_error_mm']:.2f}"
        print(f"  seed {r['seed']:4d}  {'seated' if r['success'] else 'FAILED':7s} "
              f"peak {force:>5s} N  align {align:>5s} mm  {r['time_s']:6.1f} s  "
              f"transport {transport_text(r)}  {r['cause']}", flush=True)

    def print_table(self) -> None:
        n = len(self.results)
        ok = [r for r in self.results if r["success"]]
        forces = [r["peak_force_n"] for r in ok if r["peak_force_n"] is not None]
        # "before press": what alignment left (truth, B's frame): x, y (mm) and yaw (deg).
        # carry: the world check's clearance of the plan that ran, its length and time;
        # wall: ground-truth contact time with the obstacle and the nearest approach to it.
        print(f"\n{'seed':>6s} {'result':8s} {'peak N':>7s} {'align mm':>9s} "
              f"{'before press x/y mm, yaw deg':>29s} {'carry clear/len mm, s':>22s} "
              f"{'wall contact s/clear mm':>24s} {'time s':>7s} {'transport':12s}  cause")
        for r in self.results:
            force = "-" if r["peak_force_n"] is None else f"{r['peak_force_n']:.1f}"
            align = "-" if r["alignment_error_mm"] is None else f"{r['alignment_error_mm']:.2f}"
            pre = r.get("pre_insert") or {}
            before = (f"{pre['x_mm']:+6.2f} {pre['y_mm']:+6.2f} {pre['yaw_deg']:+6.2f}"
                      if pre else "-")
            path = (r.get("transport_path") or "-") + ("*" if out_of_range(r) else "")
            print(f"{r['seed']:6d} {'seated' if r['success'] else 'failed':8s} {force:>7s} "
                  f"{align:>9s} {before:>29s} {carry_text(r):>22s} {wall_text(r):>24s} "
                  f"{r['time_s']:7.1f} {path:12s}  {r['cause']}")
        fallbacks = [r for r in self.results if r.get("transport_path") != "learned"]
        if fallbacks:
            print(f"\ntransport not on the learned trajectory in {len(fallbacks)}/{n}: "
                  + "; ".join(f"seed {r['seed']}: {transport_text(r)}" for r in fallbacks))
        outside = [r for r in self.results if out_of_range(r)]
        if outside:  # counted apart: the skill was asked for more than it was shown
            seated_out = sum(r["success"] for r in outside)
            print(f"\n* out of the demonstrated range in {len(outside)}/{n} trials "
                  f"(seated {seated_out}): " + ", ".join(str(r["seed"]) for r in outside)
                  + f"; within it: seated {len(ok) - seated_out}/{n - len(outside)}")
        touched = [r for r in self.results if wall_contact_s(r)]
        if any(r.get("obstacle") is not None for r in self.results):
            print(f"\nobstacle touched in {len(touched)}/{n} trials"
                  + (": " + ", ".join(str(r["seed"]) for r in touched) if touched else ""))
        over = overpass_text(self.results)
        if over:
            print(f"\n{over}")
        forces_sorted = sorted(forces)
        p95 = forces_sorted[min(len(forces_sorted) - 1, int(0.95 * len(forces_sorted)))] \
            if forces else None
        print(f"\nsuccess rate {len(ok)}/{n} = {self.success_rate():.0%}"
              + (f"; peak force in successful trials max {max(forces):.1f} N, "
                 f"p95 {p95:.1f} N, mean {sum(forces) / len(forces):.1f} N" if forces else ""))
        print(f"results in {self.opt.out / 'results.json'}")


def out_of_range(r: dict) -> bool:
    """Whether the trial's layout lay outside what the demonstrations covered."""
    return bool((r.get("transport_detail") or {}).get("out_of_range"))


def wall_contact_s(r: dict) -> float:
    """Seconds (sim time, ground truth) the robot or a block touched the obstacle."""
    o = r.get("obstacle") or {}
    return sum(o.get("contact_samples", {}).values()) * o.get("sample_s", 0.0)


def carry_text(r: dict) -> str:
    """The carry's clearance (world check), length (mm) and time (s), or "-"."""
    d = r.get("transport_detail") or {}
    if "move_s" not in d:
        return "-"
    clear = d.get("min_clearance_mm")
    return (f"{'-' if clear is None else f'{clear:.0f}'}/{d.get('path_length_mm', 0):.0f}, "
            f"{d['move_s']:.1f}")


def overpass_text(results: list[dict]) -> str:
    """How high the learned carries passed over the obstacle (the plan, as the executor
    measured it) against the clearance the demonstrations kept, and how many were raised
    to keep it; "" when no learned carry passed over one."""
    details = [r.get("transport_detail") or {} for r in results]
    heights = sorted(d["obstacle_clearance_mm"] for d in details if "obstacle_clearance_mm" in d)
    if not heights:
        return ""
    demo = sorted({d["demo_clearance_mm"] for d in details if "demo_clearance_mm" in d})
    raised = sum(1 for d in details if d.get("raised_mm"))
    capped = sum(1 for d in details if d.get("raise_capped"))
    failed = sum(1 for d in details if d.get("clearance_raise_failed"))
    demo_text = (f"the demonstrations kept {'/'.join(f'{v:.0f}' for v in demo)} mm"
                 if demo else "no demonstrated clearance known")
    return (f"learned carries over the obstacle: {len(heights)}, passing {heights[0]:.0f} mm "
            f"over it at least (median {heights[len(heights) // 2]:.0f} mm); {demo_text}; "
            f"raised to keep it in {raised} (capped {capped}, raise failed {failed})")


def wall_text(r: dict) -> str:
    """Contact time with the obstacle (s) and the nearest approach (mm), or "-"."""
    o = r.get("obstacle")
    if o is None:
        return "-"
    clear = o.get("min_clearance_mm")
    return f"{wall_contact_s(r):.2f}/{'-' if clear is None else f'{clear:.0f}'}"


def transport_text(r: dict) -> str:
    """A trial's transport path and, for the fallback, why (e.g. "min_jerk (no learned
    trajectory received)"); "-" when no transport ran."""
    path = r.get("transport_path")
    if not path:
        return f"- ({r.get('transport_reason') or 'no transport result received'})"
    return path if path == "learned" else f"{path} ({r.get('transport_reason', '')})"


def cmd_eval(args: argparse.Namespace) -> int:
    exit_on_sigterm()  # a killed run still stops the nodes it started
    if args.trials < 1:
        print("lfd eval: --trials must be at least 1", file=sys.stderr)
        return 2
    opt = DemoOptions(out=Path(args.out), demos=args.demos, seed=args.seed, fast=not args.real_time,
                      port=run_port(args.port), timeout_s=args.timeout, video=args.video,
                      teacher=args.teacher.replace("-", "_"), scene=args.scene,
                      skill=args.skill, transport=args.transport.replace("-", "_"),
                      teach_layouts=args.teach_layouts)
    return Eval(opt, args.trials, Path(args.model) if args.model else None).run()


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="seeded reproduction trials with randomised layouts",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=30, help="number of trials (default 30)")
    p.add_argument("--seed", type=int, default=7, help="seed of the first trial (then +1 each)")
    p.add_argument("--out", default="lfd-eval-out", help="results directory")
    p.add_argument("--model", default="", help="a learner data directory to reuse (skip teaching)")
    p.add_argument("--demos", type=int, default=3, help="demonstrations when teaching")
    p.add_argument("--port", type=int, default=0, help="bus port (default 7447, or a free one)")
    p.add_argument("--timeout", type=float, default=300.0, help="give up a trial after S seconds")
    p.add_argument("--real-time", action="store_true", help="simulate at real time (default: fast)")
    p.add_argument("--video", action="store_true", help="write trial-SEED.mp4 for each trial")
    p.add_argument("--teacher", choices=TEACHER_CHOICES, default="human",
                   help="who teaches when there is no --model: human (the default) or "
                        "robot-inverse (a test tool)")
    add_run_flags(p)
    p.set_defaults(func=cmd_eval)
