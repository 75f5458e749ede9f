"""``lfd smooth`` and ``lfd tune-smoother``: the Holt smoother and its tuner on Kinect CSV files.

``lfd/cli.py`` calls :func:`register` with its subparsers; each command's ``func`` takes
the parsed arguments and returns the exit code (0 ok, 1 bad input or I/O failure).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from protocol.kinect import JOINT_INDEX, KINECT_JOINTS
from protocol.kinect_csv import KinectCsvError, KinectRecording, read_kinect_csv, write_kinect_csv
from services.runtime.argtypes import positive_float, unit_float
from services.smoother.holt import DEFAULT_ALPHA, DEFAULT_GAMMA, DEFAULT_MAX_GAP, smooth_recording
from services.smoother.tune import (
    DEFAULT_BOX,
    DEFAULT_JERK_WEIGHT,
    GRID_HI,
    GRID_LO,
    GRID_STEP,
    JointTuning,
    Optimum,
    grid_values,
    prepare_series,
    tune,
)

# Joints shown in the --plot heat maps when more are tuned (a figure row each).
_PLOT_PRIORITY = ("HandRight", "HandLeft", "WristRight", "ElbowRight", "WristLeft", "ElbowLeft")
_MAX_PLOT_ROWS = 6


def read_input(path: str, strict: bool) -> KinectRecording | None:
    """Read a Kinect CSV, reporting skipped lines on stderr; None (after a message) on error."""
    try:
        rec = read_kinect_csv(path, strict=strict)
    except KinectCsvError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None
    except OSError as exc:
        print(f"error: cannot read {path}: {exc.strerror or exc}", file=sys.stderr)
        return None
    for s in rec.skipped:
        print(f"warning: {path}:{s.line}: skipped: {s.reason}", file=sys.stderr)
    if rec.n_frames == 0:
        print(f"error: {path}: no valid frames", file=sys.stderr)
        return None
    return rec


def _smoothed_positions(rec: KinectRecording, alpha: float, gamma: float,
                        max_gap: float) -> np.ndarray:
    """Smoothed positions; entries the filter has no estimate for keep the raw values, so the
    output stays a valid recording (no NaN where the input had numbers)."""
    s, have = smooth_recording(rec.t, rec.positions, rec.states, alpha=alpha, gamma=gamma,
                               max_gap=max_gap)
    return np.where(have[:, :, None], s, rec.positions)


def run_smooth(args: argparse.Namespace) -> int:
    """Smooth every joint of a recording and write it in the same format."""
    rec = read_input(args.input, args.strict)
    if rec is None:
        return 1
    smoothed = _smoothed_positions(rec, args.alpha, args.gamma, args.max_gap)
    try:
        write_kinect_csv(args.output, rec.ticks, smoothed, rec.states)
    except OSError as exc:
        print(f"error: cannot write {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(f"smoothed {rec.n_frames} frames (alpha={args.alpha}, gamma={args.gamma}) "
          f"-> {args.output}" + (f"; skipped {len(rec.skipped)} lines" if rec.skipped else ""))
    if args.plot:
        from services.smoother.plots import plot_smoothing

        j = JOINT_INDEX[args.plot_joint]
        plot_smoothing(args.plot, rec.t, rec.positions[:, j], rec.states[:, j],
                       title=f"{Path(args.input).name}: {args.plot_joint}",
                       max_gap=args.max_gap)
        print(f"plot -> {args.plot}")
    return 0


def _progress(done: int, total: int) -> None:
    print(f"\rtuning: {100.0 * done / max(total, 1):5.1f}%", end="" if done < total else "\n",
          file=sys.stderr, flush=True)


def format_table(results: list[JointTuning]) -> str:
    """One line per joint: both MSE criteria (global and box minima) and the balanced choice."""
    head = (f"{'joint':<14} {'smoothed_mse global':>27} {'smoothed_mse box':>27} "
            f"{'forecast_mse global':>27} {'forecast_mse box':>27} {'balanced':>13}")
    lines = [head, "-" * len(head)]

    def cell(o: Optimum) -> str:
        return f"{o.alpha:.3f} {o.gamma:.3f} {o.value:.3e}".rjust(27)

    for r in results:
        lines.append(f"{r.joint:<14} {cell(r.smoothed_global)} {cell(r.smoothed_box)} "
                     f"{cell(r.forecast_global)} {cell(r.forecast_box)} "
                     f"{r.balanced.alpha:6.3f} {r.balanced.gamma:6.3f}")
    lines.append("cells: alpha gamma mse (m^2, mean squared 3D distance per frame)")
    return "\n".join(lines)


def run_tune(args: argparse.Namespace) -> int:
    """Grid-tune alpha and gamma per joint on one or more recordings (pooled)."""
    recs = []
    for path in args.inputs:
        rec = read_input(path, args.strict)
        if rec is None:
            return 1
        recs.append(rec)
    series = [prepare_series(r.t, r.positions, r.states) for r in recs]
    names = list(dict.fromkeys(args.joints)) if args.joints else list(KINECT_JOINTS)
    idx = [JOINT_INDEX[n] for n in names]
    box = ((args.box[0], args.box[1]), (args.box[2], args.box[3]))
    grid_axis = grid_values(GRID_LO, GRID_HI, args.step)
    n_frames = sum(r.n_frames for r in recs)
    print(f"tuning {len(names)} joints on {n_frames} frames from {len(recs)} file(s), "
          f"{grid_axis.size}x{grid_axis.size} grid", file=sys.stderr)
    try:
        results, grid = tune(series, idx, box=box, jerk_weight=args.jerk_weight,
                             max_gap=args.max_gap, alphas=grid_axis, gammas=grid_axis,
                             progress=None if args.quiet else _progress)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(format_table(results))
    if args.json:
        doc = {r.joint: r.as_json() for r in results}
        doc["_meta"] = {"inputs": [str(p) for p in args.inputs], "frames": n_frames,
                        "grid": {"lo": GRID_LO, "hi": GRID_HI, "step": args.step},
                        "box": {"alpha": list(box[0]), "gamma": list(box[1])},
                        "jerk_weight": args.jerk_weight, "max_gap": args.max_gap}
        try:
            Path(args.json).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        except OSError as exc:
            print(f"error: cannot write {args.json}: {exc.strerror or exc}", file=sys.stderr)
            return 1
        print(f"json -> {args.json}")
    if args.plot:
        from services.smoother.plots import plot_mse_maps

        shown = [n for n in _PLOT_PRIORITY if n in names] + [
            n for n in names if n not in _PLOT_PRIORITY]
        shown = shown[:_MAX_PLOT_ROWS]
        plot_mse_maps(args.plot, grid, shown, box=box, jerk_weight=args.jerk_weight)
        print(f"plot ({', '.join(shown)}) -> {args.plot}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``smooth`` and ``tune-smoother`` to the ``lfd`` command."""
    p = subparsers.add_parser(
        "smooth", help="Holt-smooth a Kinect CSV recording",
        description="Smooth every joint of a Kinect v2 CSV recording with Holt's double "
                    "exponential smoothing (thesis eq. 4.11-4.14) and write the same format; "
                    "tracking states are kept, untracked joints hold their last estimate.")
    p.add_argument("input", metavar="IN.csv", help="Kinect CSV recording")
    p.add_argument("-o", "--output", required=True, metavar="OUT.csv", help="smoothed output")
    p.add_argument("--alpha", type=unit_float, default=DEFAULT_ALPHA,
                   help=f"data smoothing factor (default {DEFAULT_ALPHA})")
    p.add_argument("--gamma", type=unit_float, default=DEFAULT_GAMMA,
                   help=f"trend smoothing factor (default {DEFAULT_GAMMA})")
    p.add_argument("--max-gap", type=positive_float, default=DEFAULT_MAX_GAP, metavar="S",
                   help=f"restart a joint unseen for longer (default {DEFAULT_MAX_GAP} s)")
    p.add_argument("--strict", action="store_true", help="fail on the first malformed line")
    p.add_argument("--plot", metavar="FILE.png",
                   help="also plot raw vs smoothed for alpha 0.10/0.30/0.80 (Fig. 4.9)")
    p.add_argument("--plot-joint", default="HandRight", choices=KINECT_JOINTS, metavar="JOINT",
                   help="joint for --plot (default HandRight)")
    p.set_defaults(func=run_smooth)

    t = subparsers.add_parser(
        "tune-smoother", help="tune Holt alpha/gamma per joint on recordings",
        description="Evaluate alpha, gamma in [0.01, 0.95] per joint on Kinect CSV recordings "
                    "(pooled) and report, per joint, the minima of the smoothed MSE (eq. 4.15 "
                    "as written) and of the one-step forecast MSE, globally and inside a box, "
                    "plus a forecast-vs-jerk balanced choice.")
    t.add_argument("inputs", nargs="+", metavar="IN.csv", help="Kinect CSV recording(s)")
    t.add_argument("--joints", nargs="+", choices=KINECT_JOINTS, metavar="JOINT",
                   help="Kinect joint names to tune (default: all 25)")
    t.add_argument("--plot", metavar="FILE.png", help="write MSE heat maps (Fig. 4.11)")
    t.add_argument("--json", metavar="FILE.json", help="write the results as JSON")
    t.add_argument("--box", nargs=4, type=unit_float, metavar=("A_LO", "A_HI", "G_LO", "G_HI"),
                   default=[DEFAULT_BOX[0][0], DEFAULT_BOX[0][1], DEFAULT_BOX[1][0],
                            DEFAULT_BOX[1][1]],
                   help="local search box (default 0.10 0.30 0.60 0.85, as in the thesis)")
    t.add_argument("--jerk-weight", type=positive_float, default=DEFAULT_JERK_WEIGHT,
                   metavar="W", help=f"jerk weight of 'balanced' (default {DEFAULT_JERK_WEIGHT})")
    t.add_argument("--step", type=positive_float, default=GRID_STEP,
                   help=f"grid step (default {GRID_STEP})")
    t.add_argument("--max-gap", type=positive_float, default=DEFAULT_MAX_GAP, metavar="S",
                   help=f"restart a joint unseen for longer (default {DEFAULT_MAX_GAP} s)")
    t.add_argument("--strict", action="store_true", help="fail on the first malformed line")
    t.add_argument("--quiet", action="store_true", help="no progress output")
    t.set_defaults(func=run_tune)
