"""Benchmark: GMR of a 100-point trajectory, ours against the `gmr` package, and EM fit time.

    .venv/bin/python bench/gmr.py [--quick]

For K = 1, 5, 10, 20 states over D = 8 variables (t and 7 joints) one model is fitted to
five synthetic demonstrations and then regressed at 100 times by

* ours, mean + exact mixture covariance (the default), mean + eq. 5.8 covariance, mean only;
* `gmr` (A. Fabisch), on the very same priors, means and covariances: its per-query
  ``condition()`` + ``to_mvn()`` loop (the way to get covariances from it) and its batch,
  mean-only ``predict()``.

The thesis' reported GMR times (3.9 ms at K = 1, 23 ms at K = 20; Fig. 5.15, Core
i5-6600) are printed as reference lines; they are a different machine and code.

BLAS runs single-threaded (threadpoolctl) for both sides: the matrices are tiny, threads
only add noise. Prints a table and writes bench/results/gmr.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

# This file is called gmr.py: drop its own directory from the path, or `import gmr` would
# import this script instead of the package it is measured against.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

from bench import timing  # noqa: E402
from services.learner.gmm import fit_gmm  # noqa: E402
from services.learner.gmr import GMR  # noqa: E402
from services.learner.resample import DemoArrays, stack  # noqa: E402

KS = (1, 5, 10, 20)
D = 8
N_QUERY = 100
THESIS_MS = {1: 3.9, 20: 23.0}
RESULTS = Path(__file__).resolve().parent / "results" / "gmr.json"


def synthetic_demos(n_demos: int = 5, n_samples: int = 300, seed: int = 0) -> list[DemoArrays]:
    """Smooth 7-joint motions with per-demo variation and sensor noise."""
    rng = np.random.default_rng(seed)
    amp = rng.normal(size=(7, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(7, 3))
    out = []
    for m in range(n_demos):
        dur = 3.0 + rng.uniform(-0.5, 0.5)
        t = np.linspace(0.0, dur, n_samples)
        u = t / dur
        q = np.zeros((n_samples, 7))
        for h in range(3):
            q += 0.4 * amp[:, h] * (1 + 0.05 * rng.normal(size=7)) * np.sin(
                (h + 1) * np.pi * u[:, None] + phase[:, h])
        q += 0.002 * rng.normal(size=q.shape)
        out.append(DemoArrays(f"synthetic{m}", t, q, tuple(f"right_j{j}" for j in range(7))))
    return out


def _med(row: dict[str, Any], key: str) -> float:
    return float(row[key]["median_s"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter timing loops")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    target, repeats = (0.05, 5) if args.quick else (0.3, 7)

    try:
        import gmr as gmr_pkg
        from gmr import GMM as PeerGMM
    except ImportError:
        # A benchmark is a ratio against its peer: ours alone would pass for a comparison.
        print("error: the `gmr` package (the peer) is not importable; install the bench extra "
              "(pip install -e '.[bench]') — refusing to report ours alone", file=sys.stderr)
        return 2
    peer_version = getattr(gmr_pkg, "__version__", "?")

    demos = synthetic_demos()
    stacked = stack(demos, 100)
    t_query = np.linspace(0.0, 1.0, N_QUERY)
    rows, fits = [], {}
    with threadpool_limits(limits=1):
        blas = timing.blas()
        for k in KS:
            fit_times = []
            for _ in range(3 if args.quick else 5):
                t0 = time.perf_counter()
                params = fit_gmm(stacked.data, stacked.variables, k, seed=0)
                fit_times.append(time.perf_counter() - t0)
            fits[k] = {"median_s": float(np.median(fit_times)), "best_s": float(min(fit_times)),
                       "n_iter": params.fit.n_iter, "converged": params.fit.converged}

            t0 = time.perf_counter()
            ours = GMR.from_params(params)
            build_s = time.perf_counter() - t0
            row: dict[str, Any] = {"K": k, "D": D, "n_query": N_QUERY, "build_s": build_s}
            fns: dict[str, Callable[[], object]] = {
                "ours_mean_cov": lambda g=ours: g.predict(t_query),
                "ours_mean_cov_thesis": lambda g=ours: g.predict(t_query, thesis_covariance=True),
                "ours_mean_only": lambda g=ours: g.predict(t_query, covariance=False),
            }
            peer = PeerGMM(n_components=k, priors=params.priors, means=params.means,
                           covariances=params.covariances)
            x_col = t_query[:, None]

            def loop(peer=peer, x_col=x_col):
                mu = np.empty((N_QUERY, D - 1))
                cov = np.empty((N_QUERY, D - 1, D - 1))
                for n in range(N_QUERY):
                    mvn = peer.condition([0], x_col[n]).to_mvn()
                    mu[n], cov[n] = mvn.mean, mvn.covariance
                return mu, cov

            fns["gmr_condition_loop"] = loop
            fns["gmr_predict_mean_only"] = lambda p=peer, x=x_col: p.predict([0], x)
            row.update(timing.timed(fns, target_s=target, repeats=repeats))
            # Same model, same answers (a benchmark of two different things is no use).
            mu_ours, cov_ours = ours.predict(t_query)
            mu_peer, cov_peer = loop()
            row["max_abs_diff_mean"] = float(np.abs(mu_ours - mu_peer).max())
            row["max_abs_diff_cov"] = float(np.abs(cov_ours - cov_peer).max())
            row["max_abs_diff_predict"] = float(
                np.abs(mu_ours - peer.predict([0], x_col)).max())
            ours_s = _med(row, "ours_mean_cov")
            row["speedup_vs_condition_loop"] = _med(row, "gmr_condition_loop") / ours_s
            row["speedup_vs_predict"] = _med(row, "gmr_predict_mean_only") / ours_s
            rows.append(row)

    def ms(r: dict[str, Any], key: str) -> str:
        v = r.get(key)
        return f"{v['median_s'] * 1e3:10.3f}" if isinstance(v, dict) else f"{'-':>10}"

    print(f"GMR of a {N_QUERY}-point trajectory, D = {D} (t + 7 joints); median ms per call, "
          "single-threaded BLAS")
    head = (f"{'K':>3} {'ours m+cov':>10} {'ours m+5.8':>10} {'ours mean':>10} "
            f"{'gmr loop':>10} {'gmr pred':>10} {'x loop':>8} {'x pred':>7} {'thesis':>7}")
    print(head)
    print("-" * len(head))
    for r in rows:
        k = int(r["K"])
        cols = [ms(r, key) for key in ("ours_mean_cov", "ours_mean_cov_thesis", "ours_mean_only",
                                       "gmr_condition_loop", "gmr_predict_mean_only")]
        sl, sp, th = r.get("speedup_vs_condition_loop"), r.get("speedup_vs_predict"), THESIS_MS.get(k)
        cols.append(f"{sl:8.0f}" if sl else f"{'-':>8}")
        cols.append(f"{sp:7.1f}" if sp else f"{'-':>7}")
        cols.append(f"{th:7.1f}" if th else f"{'':>7}")
        print(f"{k:>3} " + " ".join(cols))
    print("x loop / x pred: how many times faster ours (mean + covariance) is than gmr's "
          "conditioning loop / its mean-only predict. thesis: the thesis' GMR time (ms).")
    print()
    print(f"EM fit (k-means init, sklearn), {len(demos)} demos x 100 points = "
          f"{stacked.data.shape[0]} rows:")
    for k, f in fits.items():
        print(f"  K = {k:>2}: {f['median_s'] * 1e3:8.1f} ms median, {f['n_iter']} EM steps, "
              f"{'converged' if f['converged'] else 'not converged'}")

    k20 = next(r for r in rows if r["K"] == 20)
    checks = {"ours_K20_under_0.5ms": _med(k20, "ours_mean_cov") < 5e-4}
    checks["100x_vs_condition_loop_all_K"] = all(
        float(r["speedup_vs_condition_loop"]) >= 100 for r in rows)
    checks["2x_vs_predict_all_K"] = all(float(r["speedup_vs_predict"]) >= 2 for r in rows)
    checks["same_answers"] = all(
        float(r["max_abs_diff_mean"]) < 1e-8 and float(r["max_abs_diff_cov"]) < 1e-8
        for r in rows)
    print()
    for name, ok in checks.items():
        print(f"  {'PASS' if ok else 'FAIL'}  {name}")
    print(f"BLAS: {blas} (limited to 1 thread during the run)")

    result = {
        "benchmark": "gmr",
        "when": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": timing.machine(),
        "blas": blas,
        "blas_threads_during_run": 1,
        "peer": {"name": "gmr", "version": peer_version} if peer_version else None,
        "thesis_reference_ms": THESIS_MS,
        "gmr": rows,
        "em_fit": {"rows": int(stacked.data.shape[0]), "demos": len(demos), "by_K": fits},
        "checks": checks,
    }
    return timing.write_result(args.out, result)


if __name__ == "__main__":
    raise SystemExit(main())
