"""``lfd teach-study``: many seeded teaching sessions, and what they taught (issue #19's figures).

Runs ``lfd teach`` (:func:`lfd.teach.run_session`) once per seed, each on a fresh loopback bus
with its own learner store under ``--out``, and reports per demonstration what a person at
the robot would want to know: whether it was segmented and accepted (or refused, and why),
the range each of S0, S1, E0 and E1 covers, the robot gripper's lowest fingertip height over
the table (the learner's check), and how far from block B the robot's hand was when the
carry ended; per session, how often and how the person adapted. ``results.json`` holds
every row; the printed table has one line per seed and the totals.

``lfd/cli.py`` calls :func:`register` with its subparsers.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lfd.teach import TeachOptions, run_session
from protocol import kinematics
from protocol.baxter import arm_joint_names, joint_columns
from services.learner.feasibility import FeasibilityConfig, check_demonstration
from services.learner.store import DemoStore
from services.runtime import BusConfig, free_port, run_node
from sim_bridge.human.adapt import Adaptation
from sim_bridge.teach_scene import Task

CARRY_JOINTS = ("s0", "s1", "e0", "e1")  # what the learned skill is made of


@dataclass
class DemoRow:
    """One demonstration the learner judged."""

    seed: int
    demo_id: str
    accepted: bool
    reasons: list[str]
    ranges: dict[str, list[float]]  # joint -> [min, max] rad over the demonstration
    fingertip_height_m: float  # lowest over the table (the learner's check); inf: never over it
    end_from_b_m: float  # robot hand at the demonstration's end, xy distance from B's centre
    figures: dict[str, float]  # everything the learner's check measured


@dataclass
class SessionRow:
    """One teaching session."""

    seed: int
    code: int
    segmented: int
    accepted: int
    refused: int
    adaptations: list[str] = field(default_factory=list)  # "t s: cause -> what changed"
    wall_s: float = 0.0


def demo_rows(seed: int, store: DemoStore, arm: str, verdicts: dict[str, bool],
              reasons: dict[str, str], feasibility: FeasibilityConfig,
              wrist: tuple[float, float, float]) -> list[DemoRow]:
    """A row per judged demonstration (learned from or rejected), from the learner's store
    (S0-E1) and the mapper's fixed ``wrist`` (W0-W2 of this arm): the seven joints the
    learner checked, checked again with its own settings so accepted and refused ones are
    measured alike."""
    b = np.asarray(Task.default(arm).block_b)
    carry = [f"{arm}_{j}" for j in CARRY_JOINTS]
    rows = []
    for demo_id, accepted in verdicts.items():
        demo = store.load_demo(demo_id) if accepted else store.load_rejected(demo_id)
        cols = joint_columns(demo.joint_names, carry)
        if cols is None:
            raise ValueError(f"demonstration {demo_id} lacks some of {carry}: it has "
                             f"{demo.joint_names}")
        q4 = demo.positions.numpy()[:, cols]
        q = np.hstack([q4, np.tile(np.asarray(wrist, float), (len(q4), 1))])
        verdict = check_demonstration(demo.times.numpy(), arm_joint_names(arm), q, arm,
                                      feasibility)
        ranges = {j: [float(q[:, i].min()), float(q[:, i].max())]
                  for i, j in enumerate(CARRY_JOINTS)}
        hand = kinematics.fk_hand(arm, q[-1])
        rows.append(DemoRow(
            seed, demo_id, accepted, [reasons[demo_id]] if demo_id in reasons else [],
            ranges, float(verdict.figures.get("fingertip_height_m", math.nan)),
            float(np.linalg.norm(hand[:2, 3] - b[:2])), dict(verdict.figures)))
    return rows


def run_one(seed: int, opt: TeachOptions, out: Path) -> tuple[SessionRow, list[DemoRow]]:
    """One teaching session of ``opt`` with ``seed``; its store kept under ``out``."""
    data_dir = out / f"seed-{seed}"
    opt = TeachOptions(**{**opt.__dict__, "seed": seed, "data_dir": str(data_dir)})
    lines: list[str] = []
    t0 = time.monotonic()
    code, nodes = run_node(run_session(opt, BusConfig(port=free_port()), lines.append))
    operator = nodes["operator"]
    teacher = nodes["teacher"].teacher  # type: ignore[attr-defined]
    verdicts = {d: True for d in operator.accepted}  # type: ignore[attr-defined]
    refused = dict(operator.refused)  # type: ignore[attr-defined]
    verdicts.update({d: False for d in refused if d})
    # The robot-inverse test tool does not adapt: it has no adaptations to list.
    adaptations = [format_adaptation(a) for a in getattr(teacher, "adaptations", [])]
    session = SessionRow(seed, code, operator.ends, len(operator.accepted),  # type: ignore[attr-defined]
                         len(refused), adaptations, time.monotonic() - t0)
    feasibility = nodes["learner"].config.feasibility  # type: ignore[attr-defined]
    mapper = nodes["mapper"].config
    w0, w1, w2 = mapper.w0, mapper.w1, mapper.w2  # type: ignore[attr-defined]
    wrist = (w0, w1, w2) if opt.arm == "right" else (-w0, w1, -w2)  # the mapper's mirror
    return session, demo_rows(seed, DemoStore(data_dir), opt.arm, verdicts, refused,
                              feasibility, wrist)


def format_adaptation(a: Adaptation) -> str:
    """"t s: cause -> what changed", as the table and results.json list them."""
    return f"{a.t:.1f} s: {a.cause} -> {a.change}"


def seed_list(text: str) -> list[int]:
    """``1-20`` or ``1,3,5`` or ``1-5,11-15``."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        try:
            seeds += list(range(int(lo), int(hi or lo) + 1))
        except ValueError:
            raise argparse.ArgumentTypeError(f"seeds: {text!r} is not like 1-20 or 1,3,5") from None
    return seeds


