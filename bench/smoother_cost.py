"""Per-frame cost of the Holt smoother on a 25-joint skeleton, against peers in the same run.

Rows:
- ``HoltFilter.update`` (every joint tracked: the fast path), with and without ``out=``;
- ``HoltFilter.update`` with one joint untracked (the masked path);
- ``HoltFilter.forecast``;
- the peer: a plain-Python transcription of eq. 4.11-4.12, one scalar at a time (75 per frame);
- ``holt_series`` on a whole recording, amortised per frame.

Prints a table and writes ``bench/results/smoother_cost.json``. Run:
``.venv/bin/python bench/smoother_cost.py [--frames N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.kinect import N_JOINTS, NOT_TRACKED, TRACKED  # noqa: E402
from services.smoother.holt import HoltFilter, holt_series  # noqa: E402

TARGET_US = 10.0


class ScalarHolt:
    """The peer: eq. 4.11-4.12 per joint and axis in plain Python, as a per-scalar port of the
    thesis' C++ filter would run (no missing-data handling)."""

    def __init__(self, n: int, alpha: float = 0.3, gamma: float = 0.85) -> None:
        self.a, self.g = alpha, gamma
        self.s = [0.0] * n
        self.b = [0.0] * n
        self.count = 0

    def update(self, y: list[float]) -> list[float]:
        a, g, s, b = self.a, self.g, self.s, self.b
        if self.count == 0:
            s[:] = y
        elif self.count == 1:
            for i, v in enumerate(y):
                b[i] = v - s[i]
                s[i] = v
        else:
            for i, v in enumerate(y):
                prev = s[i]
                s[i] = a * v + (1.0 - a) * (prev + b[i])
                b[i] = g * (s[i] - prev) + (1.0 - g) * b[i]
        self.count += 1
        return s


def _time_per_frame(run: Callable[[], None], frames: int, repeats: int) -> list[float]:
    """µs per frame for each repeat (each repeat runs ``frames`` frames)."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        out.append((time.perf_counter() - t0) / frames * 1e6)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000, help="frames per repeat")
    ap.add_argument("--repeats", type=int, default=7, help="repeats (median reported)")
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" / "smoother_cost.json"))
    args = ap.parse_args(argv)
    n, reps = args.frames, args.repeats
    rng = np.random.default_rng(0)
    ys = np.cumsum(rng.normal(scale=0.003, size=(n, N_JOINTS, 3)), axis=0) + 1.0
    ts = np.arange(n) / 30.0
    tracked = np.full(N_JOINTS, TRACKED, dtype=np.int8)
    one_lost = tracked.copy()
    one_lost[7] = NOT_TRACKED
    out = np.empty((N_JOINTS, 3))
    ys_list = [ys[i].ravel().tolist() for i in range(n)]

    def filt_copy() -> None:
        f = HoltFilter()
        for i in range(n):
            f.update(ts[i], ys[i], tracked)

    def filt_out() -> None:
        f = HoltFilter()
        for i in range(n):
            f.update(ts[i], ys[i], tracked, out=out)

    def filt_masked() -> None:
        f = HoltFilter()
        for i in range(n):
            f.update(ts[i], ys[i], one_lost, out=out)

    # Per-joint factors, as `lfd run smoother --params tuned.json` runs them.
    alphas = np.linspace(0.3, 0.8, N_JOINTS)
    gammas = np.linspace(0.6, 0.95, N_JOINTS)

    def filt_per_joint() -> None:
        f = HoltFilter(alpha=alphas, gamma=gammas)
        for i in range(n):
            f.update(ts[i], ys[i], tracked, out=out)

    def filt_per_joint_masked() -> None:
        f = HoltFilter(alpha=alphas, gamma=gammas)
        for i in range(n):
            f.update(ts[i], ys[i], one_lost, out=out)

    warm = HoltFilter()
    for i in range(3):
        warm.update(ts[i], ys[i], tracked)

    def forecast() -> None:
        for _ in range(n):
            warm.forecast(2.0)

    def scalar() -> None:
        f = ScalarHolt(3 * N_JOINTS)
        for i in range(n):
            f.update(ys_list[i])

    def series() -> None:
        holt_series(ys, 0.3, 0.85)

    cases = [
        ("HoltFilter.update (all tracked)", filt_copy),
        ("HoltFilter.update (all tracked, out=)", filt_out),
        ("HoltFilter.update (1 joint untracked)", filt_masked),
        ("HoltFilter.update (per-joint factors, out=)", filt_per_joint),
        ("HoltFilter.update (per-joint, 1 untracked)", filt_per_joint_masked),
        ("HoltFilter.forecast(k=2)", forecast),
        ("peer: plain-Python per-scalar Holt", scalar),
        ("holt_series (batch, per frame)", series),
    ]
    rows = []
    for name, fn in cases:
        fn()  # warm up caches and numpy dispatch
        samples = _time_per_frame(fn, n, reps)
        rows.append({"case": name, "median_us": statistics.median(samples),
                     "min_us": min(samples), "max_us": max(samples)})
    peer = next(r for r in rows if r["case"].startswith("peer"))["median_us"]
    print(f"Holt smoother per-frame cost, {N_JOINTS} joints x 3 axes, {n} frames x {reps} "
          f"repeats (target <= {TARGET_US:g} us for the tracked update)")
    print(f"{'case':<42} {'median us':>10} {'min us':>8} {'max us':>8} {'vs peer':>8}")
    for r in rows:
        r["speedup_vs_peer"] = peer / r["median_us"]
        print(f"{r['case']:<42} {r['median_us']:10.2f} {r['min_us']:8.2f} {r['max_us']:8.2f} "
              f"{r['speedup_vs_peer']:7.1f}x")
    doc = {"benchmark": "smoother_cost", "frames": n, "repeats": reps, "joints": N_JOINTS,
           "target_us": TARGET_US, "python": platform.python_version(),
           "numpy": np.__version__, "machine": platform.machine(), "rows": rows}
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(f"json -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
