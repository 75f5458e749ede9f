"""``lfd learn``, ``lfd regress`` and ``lfd metrics``: the learner's command-line verbs.

``lfd/cli.py`` calls :func:`register` with its subparsers. Each verb's ``func``
takes the parsed arguments and returns an exit code: 0 on success, 2 on bad input
(with one line on stderr naming the file and the reason, never a traceback).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from protocol.baxter import ARMS
from services.learner import metrics
from services.learner.gmm import DEFAULT_STATES, REG_COVAR, GMMParams, ModelError, fit_gmm
from services.learner.gmr import GMR
from services.learner.resample import (
    DEFAULT_POINTS,
    MIN_SAMPLES,
    TIME_BASES,
    DemoArrays,
    DemoError,
    resample_at,
    stack,
)
from services.learner.select_states import MAX_STATES, select_states

EXIT_OK, EXIT_BAD_INPUT = 0, 2


class InputError(ValueError):
    """Bad input to a command (a file that cannot be used); the message names it."""


# ----------------------------------------------------------------------------- CSV files

def _read_rows(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read ({getattr(err, 'strerror', None) or err})") from None
    rows = [(n, r) for n, r in enumerate(csv.reader(io.StringIO(text)), start=1)
            if r and any(c.strip() for c in r)]
    if not rows:
        raise InputError(f"{path}: empty file, expected a header 't,<joint names...>'")
    header = [c.strip() for c in rows[0][1]]
    if not header or header[0] != "t":
        raise InputError(f"{path}: the first column must be 't', header is {','.join(header)!r}")
    return header, rows[1:]


def read_demo_csv(
    path: str | Path, *, arm: str | None = "right", columns: Sequence[str] | None = None
) -> DemoArrays:
    """One demonstration from a CSV with header ``t,<joint names...>``.

    Output of ``lfd map`` (columns ``right_*`` and ``left_*``) is recognised: the columns of
    ``arm`` are used and rows where any of them is empty (frames that could not be mapped)
    are dropped. ``columns`` picks named columns instead.
    """
    path = Path(path)
    header, rows = _read_rows(path)
    names = header[1:]
    if len(set(header)) != len(header):
        raise DemoError(str(path), f"repeated column names in header {','.join(header)!r}")
    if columns is not None:
        missing = [c for c in columns if c not in names]
        if missing:
            raise DemoError(str(path), f"lacks the columns {missing} (has {names})")
        chosen = list(columns)
    elif arm is not None and any(n.startswith(f"{a}_") for n in names for a in ARMS):
        chosen = [n for n in names if n.startswith(f"{arm}_")]
        if not chosen:
            raise DemoError(str(path), f"no columns for the {arm} arm in {names}")
    else:
        chosen = names
    if not chosen:
        raise DemoError(str(path), "no joint columns after 't'")
    idx = [header.index(c) for c in chosen]
    times, values, dropped = [], [], 0
    for line, row in rows:
        if len(row) != len(header):
            raise DemoError(str(path), f"line {line} has {len(row)} fields, the header {len(header)}")
        cells = [row[0].strip()] + [row[i].strip() for i in idx]
        if not cells[0]:
            raise DemoError(str(path), f"line {line}: empty time")
        if any(not c for c in cells[1:]):
            dropped += 1  # an unmapped frame
            continue
        try:
            nums = [float(c) for c in cells]
        except ValueError:
            bad = next(c for c in cells if not _is_float(c))
            raise DemoError(str(path), f"line {line}: {bad!r} is not a number") from None
        if not all(math.isfinite(v) for v in nums):
            col = (["t", *chosen])[next(i for i, v in enumerate(nums) if not math.isfinite(v))]
            raise DemoError(str(path), f"line {line}: NaN or infinite value in column {col}")
        times.append(nums[0])
        values.append(nums[1:])
    if len(times) < MIN_SAMPLES:
        extra = f" ({dropped} unmapped rows dropped)" if dropped else ""
        raise DemoError(str(path), f"only {len(times)} usable samples{extra}, "
                                   f"need at least {MIN_SAMPLES}")
    return DemoArrays(str(path), np.array(times), np.array(values).reshape(len(times), -1),
                      tuple(chosen))


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_trajectory_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A ``lfd regress`` output: times (T,), means (T, n), joint names (``var_*`` ignored)."""
    path = Path(path)
    header, rows = _read_rows(path)
    keep = [i for i, h in enumerate(header) if i > 0 and not h.startswith("var_")]
    if not keep:
        raise InputError(f"{path}: no mean columns after 't'")
    data = []
    for line, row in rows:
        if len(row) != len(header):
            raise InputError(f"{path}: line {line} has {len(row)} fields, the header {len(header)}")
        try:
            data.append([float(row[0])] + [float(row[i]) for i in keep])
        except ValueError:
            raise InputError(f"{path}: line {line}: not a number") from None
    arr = np.array(data, dtype=float).reshape(len(data), 1 + len(keep))
    if arr.shape[0] < 4:
        raise InputError(f"{path}: only {arr.shape[0]} points, need at least 4")
    if not np.isfinite(arr).all():
        raise InputError(f"{path}: NaN or infinite values")
    if (np.diff(arr[:, 0]) <= 0).any():
        raise InputError(f"{path}: time does not increase")
    return arr[:, 0], arr[:, 1:], [header[i] for i in keep]


