"""IK speed and accuracy: ours (services.executor.ik) against scipy.optimize.least_squares.

Both solve the same targets in the same run, from the same seeds (the neutral posture first,
then the same deterministic restarts), with the same residual (position, and orientation as
a rotation vector weighted like ours) and the same analytic Jacobian; scipy uses its bounded
trust-region solver ("trf") with the joint limits as bounds. Every answer is checked with the
reference FK (protocol.baxter.forward_kinematics): success = within 2 mm and 1 degree.

Target sets:
  workspace_down  exactly-down poses around the working posture (random arm joints +-0.5 rad
                  around NEUTRAL_DOWN_RIGHT, wrist solved down at a random yaw)
  random_pose     hand poses of random in-limit configurations pointing within 30 deg of down
  position_only   hand positions of random in-limit configurations
  unreachable     down targets that cannot be reached (time to refuse)

Run:  .venv/bin/python bench/ik_speed.py [--n 150] [--seed 7]
Prints a table and writes bench/results/ik_speed.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol import kinematics  # noqa: E402
from protocol.baxter import LOWER, UPPER, forward_kinematics  # noqa: E402
from services.executor import ik  # noqa: E402

ARM = "right"
POS_OK = 2e-3
ORI_OK = math.radians(1.0)


def _workspace_down(n: int, rng: np.random.Generator) -> list[dict]:
    base = ik.neutral_down(ARM)
    out: list[dict] = []
    while len(out) < n:
        q = base.copy()
        q[:4] = np.clip(base[:4] + rng.uniform(-0.5, 0.5, 4), LOWER[:4], UPPER[:4])
        w = ik.solve_wrist_down(ARM, q, rng.uniform(-math.pi, math.pi))
        if w.ok:
            t = forward_kinematics(ARM, w.q)
            out.append({"p": t[:3, 3], "R": kinematics.down_rotation(kinematics.hand_yaw(t[:3, :3]))})
    return out


def _random_pose(n: int, rng: np.random.Generator) -> list[dict]:
    out: list[dict] = []
    while len(out) < n:
        t = forward_kinematics(ARM, rng.uniform(LOWER, UPPER))
        if math.degrees(kinematics.down_angle(t[:3, :3])) < 30.0:
            out.append({"p": t[:3, 3], "R": t[:3, :3]})
    return out


def _position_only(n: int, rng: np.random.Generator) -> list[dict]:
    return [{"p": forward_kinematics(ARM, rng.uniform(LOWER, UPPER))[:3, 3], "R": None}
            for _ in range(n)]


def _unreachable() -> list[dict]:
    pts = [(2.0, -1.0, 0.0), (0.0, -0.22, 2.0), (0.90, -0.20, -0.15), (0.85, -0.60, -0.15),
           (0.95, 0.0, 0.0)]
    return [{"p": np.array(p), "R": kinematics.down_rotation(0.0)} for p in pts]


def _errors(q: np.ndarray, tgt: dict) -> tuple[float, float]:
    t = forward_kinematics(ARM, q)
    pe = float(np.linalg.norm(t[:3, 3] - tgt["p"]))
    oe = 0.0 if tgt["R"] is None else float(np.linalg.norm(
        kinematics.rotation_log(tgt["R"] @ t[:3, :3].T)))
    return pe, oe


def _ours(tgt: dict) -> np.ndarray | None:
    if tgt["R"] is None:
        r = ik.solve_position(ARM, tgt["p"])
    else:
        r = ik.solve_pose(ARM, tgt["p"], tgt["R"])
    return r.q if r.ok else None


def _scipy(tgt: dict) -> np.ndarray | None:
    cfg = ik.DEFAULT_CONFIG
    w = cfg.orientation_weight
    p_t, r_t = tgt["p"], tgt["R"]
    rows = 3 if r_t is None else 6

    def fun(q: np.ndarray) -> np.ndarray:
        hand = kinematics.fk_hand(ARM, q)
        e = p_t - hand[:3, 3]
        if r_t is None:
            return e
        return np.concatenate([e, w * kinematics.rotation_log(r_t @ hand[:3, :3].T)])

    def jac(q: np.ndarray) -> np.ndarray:
        j = -kinematics.jacobian(kinematics.fk_all(ARM, q))[:rows]
        if rows == 6:
            j[3:] *= w
        return j

    # Same seeds as ours: seed (neutral), rest (same here), then the same random restarts.
    # The reach-sphere test is ours; give scipy the same early exit so refusals compare fairly.
    if np.linalg.norm(p_t - kinematics.chain(ARM).shoulder) > kinematics.chain(ARM).max_reach:
        return None
    seed = ik.neutral_down(ARM)
    for q0 in ik._seeds(seed, seed, np.ones(7, bool), cfg):
        sol = least_squares(fun, np.clip(q0, LOWER, UPPER), jac=jac, bounds=(LOWER, UPPER),
                            method="trf", xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=200)
        pe, oe = _errors(sol.x, tgt)
        if pe <= cfg.tol_position and oe <= cfg.tol_orientation:
            return sol.x
    return None


def _run(method, targets: list[dict]) -> dict:
    times, cpu, pes, oes, ok = [], [], [], [], 0
    for tgt in targets:
        t0, c0 = time.perf_counter(), time.process_time()
        q = method(tgt)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if q is None:
            continue
        pe, oe = _errors(q, tgt)
        if pe <= POS_OK and oe <= ORI_OK and np.all(q >= LOWER) and np.all(q <= UPPER):
            ok += 1
            pes.append(pe)
            oes.append(oe)
    ms = np.array(times) * 1e3
    return {
        "n": len(targets), "solved": ok, "success_rate": ok / len(targets),
        "median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
        "max_ms": float(ms.max()), "mean_ms": float(ms.mean()),
        # CPU time of this process: less disturbed than wall time when the machine is shared.
        "median_cpu_ms": float(np.median(cpu) * 1e3),
        "p90_cpu_ms": float(np.percentile(cpu, 90) * 1e3),
        "median_pos_err_mm": float(np.median(pes) * 1e3) if pes else None,
        "max_pos_err_mm": float(np.max(pes) * 1e3) if pes else None,
        "max_ori_err_deg": float(math.degrees(np.max(oes))) if oes else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=150, help="targets per set")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "ik_speed.json"))
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    sets = {
        "workspace_down": _workspace_down(args.n, rng),
        "random_pose": _random_pose(args.n, rng),
        "position_only": _position_only(args.n, rng),
        "unreachable": _unreachable(),
    }
    # Warm up both (imports, caches) so the first target does not pay for them.
    _ours(sets["workspace_down"][0])
    _scipy(sets["workspace_down"][0])
    results: dict[str, dict] = {}
    for name, targets in sets.items():
        results[name] = {"ours": _run(_ours, targets), "scipy_least_squares": _run(_scipy,
                                                                                    targets)}
    header = (f"{'set':<15} {'solver':<20} {'ok':>9} {'median ms':>10} {'p90 ms':>8} "
              f"{'max ms':>8} {'cpu med':>8} {'cpu p90':>8} {'max mm':>7} {'max deg':>8}")
    print(header)
    print("-" * len(header))
    for name, per in results.items():
        for solver, r in per.items():
            mm = "-" if r["max_pos_err_mm"] is None else f"{r['max_pos_err_mm']:.3f}"
            deg = "-" if r["max_ori_err_deg"] is None else f"{r['max_ori_err_deg']:.3f}"
            print(f"{name:<15} {solver:<20} {r['solved']:>4}/{r['n']:<4} "
                  f"{r['median_ms']:>10.2f} {r['p90_ms']:>8.2f} {r['max_ms']:>8.1f} "
                  f"{r['median_cpu_ms']:>8.2f} {r['p90_cpu_ms']:>8.2f} {mm:>7} {deg:>8}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "benchmark": "ik_speed", "arm": ARM, "targets_per_set": args.n, "seed": args.seed,
        "success": "within 2 mm and 1 deg by the reference FK, joints within limits",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "load_avg": os.getloadavg() if hasattr(os, "getloadavg") else None},
        "results": results,
    }
    out.write_text(json.dumps(doc, indent=2))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
