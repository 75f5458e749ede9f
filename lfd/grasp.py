"""`lfd grasp train|teach|pick`: grasp learning in the simulator (thesis §3.3).

- ``train`` renders seeded layouts of the grasp scene from the wrist camera, cuts out every
  brick (background difference, smallest rotated box), labels it by ground truth (the
  operator naming the bricks), trains the recogniser (SIFT bag of words + colour histogram,
  kNN) on three layouts in four and prints its accuracy on the fourth, held out.
- ``teach`` scans the bench and teaches every class two or three grasps kinesthetically
  (the teacher's guiding emulated: the arm is moved to the grasp, closes, and the pose the
  robot really reached is stored relative to the brick it recognised).
- ``pick`` runs seeded trials: scan, recognise and pick every brick, best grasp first and
  the next best after a failure, and prints how many were picked first time and after a retry.

The model directory holds the recogniser (``recogniser.json``, ``recogniser.npz``) and the
grasp library (``grasps.json``, whose success counts ``pick`` updates). Results go to
``--out``: JSON and PNGs of the scans with the boxes and classes drawn.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from lfd.grasp_actions import PickResult
    from services.perception.grasps import GraspLibrary
    from services.perception.recogniser import Recogniser
    from sim_bridge.sim import Simulator

DEFAULT_MODEL = "lfd-grasp-model"
DEFAULT_OUT = "lfd-grasp-out"
GRASPS_NAME = "grasps.json"
PREVIOUS_GRASPS_NAME = "grasps.prev.json"  # the library a `teach --replace` replaced
HOLD_OUT_EVERY = 4  # every 4th layout is held out of training and scores the recogniser
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _progress(text: str) -> None:
    print(text, flush=True)


def _write_json(path: Path, doc: dict) -> None:
    from services.runtime.files import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, (json.dumps(doc, indent=1) + "\n").encode())


def _write_png(path: Path, image: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def _load_model(model: Path, need_grasps: bool) -> tuple[Recogniser, GraspLibrary | None]:
    from services.perception.grasps import GraspLibrary
    from services.perception.recogniser import Recogniser

    recogniser = Recogniser.load(model)
    library: GraspLibrary | None = None
    if need_grasps:
        path = model / GRASPS_NAME
        if not path.is_file():
            raise ValueError(f"{path}: no grasp library; run `lfd grasp teach --model {model}` first")
        library = GraspLibrary.load(path)
    return recogniser, library


# --------------------------------------------------------------------------- train


def cmd_train(args: argparse.Namespace) -> int:
    from lfd import grasp_scan as gs
    from services.perception import recogniser as rec

    if args.views < HOLD_OUT_EVERY:
        print(f"lfd grasp train: --views must be at least {HOLD_OUT_EVERY} (one in "
              f"{HOLD_OUT_EVERY} is held out)", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        rcfg = rec.RecogniserConfig(vocabulary_size=args.words, k_neighbours=args.k,
                                    colour_weight=args.colour_weight)
    except ValueError as err:
        print(f"lfd grasp train: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = Path(args.out)
    t0 = time.monotonic()
    seeds = list(range(args.seed, args.seed + args.views))
    _progress(f"rendering {len(seeds)} layouts from the wrist camera (seeds {seeds[0]}-{seeds[-1]})")
    views = gs.render_views(seeds, gs.ScanConfig(), rcfg, progress=_progress)
    held = [v for v in views if (v.seed - args.seed) % HOLD_OUT_EVERY == HOLD_OUT_EVERY - 1]
    train = [v for v in views if (v.seed - args.seed) % HOLD_OUT_EVERY != HOLD_OUT_EVERY - 1]
    _progress(f"{len(views)} objects: training on {len(train)}, holding out {len(held)}")
    try:
        model = rec.Recogniser(rcfg).fit([v.crop for v in train], [v.label for v in train])
    except ValueError as err:
        print(f"lfd grasp train: {err}", file=sys.stderr)
        return EXIT_FAILED
    predictions = model.predict_many([v.crop for v in held]) if held else []
    ev = rec.evaluate([v.label for v in held], [p.label for p in predictions], model.classes) if held else None
    if ev is not None:
        print(f"\nheld-out accuracy {ev.accuracy:.1%} ({int(ev.matrix.trace())}/{int(ev.matrix.sum())});"
              " confusion (rows: true class, columns: predicted):")
        print(ev.table())
    result = {
        "views": args.views, "seed": args.seed, "objects": len(views),
        "train_objects": len(train), "held_out_objects": len(held),
        "samples_per_class": {c: sum(v.label == c for v in train) for c in model.classes},
        "held_out_accuracy": None if ev is None else ev.accuracy,
        "per_class_accuracy": None if ev is None else ev.per_class,
        "confusion": None if ev is None else {"classes": list(ev.classes),
                                              "matrix": ev.matrix.tolist()},
        "time_s": round(time.monotonic() - t0, 1),
    }
    model.save(out, meta={"held_out_accuracy": result["held_out_accuracy"], "views": args.views,
                          "seed": args.seed})
    _write_json(out / "train.json", result)
    print(f"\nmodel and train.json in {out} ({result['time_s']} s)")
    return EXIT_OK


@contextlib.contextmanager
def _filmed(sim: Simulator, video: str) -> Iterator[Simulator]:
    """``sim`` itself, or with ``video`` a :class:`FilmedSim` writing the overview to it."""
    if not video:
        yield sim
        return
    from sim_bridge.sim_tools import FilmedSim

    filmed = FilmedSim(sim, video)
    try:
        yield filmed  # type: ignore[misc]  # a Simulator in all but name
    finally:
        filmed.close()
        _progress(f"video: {filmed.path} ({filmed.frames} frames, {filmed.frames / filmed.fps:.1f} s)")


# --------------------------------------------------------------------------- teach


def _teach_all(seed: int, recogniser: Recogniser, library: GraspLibrary, taught: list[dict],
               out: Path, video: str = "") -> None:
    """Scan the bench of layout ``seed`` and teach every brick found its grasps (appended to
    ``library``, and described in ``taught``)."""
    from lfd import grasp_actions as ga
    from lfd import grasp_scan as gs

    cfg = gs.ScanConfig()
    with gs.new_sim(seed) as bare, _filmed(bare, video) as sim:
        _progress(f"line scan of the bench (seed {seed})")
        scan = gs.line_scan(sim, cfg, recogniser, progress=_progress)
        _write_png(out / "teach_scan.png", ga.annotate(scan.frames, scan.objects))
        names = gs.match_truth(sim, [o.pose for o in scan.objects])
        for i, obj in enumerate(scan.objects):
            body = names.get(i)
            if body is None:
                continue
            if obj.label != body:
                # The operator names the bricks (thesis: "labelled by the human").
                _progress(f"recognised {obj.label} is {body}: the operator corrects the label")
            _progress(f"teaching {body} ({len(ga.TEACHER_GRASPS[body])} grasps)")
            for t in ga.teach_class(sim, cfg, library, body, body, obj.pose,
                                    ga.TEACHER_GRASPS[body], recogniser, progress=_progress):
                if t.opening < cfg.min_opening:
                    _progress(f"  warning: the fingers closed on nothing for {body} grasp {t.grasp_id}")
                taught.append({"label": t.label, "grasp_id": t.grasp_id,
                               "intended": [round(v, 5) for v in t.intended],
                               "taught": [round(v, 5) for v in t.taught],
                               "opening_mm": round(t.opening * 1e3, 2)})


def cmd_teach(args: argparse.Namespace) -> int:
    from lfd import grasp_scan as gs
    from services.perception.grasps import GraspLibrary

    model, out = Path(args.model), Path(args.out)
    existing = model / GRASPS_NAME
    if existing.exists() and not args.replace:
        print(f"lfd grasp teach: {existing} already holds a grasp library; --replace teaches a "
              f"new one (the old one is kept as {PREVIOUS_GRASPS_NAME})", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        recogniser, _ = _load_model(model, need_grasps=False)
    except ValueError as err:
        print(f"lfd grasp teach: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    library = GraspLibrary()
    taught: list[dict] = []
    try:
        _teach_all(args.seed, recogniser, library, taught, out, args.video)
    except (gs.MotionError, RuntimeError) as err:
        print(f"lfd grasp teach: {err}", file=sys.stderr)
        return EXIT_FAILED
    missing = sorted(set(recogniser.classes) - set(library.classes()))
    if existing.exists():  # --replace: what was taught before is kept, not lost
        os.replace(existing, model / PREVIOUS_GRASPS_NAME)
    library.save(existing)
    _write_json(out / "teach.json", {"seed": args.seed, "taught": taught, "missing": missing})
    print(f"grasp library in {model / GRASPS_NAME}; teach.json and teach_scan.png in {out}")
    if missing:
        print(f"lfd grasp teach: no grasps taught for {missing} (not found on the bench)",
              file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


# --------------------------------------------------------------------------- pick


def _attempts(result: PickResult) -> list[dict]:
    return [{"grasp_id": a.grasp_id, "try": a.rank + 1, "success": a.success, "reason": a.reason,
             "rise_mm": round(a.rise * 1e3, 1), "opening_mm": round(a.opening * 1e3, 2)}
            for a in result.attempts]


def pick_table(rows: Sequence[dict], classes: Sequence[str]) -> str:
    """Per class: picks tried, recognised correctly, picked first time, picked after a retry."""
    lines = [f"{'class':16s} {'picks':>5s} {'recognised':>10s} {'first try':>9s} "
             f"{'retry':>5s} {'picked':>6s} {'rate':>6s}"]
    for c in [*classes, "all"]:
        sel = [r for r in rows if c in ("all", r["body"])]
        if not sel:
            continue
        n = len(sel)
        first = sum(r["first_try"] for r in sel)
        picked = sum(r["success"] for r in sel)
        lines.append(f"{c:16s} {n:5d} {sum(r['recognised'] for r in sel):10d} {first:9d} "
                     f"{picked - first:5d} {picked:6d} {picked / n:6.1%}")
    return "\n".join(lines)


def cmd_pick(args: argparse.Namespace) -> int:
    from lfd import grasp_actions as ga
    from lfd import grasp_scan as gs
    from sim_bridge.sensors import SensorNoise

    if args.trials < 1:
        print("lfd grasp pick: --trials must be at least 1", file=sys.stderr)
        return EXIT_BAD_INPUT
    model, out = Path(args.model), Path(args.out)
    try:
        recogniser, library = _load_model(model, need_grasps=True)
    except ValueError as err:
        print(f"lfd grasp pick: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    cfg = gs.ScanConfig()
    rows: list[dict] = []
    t0 = time.monotonic()
    with gs.new_sim(args.seed) as bare, _filmed(bare, args.video) as sim:
        for trial in range(args.trials):
            seed = args.seed + trial
            sim.reset(seed, gs.grasp_layout(seed))
            sim.set_sensor_noise(SensorNoise(), seed)
            scan = gs.line_scan(sim, cfg, recogniser)
            names = gs.match_truth(sim, [o.pose for o in scan.objects])
            found = {body: scan.objects[i] for i, body in names.items()}
            trial_rows = []
            for body in gs.BRICKS:
                obj = found.get(body)
                row = {"seed": seed, "body": body, "label": None if obj is None else obj.label,
                       "recognised": obj is not None and obj.label == body, "success": False,
                       "first_try": False, "attempts": [], "cause": ""}
                if obj is None:
                    row["cause"] = "not found by the scan"
                elif obj.label not in library.classes():
                    row["cause"] = f"no grasps for class {obj.label!r}"
                else:
                    try:
                        res = ga.pick(sim, cfg, library, obj, recogniser, body)
                    except gs.MotionError as err:
                        row["cause"] = f"motion refused: {err}"
                    else:
                        row.update(success=res.success, first_try=res.first_try,
                                   attempts=_attempts(res),
                                   cause="" if res.success else "every grasp failed")
                trial_rows.append(row)
            rows += trial_rows
            library.save(model / GRASPS_NAME)  # outcomes so far: the ranking the next run uses
            if trial == 0 or not all(r["success"] for r in trial_rows):
                _write_png(out / f"pick_scan_{seed}.png", ga.annotate(scan.frames, scan.objects))
            marks = " ".join(f"{r['body']}:{'1st' if r['first_try'] else 'retry' if r['success'] else 'FAIL'}"
                             for r in trial_rows)
            _progress(f"trial {trial + 1}/{args.trials} (seed {seed}): {marks}")
    table = pick_table(rows, gs.BRICKS)
    print("\n" + table)
    n = len(rows)
    summary = {"trials": args.trials, "seed": args.seed, "picks": n,
               "picked": sum(r["success"] for r in rows),
               "first_try": sum(r["first_try"] for r in rows),
               "recognised": sum(r["recognised"] for r in rows),
               "success_rate": sum(r["success"] for r in rows) / n if n else math.nan,
               "time_s": round(time.monotonic() - t0, 1), "rows": rows}
    _write_json(out / "pick.json", summary)
    print(f"\npick.json in {out}; grasp outcomes recorded in {model / GRASPS_NAME} "
          f"({summary['time_s']} s)")
    return EXIT_OK


# --------------------------------------------------------------------------- registration


def register(sub: argparse._SubParsersAction) -> None:
    from services.runtime.argtypes import unit_float

    p = sub.add_parser("grasp", help="grasp learning in simulation: train, teach, pick (thesis §3.3)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    verbs = p.add_subparsers(dest="grasp_command", metavar="{train,teach,pick}", required=True)

    t = verbs.add_parser("train", help="render wrist-camera views, train and score the recogniser",
                         description="Render --views seeded layouts of the grasp scene from the "
                                     "wrist camera at the scan height, cut out and label every "
                                     "brick, train the recogniser on 3 layouts in 4, print the "
                                     "held-out accuracy per class and the confusion table, and "
                                     "write the model to -o.")
    t.add_argument("--views", type=int, default=60, help="layouts to render (default 60)")
    t.add_argument("--seed", type=int, default=0, help="seed of the first layout (then +1 each)")
    t.add_argument("-o", "--out", default=DEFAULT_MODEL, help=f"model directory (default {DEFAULT_MODEL})")
    t.add_argument("--words", type=int, default=50, help="visual vocabulary size (default 50)")
    t.add_argument("--k", type=int, default=3, help="kNN neighbours (default 3)")
    t.add_argument("--colour-weight", type=unit_float, default=0.5,
                   help="weight of the colour histogram in the feature, 0-1 (default 0.5)")
    t.set_defaults(func=cmd_train)

    t = verbs.add_parser("teach", help="teach every class 2-3 grasps kinesthetically (in sim)",
                         description="Scan the bench, recognise the bricks and teach each class "
                                     "its grasps by emulated kinesthetic guiding (the red-blue "
                                     "brick from its edge); writes grasps.json into the model "
                                     "directory.")
    _model_seed_out(t, 1000, "layout seed (default 1000)")
    t.add_argument("--replace", action="store_true",
                   help=f"teach anew over an existing library (kept as {PREVIOUS_GRASPS_NAME})")
    t.set_defaults(func=cmd_teach)

    t = verbs.add_parser("pick", help="seeded trials: scan, recognise and pick every brick",
                         description="For --trials seeded layouts: line scan, recognise and pick "
                                     "each brick (best grasp first, the next best after a "
                                     "failure), judged by ground truth; prints successes first "
                                     "try and after a retry, per class.")
    _model_seed_out(t, 2000, "seed of the first trial (then +1 each)")
    t.add_argument("--trials", type=int, default=10, help="layouts to try (default 10)")
    t.set_defaults(func=cmd_pick)


def _model_seed_out(p: argparse.ArgumentParser, seed: int, seed_help: str) -> None:
    """The flags teach and pick share: the model directory, the layout seed, the results."""
    p.add_argument("--model", default=DEFAULT_MODEL, help=f"model directory (default {DEFAULT_MODEL})")
    p.add_argument("--seed", type=int, default=seed, help=seed_help)
    p.add_argument("--out", default=DEFAULT_OUT, help=f"results directory (default {DEFAULT_OUT})")
    p.add_argument("--video", default="", metavar="FILE.mp4",
                   help="also film the robot (the overview camera, 15 frames per sim second)")