def _fmt(v: float) -> str:
    return repr(float(v))  # shortest text that reads back to the same float


# ----------------------------------------------------------------------------- verbs

def run_learn(args: argparse.Namespace) -> int:
    """Fit a GMM to demonstration CSVs and write MODEL.json."""
    demos = [read_demo_csv(p, arm=args.arm) for p in args.demos]
    stacked = stack(demos, args.points, time=args.time)
    lineage = {
        "time_basis": stacked.time_basis,
        "t_min": _fmt(stacked.t_range[0]),
        "t_max": _fmt(stacked.t_range[1]),
        "mean_duration_s": _fmt(float(np.mean(stacked.durations))),
        "n_points": str(args.points),
        "arm": args.arm,
        "demos": ";".join(str(p) for p in args.demos),
    }
    ids = [Path(p).stem for p in args.demos]
    if args.auto_states:
        sel = select_states(stacked, range(1, args.max_states + 1), criterion=args.criterion,
                            seed=args.seed, reg_covar=args.reg_covar)
        print(sel.table())
        chosen = sel.model
        lineage["states_selection"] = args.criterion
        params = GMMParams(chosen.variables, chosen.priors, chosen.means, chosen.covariances,
                           chosen.fit, {**chosen.lineage, **lineage}, tuple(ids))
    else:
        params = fit_gmm(stacked.data, stacked.variables, args.states, seed=args.seed,
                         reg_covar=args.reg_covar, lineage=lineage, demo_ids=ids)
    skill = args.skill or Path(args.output).stem
    try:
        params.save(args.output, skill=skill)
    except OSError as err:
        raise InputError(f"{args.output}: cannot write ({err.strerror or err})") from None
    f = params.fit
    print(f"{args.output}: {params.n_states} states over {stacked.n_demos} demos "
          f"({stacked.data.shape[0]} rows, variables {','.join(params.variables)}); "
          f"log-likelihood {f.log_likelihood:.6g}, BIC {f.bic:.6g}, "
          f"{f.n_iter} EM steps, {'converged' if f.converged else 'NOT converged'}")
    if args.plot:
        from services.learner.plots import plot_model

        label = "t (normalised)" if stacked.time_basis == "normalised" else "t (s)"
        plot_model(args.plot, params, list(stacked.demos()), time_label=label,
                   title=f"{skill}: GMM ({params.n_states} states) and GMR, "
                         f"{stacked.n_demos} demonstration(s)")
        print(f"{args.plot}: plot written")
    return EXIT_OK


def _time_range(params: GMMParams) -> tuple[float, float]:
    try:
        lo, hi = float(params.lineage["t_min"]), float(params.lineage["t_max"])
    except (KeyError, ValueError):
        return 0.0, 1.0  # a model without lineage: the normalised default
    return (lo, hi) if math.isfinite(lo) and math.isfinite(hi) and hi > lo else (0.0, 1.0)


def run_regress(args: argparse.Namespace) -> int:
    """Regenerate the mean trajectory and its variance from MODEL.json."""
    params = GMMParams.load(args.model)
    if "t" not in params.variables:
        raise ModelError(args.model, f"no time variable 't' among {list(params.variables)}")
    if args.n < 2:
        raise InputError(f"--n must be at least 2, got {args.n}")
    t = np.linspace(*_time_range(params), args.n)
    g = GMR.from_params(params, ("t",))
    mean, cov = g.predict(t, thesis_covariance=args.thesis_covariance)
    assert cov is not None
    var = np.diagonal(cov, axis1=1, axis2=2)
    names = [params.variables[i] for i in g.out_dims]
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["t", *names, *(f"var_{n}" for n in names)])
    for i in range(args.n):
        w.writerow([_fmt(t[i]), *map(_fmt, mean[i]), *map(_fmt, var[i])])
    try:
        Path(args.output).write_text(out.getvalue(), encoding="utf-8")
    except OSError as err:
        raise InputError(f"{args.output}: cannot write ({err.strerror or err})") from None
    kind = "eq. 5.8" if args.thesis_covariance else "mixture"
    print(f"{args.output}: {args.n} points of {len(names)} joints ({kind} covariance)")
    return EXIT_OK


