"""Benchmark: one TP-GMR reproduction (100 points, K = 5 states, P = 2 frames) against the
joint-space GMR and against the `gmr` package's predict, on the same model size.

    .venv/bin/python bench/tpgmr.py [--quick]

Five synthetic carries are made in joint space (S0, S1, E0, E1 moving, the wrist still),
their hand paths come from forward kinematics (``protocol.kinematics.fk_hand``), and the
grasp and place frames sit where each path starts and ends, turned by a seeded yaw. On
those demonstrations, with K = 5:

* ``tp``: ``TPGMM.reproduce`` for a new layout, the default order (GMR of each frame's
  view, moved into the new frames, product at every time step), mean and covariance;
* ``tp states``: the other order (product of the frames' Gaussians per state, a GMR built
  on it, then its prediction), mean and covariance;
* ``joint``: ``services.learner.gmr.GMR.predict`` on the joint-space GMM over
  ``[t, S0, S1, E0, E1]`` (4-D output), mean and covariance, the model built once;
* ``gmr predict``: the `gmr` package's (A. Fabisch) batch, mean-only ``GMM.predict`` on the
  same joint-space model, and on the base-frame GMM of ``tp states`` (t + x, y, z).

A reproduction is run in batches of several calls; the per-call time of each batch is one
sample, and median and p90 are over the samples. Batches of the different functions are
interleaved so a load change on the shared machine hits all alike. The `gmr` package is the
peer: if it is missing, the benchmark says so and fails (issue #23). BLAS runs single-
threaded. Prints a table and writes bench/results/tpgmr.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

# bench/gmr.py sits next to this file: drop this directory from the path, or `import gmr`
# would import that script instead of the package measured against.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

from bench import timing  # noqa: E402
from protocol.kinematics import fk_hand  # noqa: E402
from services.learner.gmm import fit_gmm  # noqa: E402
from services.learner.gmr import GMR  # noqa: E402
from services.learner.tpgmm import Frame, TPDemo, fit_tpgmm  # noqa: E402

K = 5
N_QUERY = 100
N_DEMOS = 5
ARM = "right"
MOVING = (0, 1, 2, 3)  # S0, S1, E0, E1: the joints the learned carry moves
RESULTS = Path(__file__).resolve().parent / "results" / "tpgmr.json"


def synthetic_demos(seed: int = 0) -> tuple[list[TPDemo], np.ndarray]:
    """Carries between seeded joint configurations with a lift on S1; the TP demonstrations
    (hand path from FK, frames at its ends) and the joint rows ``[t, q_S0 .. q_E1]``."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, 100)
    blend = 3 * s**2 - 2 * s**3
    home = np.array([0.0, -0.5, 0.0, 1.2, 0.0, 0.9, 0.0])
    tp_demos, joint_rows = [], []
    for m in range(N_DEMOS):
        q0 = home.copy()
        q1 = home.copy()
        q0[list(MOVING)] += rng.uniform(-0.15, 0.15, 4) + [0.35, 0, 0, 0]
        q1[list(MOVING)] += rng.uniform(-0.15, 0.15, 4) - [0.35, 0, 0, 0]
        q = q0 + blend[:, None] * (q1 - q0)
        q[:, 1] -= 0.3 * np.sin(np.pi * s)  # S1 up and down: the lift
        q[:, list(MOVING)] += 0.002 * rng.normal(size=(s.size, 4))
        hand = fk_hand(ARM, q)[:, :3, 3]
        frames = (Frame.planar(hand[0], rng.uniform(-0.3, 0.3)),
                  Frame.planar(hand[-1], rng.uniform(-0.3, 0.3)))
        tp_demos.append(TPDemo(f"synthetic{m}", s, hand, frames))
        joint_rows.append(np.column_stack([s, q[:, list(MOVING)]]))
    return tp_demos, np.concatenate(joint_rows)


