"""lfd teach-study's pure parts: seed lists, the rows it makes of a learner store, its table."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from lfd.teach_study import (
    SessionRow,
    demo_rows,
    format_adaptation,
    refusal_kinds,
    seed_list,
    table,
)
from protocol import kinematics
from protocol.arrays import NDArray
from protocol.messages import Demonstration
from services.learner.feasibility import FeasibilityConfig
from services.learner.store import DemoStore
from sim_bridge.human.adapt import Adaptation
from sim_bridge.teach_scene import Task

WRIST = (0.0, -1.35, 0.0)


def test_seed_lists() -> None:
    assert seed_list("1-3,7") == [1, 2, 3, 7]
    assert seed_list("11") == [11]
    with pytest.raises(argparse.ArgumentTypeError, match="not like 1-20"):
        seed_list("1..3")


def _demo(demo_id: str, q4: np.ndarray) -> Demonstration:
    t = np.linspace(0.0, 4.0, len(q4))
    return Demonstration(demo_id=demo_id, skill="assembly", arm="right",
                         joint_names=["right_s0", "right_s1", "right_e0", "right_e1"],
                         times=NDArray.of(t, "<f8"), positions=NDArray.of(q4, "<f8"))


def test_rows_measure_accepted_and_refused_demonstrations_alike(tmp_path) -> None:
    store = DemoStore(tmp_path)
    s = np.linspace(0.0, 1.0, 81)[:, None]
    good = np.hstack([-0.4 + 0.3 * s, 0.9 + 0.1 * s, 0 * s, 1.2 + 0.2 * s])
    low = good.copy()
    low[:, 1] = 1.04  # S1 held near its limit, the hand low
    store.save_demo(_demo("good-001", good))
    store.save_rejected(_demo("low-002", low))
    rows = demo_rows(5, store, "right", {"good-001": True, "low-002": False},
                     {"low-002": "S1 at its limit"}, FeasibilityConfig(), WRIST)
    by_id = {r.demo_id: r for r in rows}
    assert by_id["good-001"].accepted and not by_id["low-002"].accepted
    assert by_id["low-002"].reasons == ["S1 at its limit"]
    assert by_id["good-001"].ranges["s0"] == pytest.approx([-0.4, -0.1])
    assert by_id["good-001"].ranges["e1"] == pytest.approx([1.2, 1.4])
    # The end distance is the robot hand's (FK with the fixed wrist) from B, in the plane.
    hand = kinematics.fk_hand("right", np.concatenate([good[-1], WRIST]))
    b = np.asarray(Task.default("right").block_b)
    assert by_id["good-001"].end_from_b_m == pytest.approx(np.linalg.norm(hand[:2, 3] - b[:2]))
    for r in rows:  # both checked by the learner's own check, with its figures
        assert {"at_limit_fraction", "speed_ratio"} <= set(r.figures)
        assert not math.isnan(r.fingertip_height_m)


def test_a_demonstration_without_the_carry_joints_is_an_error_naming_them(tmp_path) -> None:
    store = DemoStore(tmp_path)
    demo = _demo("short-001", np.zeros((10, 4)))
    demo.joint_names[3] = "right_w0"
    store.save_demo(demo)
    with pytest.raises(ValueError, match="lacks some of.*right_e1"):
        demo_rows(1, store, "right", {"short-001": True}, {}, FeasibilityConfig(), WRIST)


def test_table_has_a_line_per_seed_and_the_totals(tmp_path) -> None:
    store = DemoStore(tmp_path)
    s = np.linspace(0.0, 1.0, 81)[:, None]
    store.save_demo(_demo("a-001", np.hstack([0 * s, 0.9 + 0 * s, 0 * s, 1.2 + 0 * s])))
    rows = demo_rows(3, store, "right", {"a-001": True}, {}, FeasibilityConfig(), WRIST)
    text = table([SessionRow(3, 0, 1, 1, 0, ["1.0 s: table -> swivel +10 deg"]),
                  SessionRow(4, 1, 1, 0, 1)], rows, want=3)
    lines = text.splitlines()
    assert lines[1].split()[:6] == ["3", "0", "1", "1", "0", "1"]
    assert lines[2].split()[:2] == ["4", "1"]
    assert "every demonstration accepted: 0 of 2" in lines[-1]  # seed 3 had 1 of 3
    assert "adaptations 1" in lines[-1]


def test_refusals_are_counted_by_kind() -> None:
    reasons = ["right_s1 at its limit +1.05 rad in 30% of the samples (at most 10%); gripper "
               "9.6 cm into the table at t=0.07 s", "gripper 2.0 cm into the table at t=0.40 s",
               "right_e1 moves at 2.88 rad/s (99th percentile)", "could not be checked: short"]
    assert refusal_kinds(reasons) == "limit 1, table 2, speed 1, other 1"


def test_an_adaptation_reads_as_when_why_and_what() -> None:
    a = Adaptation(12.25, "refused:table: gripper 2.0 cm into the table", "swivel 28->38 deg")
    assert format_adaptation(a) == ("12.2 s: refused:table: gripper 2.0 cm into the table -> "
                                    "swivel 28->38 deg")