def run_metrics(args: argparse.Namespace) -> int:
    """M1, M2, M3 and final-position error of a trajectory against demonstrations, as JSON."""
    times, repro, names = read_trajectory_csv(args.trajectory)
    u = (times - times[0]) / (times[-1] - times[0])
    on_grid = []
    for p in args.demos:
        d = read_demo_csv(p, columns=names)
        on_grid.append(resample_at(d, u))  # validates the demo too
    final_mean, finals = metrics.final_position_error(repro, on_grid)
    result = {
        "M1": metrics.m1(repro, on_grid),
        "M2": metrics.m2(repro, on_grid),
        "M3": metrics.m3(repro, times),
        "final_position_error": final_mean,
        "final_position_errors": finals,
        "n_demos": len(on_grid),
        "joints": names,
        "note": "demos spline-resampled at the trajectory's normalised times; M2 after DTW "
                "of those; M3 on the trajectory's own time axis",
    }
    print(json.dumps(result, indent=2))
    return EXIT_OK


# ----------------------------------------------------------------------------- wiring

Runner = Callable[[argparse.Namespace], int]


def _guarded(name: str, fn: Runner) -> Runner:
    """Turn bad-input errors into one line on stderr and exit code 2."""

    def run(args: argparse.Namespace) -> int:
        try:
            return fn(args)
        except ValueError as err:
            # DemoError, ModelError and InputError name the file; other ValueErrors are
            # refusals such as more states than data rows.
            print(f"lfd {name}: error: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT

    run.__doc__ = fn.__doc__
    return run


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``learn``, ``regress`` and ``metrics`` to the ``lfd`` command line."""
    p = subparsers.add_parser(
        "learn", help="fit a GMM skill model to demonstration CSVs",
        description="Resample each demonstration (cubic spline, 100 points), stack them and fit "
                    "one Gaussian mixture over [t, joints] by k-means + EM; write MODEL.json. "
                    "A demo CSV is the output of `lfd map` (the --arm columns are used, unmapped "
                    "rows dropped) or has the header t,<joint names...>.",
    )
    p.add_argument("demos", nargs="+", metavar="DEMO.csv", help="demonstration CSV files")
    p.add_argument("-o", "--output", required=True, metavar="MODEL.json", help="model file to write")
    k = p.add_mutually_exclusive_group()
    k.add_argument("--states", type=int, default=DEFAULT_STATES, metavar="K",
                   help=f"number of Gaussian states (default {DEFAULT_STATES})")
    k.add_argument("--auto-states", action="store_true",
                   help=f"try K = 1..{MAX_STATES}, print the per-K table and keep the best")
    p.add_argument("--criterion", choices=("bic", "tradeoff"), default="bic",
                   help="with --auto-states: least BIC (default), or the smallest K whose M1 is "
                        "within 10%% of the best")
    p.add_argument("--max-states", type=int, default=MAX_STATES, help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help="random seed of k-means/EM (default 0)")
    p.add_argument("--plot", metavar="FILE.png", help="also draw demos, GMM ellipses and GMR")
    p.add_argument("--arm", choices=ARMS, default="right",
                   help="which arm's columns of an `lfd map` CSV to use (default right)")
    p.add_argument("--points", type=int, default=DEFAULT_POINTS,
                   help=f"resampled points per demo (default {DEFAULT_POINTS})")
    p.add_argument("--time", choices=TIME_BASES, default="normalised",
                   help="time axis: normalised to [0, 1] per demo (default) or real seconds")
    p.add_argument("--reg-covar", type=float, default=REG_COVAR,
                   help=f"added to covariance diagonals (default {REG_COVAR:g})")
    p.add_argument("--skill", default="", help="skill name stored in the model (default: file stem)")
    p.set_defaults(func=_guarded("learn", run_learn))

    p = subparsers.add_parser(
        "regress", help="regenerate a trajectory from MODEL.json by GMR",
        description="Gaussian mixture regression on time over the model's time range: write "
                    "t, the mean of each joint, then var_<joint> (the diagonal of the "
                    "conditional covariance).",
    )
    p.add_argument("model", metavar="MODEL.json", help="model file written by `lfd learn`")
    p.add_argument("-o", "--output", required=True, metavar="TRAJ.csv", help="CSV to write")
    p.add_argument("--n", type=int, default=DEFAULT_POINTS, help="number of points (default 100)")
    p.add_argument("--thesis-covariance", action="store_true",
                   help="use the thesis' eq. 5.8 (sum beta_k^2 Sigma_k) instead of the exact "
                        "mixture covariance")
    p.set_defaults(func=_guarded("regress", run_regress))

    p = subparsers.add_parser(
        "metrics", help="imitation metrics of a trajectory against demonstrations",
        description="Print JSON with M1 (mean distance to the time-normalised demos, eq. 2.9), "
                    "M2 (the same after DTW), M3 (mean jerk norm, eq. 2.10) and the "
                    "final-position error. Demo columns are matched to the trajectory's by name.",
    )
    p.add_argument("trajectory", metavar="TRAJ.csv", help="output of `lfd regress`")
    p.add_argument("demos", nargs="+", metavar="DEMO.csv", help="demonstration CSV files")
    p.set_defaults(func=_guarded("metrics", run_metrics))