REFUSAL_KINDS = (("into the table", "table"), ("at its limit", "limit"), ("rad/s", "speed"))


def refusal_kinds(reasons: list[str]) -> str:
    """How often each kind of reason was given ("table 3, limit 1"); the full texts are in
    results.json. A reason of no known kind counts as "other"."""
    counts: dict[str, int] = {}
    for text in reasons:
        for part in text.split("; "):
            kind = next((k for marker, k in REFUSAL_KINDS if marker in part), "other")
            counts[kind] = counts.get(kind, 0) + 1
    return ", ".join(f"{k} {n}" for k, n in counts.items())


def table(sessions: list[SessionRow], demos: list[DemoRow], want: int) -> str:
    """One line per seed, then the totals (a session counts when ``want`` were accepted)."""
    lines = [f"{'seed':>5} {'code':>4} {'segm':>4} {'acc':>3} {'ref':>3} {'adapt':>5} "
             f"{'S1 range':>13} {'tip min cm':>10} {'end-B cm':>8}  refusals"]
    for s in sessions:
        rows = [d for d in demos if d.seed == s.seed]
        s1 = [v for d in rows for v in d.ranges["s1"]]
        tips = [d.fingertip_height_m for d in rows if math.isfinite(d.fingertip_height_m)]
        ends = [d.end_from_b_m for d in rows if d.accepted]
        why = refusal_kinds([r for d in rows for r in d.reasons])
        lines.append(
            f"{s.seed:>5} {s.code:>4} {s.segmented:>4} {s.accepted:>3} {s.refused:>3} "
            f"{len(s.adaptations):>5} "
            + (f"{min(s1):+.2f}..{max(s1):+.2f}" if s1 else f"{'-':>13}").rjust(13)
            + (f" {min(tips) * 100:>10.1f}" if tips else f" {'-':>10}")
            + (f" {max(ends) * 100:>8.1f}" if ends else f" {'-':>8}") + f"  {why}")
    ok = sum(s.accepted >= want and s.code == 0 for s in sessions)
    lines.append(f"sessions with every demonstration accepted: {ok} of {len(sessions)}; "
                 f"demonstrations accepted {sum(d.accepted for d in demos)} of {len(demos)}; "
                 f"adaptations {sum(len(s.adaptations) for s in sessions)}")
    return "\n".join(lines)


def cmd_teach_study(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    opt = TeachOptions(demos=args.demos, fast=True, arm=args.arm,
                       teacher=args.teacher.replace("-", "_"), feedback=not args.no_feedback)
    sessions: list[SessionRow] = []
    demos: list[DemoRow] = []
    for i, seed in enumerate(args.seeds):
        session, rows = run_one(seed, opt, out)
        sessions.append(session)
        demos += rows
        print(f"[{i + 1}/{len(args.seeds)}] seed {seed}: exit {session.code}, "
              f"{session.accepted} accepted, {session.refused} refused, "
              f"{len(session.adaptations)} adaptations, {session.wall_s:.0f} s", flush=True)
    results: dict[str, Any] = {
        "teacher": opt.teacher, "feedback": opt.feedback, "demos": opt.demos,
        "sessions": [s.__dict__ for s in sessions], "demonstrations": [d.__dict__ for d in demos]}
    (out / "results.json").write_text(json.dumps(results, indent=1, default=str))
    print(table(sessions, demos, opt.demos))
    print(f"results in {out / 'results.json'}")
    return 0 if all(s.code == 0 for s in sessions) else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("teach-study", help="many seeded teaching sessions, and what they taught",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=seed_list, default=seed_list("1-20"),
                   help="seeds, like 1-20 or 1,3,5 (default 1-20)")
    p.add_argument("--demos", type=int, default=3, help="demonstrations per session (default 3)")
    p.add_argument("--teacher", choices=["human", "robot-inverse"], default="human",
                   help="who teaches (default human)")
    p.add_argument("--no-feedback", action="store_true", help="the person does not adapt")
    p.add_argument("--arm", choices=["right", "left"], default="right")
    p.add_argument("--out", default="lfd-teach-study", help="results directory")
    p.set_defaults(func=cmd_teach_study)