LABELS = {
    "tp": "tp (frames order), mean+cov",
    "tp_states": "tp (states order), mean+cov",
    "joint_gmr": "joint-space GMR, mean+cov",
    "gmr_predict_joint": "gmr predict, joint model",
    "gmr_predict_tp_product": "gmr predict, tp state product",
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter timing loops")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args()
    target, samples = (0.02, 15) if args.quick else (0.05, 41)

    try:
        import gmr as gmr_pkg
        from gmr import GMM as PeerGMM
    except ImportError:
        print("error: the `gmr` package (the peer) is not importable; install the bench extra "
              "(pip install -e '.[bench]') — refusing to report ours alone", file=sys.stderr)
        return 2
    peer_version = getattr(gmr_pkg, "__version__", "?")

    tp_demos, joint_rows = synthetic_demos()
    t_query = np.linspace(0.0, 1.0, N_QUERY)
    with threadpool_limits(limits=1):
        blas = timing.blas()
        tp = fit_tpgmm(tp_demos, K, seed=0)
        joint_params = fit_gmm(joint_rows, ("t", "S0", "S1", "E0", "E1"), K, seed=0)
        joint = GMR.from_params(joint_params)
        # A new layout: both blocks moved 10 cm and turned, beyond the demonstrated spread.
        grasp, place = tp_demos[0].frames
        new_frames = (Frame.planar(grasp.origin + [0.1, 0.0, 0.0], 0.4),
                      Frame.planar(place.origin + [0.0, -0.1, 0.0], -0.4))
        peer_joint = PeerGMM(n_components=K, priors=joint_params.priors,
                             means=joint_params.means, covariances=joint_params.covariances)
        product = tp.product(new_frames)
        peer_product = PeerGMM(n_components=K, priors=product[0], means=product[1],
                               covariances=product[2])
        x_col = t_query[:, None]
        fns: dict[str, Callable[[], object]] = {
            "tp": lambda: tp.reproduce(new_frames, t_query),
            "tp_states": lambda: tp.reproduce(new_frames, t_query, method="states"),
            "joint_gmr": lambda: joint.predict(t_query),
            "gmr_predict_joint": lambda: peer_joint.predict([0], x_col),
            "gmr_predict_tp_product": lambda: peer_product.predict([0], x_col),
        }
        times = timing.timed(fns, target_s=target, repeats=samples)

        # Same model, same answers: a comparison of two different computations is no use.
        diffs = {
            "joint_mean_vs_gmr": float(np.abs(
                joint.predict(t_query, covariance=False)[0] - peer_joint.predict([0], x_col)
            ).max()),
            "tp_states_mean_vs_gmr": float(np.abs(
                tp.reproduce(new_frames, t_query, method="states")[0]
                - peer_product.predict([0], x_col)).max()),
        }

    tp_med, tp_p90 = times["tp"]["median_s"], times["tp"]["p90_s"]
    ratios = {f"tp_over_{name}": {"median": tp_med / times[name]["median_s"],
                                  "p90": tp_p90 / times[name]["p90_s"]}
              for name in fns if name != "tp"}

    print(f"One reproduction of {N_QUERY} points, K = {K} states; TP: P = 2 frames, 3-D hand "
          f"path; joint: 4-D joint output. Per call, single-threaded BLAS, {samples} samples.")
    head = f"{'':32} {'median ms':>10} {'p90 ms':>10} {'tp / this (median, p90)':>25}"
    print(head)
    print("-" * len(head))
    for name, label in LABELS.items():
        r = times[name]
        ratio = (f"{ratios[f'tp_over_{name}']['median']:11.2f} "
                 f"{ratios[f'tp_over_{name}']['p90']:11.2f}") if name != "tp" else f"{'':>25}"
        print(f"{label:32} {r['median_s'] * 1e3:10.3f} {r['p90_s'] * 1e3:10.3f} {ratio:>25}")
    print("gmr predict: mean only (its batch predict has no covariance); ours give both.")

    checks = {
        "same_answers_as_gmr": max(diffs.values()) < 1e-8,
        "tp_reproduction_under_1ms": tp_med < 1e-3,
    }
    print()
    for name, ok in checks.items():
        print(f"  {'PASS' if ok else 'FAIL'}  {name}")
    print(f"max |ours - gmr| mean: {diffs}")
    print(f"BLAS: {blas} (limited to 1 thread during the run)")

    result = {
        "benchmark": "tpgmr",
        "when": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": timing.machine(),
        "blas": blas,
        "blas_threads_during_run": 1,
        "peer": {"name": "gmr", "version": peer_version},
        "setup": {"K": K, "P": 2, "n_query": N_QUERY, "n_demos": N_DEMOS,
                  "tp_model_dim": 1 + 3 * 2, "joint_model_dim": 1 + len(MOVING),
                  "tp_fit_iterations": tp.params.fit.n_iter,
                  "joint_fit_iterations": joint_params.fit.n_iter},
        "times": times,
        "ratios": ratios,
        "max_abs_diff": diffs,
        "checks": checks,
    }
    return timing.write_result(args.out, result)


if __name__ == "__main__":
    raise SystemExit(main())
