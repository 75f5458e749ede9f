"""Grasp library: teach/plan round trips, ranking after outcomes, atomic saves, bad input."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from services.learner import store
from services.perception.grasps import (
    GraspLibrary,
    PlanarPose,
    absolute_pose,
    fold_pi,
    relative_pose,
)


def same_yaw(a: float, b: float) -> bool:
    return abs(fold_pi(a - b)) < 1e-9


def test_fold_pi_maps_into_the_half_open_half_turn() -> None:
    for a in np.linspace(-10, 10, 101):
        f = fold_pi(float(a))
        assert -math.pi / 2 < f <= math.pi / 2 + 1e-12
        assert abs(math.sin(f - a)) < 1e-9  # same line
    assert fold_pi(math.pi / 2) == pytest.approx(math.pi / 2)
    assert fold_pi(-math.pi / 2) == pytest.approx(math.pi / 2)


def test_teach_then_plan_gives_the_taught_hand_back() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        obj = PlanarPose(*rng.uniform(-1, 1, 2), rng.uniform(-4, 4))
        hand = PlanarPose(obj.x + rng.uniform(-0.05, 0.05), obj.y + rng.uniform(-0.05, 0.05),
                          rng.uniform(-4, 4))
        lib = GraspLibrary()
        g = lib.teach("brick", hand, obj)
        assert math.hypot(g.dx, g.dy) == pytest.approx(math.hypot(hand.x - obj.x, hand.y - obj.y))
        t = lib.plan("brick", obj)
        assert (t.x, t.y) == pytest.approx((hand.x, hand.y), abs=1e-12)
        assert same_yaw(t.yaw, hand.theta)
        assert (t.label, t.grasp_id, t.rank) == ("brick", 0, 0)


def test_a_taught_grasp_moves_and_turns_with_the_object() -> None:
    lib = GraspLibrary()
    # Hand 25 mm along the object's long axis, turned 90 degrees to it.
    lib.teach("red_blue", PlanarPose(0.525, 0.0, math.pi / 2), PlanarPose(0.5, 0.0, 0.0))
    t = lib.plan("red_blue", PlanarPose(0.6, -0.2, math.pi / 6))
    assert (t.x, t.y) == pytest.approx((0.6 + 0.025 * math.cos(math.pi / 6),
                                        -0.2 + 0.025 * math.sin(math.pi / 6)))
    assert same_yaw(t.yaw, math.pi / 6 + math.pi / 2)


def test_an_object_seen_half_a_turn_round_plans_the_same_grasp() -> None:
    """Perception folds a box's angle modulo pi: theta and theta + pi are one object pose."""
    lib = GraspLibrary()
    lib.add("plate", 0.015, 0.002, 0.1)
    a = lib.plan("plate", PlanarPose(0.6, -0.1, 0.4))
    b = lib.plan("plate", PlanarPose(0.6, -0.1, 0.4 + math.pi))
    assert (a.x, a.y) == pytest.approx((b.x, b.y), abs=1e-12) and same_yaw(a.yaw, b.yaw)


def test_relative_and_absolute_pose_are_inverses() -> None:
    obj = PlanarPose(0.3, 0.4, 1.2)
    rel = (0.01, -0.02, 0.3)
    back = relative_pose(absolute_pose(rel, obj), obj)
    assert back == pytest.approx(rel, abs=1e-12)


def _three() -> GraspLibrary:
    lib = GraspLibrary()
    for dx in (0.0, 0.015, -0.015):
        lib.add("plate", dx, 0.0, 0.0)
    return lib


def test_untried_grasps_come_in_teaching_order() -> None:
    lib = _three()
    assert [g.id for g in lib.ranked("plate")] == [0, 1, 2]
    assert [lib.plan("plate", PlanarPose(0, 0, 0), r).grasp_id for r in range(3)] == [0, 1, 2]


def test_a_failure_sends_the_next_best_first_and_successes_keep_a_grasp_on_top() -> None:
    lib = _three()
    lib.record("plate", 0, False)
    assert [g.id for g in lib.ranked("plate")] == [1, 2, 0]
    lib.record("plate", 1, False)
    assert [g.id for g in lib.ranked("plate")] == [2, 0, 1]
    lib.record("plate", 2, True)
    lib.record("plate", 0, True)
    lib.record("plate", 0, True)
    # 0: 2 of 3 -> 0.6; 2: 1 of 1 -> 0.67; 1: 0 of 1 -> 0.33.
    assert [g.id for g in lib.ranked("plate")] == [2, 0, 1]
    for _ in range(5):
        lib.record("plate", 2, True)
    lib.record("plate", 2, False)  # one odd failure after six successes: still first
    assert lib.ranked("plate")[0].id == 2
    assert lib.plan("plate", PlanarPose(0, 0, 0)).grasp_id == 2
    g = lib.ranked("plate")[0]
    assert (g.successes, g.failures) == (6, 1)


def test_ranked_returns_copies() -> None:
    lib = _three()
    lib.ranked("plate")[0].successes = 99
    assert lib.ranked("plate")[0].successes == 0


def test_save_load_round_trip(tmp_path) -> None:
    lib = _three()
    lib.teach("brick", PlanarPose(0.1, 0.2, 0.3), PlanarPose(0.11, 0.19, 0.0), note="by hand")
    lib.record("plate", 1, True)
    path = lib.save(tmp_path / "sub" / "grasps.json")
    back = GraspLibrary.load(path)
    assert back.to_json() == lib.to_json()
    obj = PlanarPose(0.5, -0.3, 0.7)
    for label in ("plate", "brick"):
        assert back.plan(label, obj) == lib.plan(label, obj)


def test_a_failed_save_keeps_the_old_file_and_leaves_no_temp_file(tmp_path, monkeypatch) -> None:
    path = tmp_path / "grasps.json"
    old = _three()
    old.save(path)
    before = path.read_bytes()
    new = _three()
    new.add("other", 0.0, 0.0, 0.0)

    def broken_replace(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(store.os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        new.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["grasps.json"]
    assert GraspLibrary.load(path).classes() == ["plate"]


def test_a_save_that_fails_while_writing_keeps_the_old_file(tmp_path, monkeypatch) -> None:
    path = tmp_path / "grasps.json"
    _three().save(path)
    before = path.read_bytes()

    def broken_fsync(fd: int) -> None:
        raise OSError("I/O error")

    monkeypatch.setattr(store.os, "fsync", broken_fsync)
    with pytest.raises(OSError):
        GraspLibrary().save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before and len(list(tmp_path.iterdir())) == 1
    assert os.path.getsize(path) > 0


# --------------------------------------------------------------------------- bad input


def test_bad_calls_raise_and_leave_the_library_as_it_was() -> None:
    lib = _three()
    lib.record("plate", 0, True)
    before = json.dumps(lib.to_json())
    obj = PlanarPose(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="no grasps taught for class 'nothing'"):
        lib.plan("nothing", obj)
    with pytest.raises(ValueError, match="no grasps taught"):
        lib.record("nothing", 0, True)
    with pytest.raises(ValueError, match="rank must be"):
        lib.plan("plate", obj, 3)
    with pytest.raises(ValueError, match="rank must be"):
        lib.plan("plate", obj, -1)
    with pytest.raises(ValueError, match="no grasp 7"):
        lib.record("plate", 7, False)
    with pytest.raises(ValueError, match="success must be"):
        lib.record("plate", 0, 1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_offset"):
        lib.teach("plate", PlanarPose(1.0, 0.0, 0.0), obj)
    with pytest.raises(ValueError, match="label"):
        lib.teach("", PlanarPose(0.0, 0.0, 0.0), obj)
    with pytest.raises(ValueError, match="finite"):
        lib.add("plate", math.nan, 0.0, 0.0)
    with pytest.raises(ValueError, match="PlanarPose"):
        lib.teach("plate", (0.0, 0.0, 0.0), obj)  # type: ignore[arg-type]
    assert json.dumps(lib.to_json()) == before


@pytest.mark.parametrize("field, value", [("x", math.nan), ("y", math.inf), ("theta", "a")])
def test_planar_pose_refuses_what_is_not_a_finite_number(field: str, value: object) -> None:
    kw = {"x": 0.0, "y": 0.0, "theta": 0.0, field: value}
    with pytest.raises(ValueError, match=f"PlanarPose.{field}"):
        PlanarPose(**kw)


@pytest.mark.parametrize("doc, match", [
    ("not json", "cannot read"),
    (json.dumps({"format": "other"}), "not a grasp library"),
    (json.dumps({"format": "lfd-grasp-library", "version": 99, "classes": {}}), "version"),
    (json.dumps({"format": "lfd-grasp-library", "version": 1, "classes": []}), "classes"),
    (json.dumps({"format": "lfd-grasp-library", "version": 1,
                 "classes": {"a": [{"id": 0, "dx": 0, "dy": 0}]}}), "grasp 0"),
    (json.dumps({"format": "lfd-grasp-library", "version": 1,
                 "classes": {"a": [{"id": 0, "dx": 0, "dy": 0, "dtheta": None}]}}), "finite"),
    (json.dumps({"format": "lfd-grasp-library", "version": 1,
                 "classes": {"a": [{"id": 0, "dx": 0, "dy": 0, "dtheta": 0, "failures": -1}]}}),
     "failures"),
    (json.dumps({"format": "lfd-grasp-library", "version": 1,
                 "classes": {"a": [{"id": 0, "dx": 0, "dy": 0, "dtheta": 0},
                                   {"id": 0, "dx": 0, "dy": 0, "dtheta": 0}]}}), "repeated"),
])
def test_load_refuses_bad_files_naming_the_problem(tmp_path, doc: str, match: str) -> None:
    path = tmp_path / "grasps.json"
    path.write_text(doc)
    with pytest.raises(ValueError, match=match):
        GraspLibrary.load(path)


def test_teach_refuses_to_replace_a_taught_library_unless_asked(tmp_path, capsys) -> None:
    """`lfd grasp teach` over an existing grasps.json: exit 2, the file untouched (nothing
    taught is lost); the refusal comes before any model is loaded or the arm moves."""
    from lfd import cli

    lib = GraspLibrary()
    lib.add("brick_red", 0.01, 0.0, 0.0)
    path = tmp_path / "grasps.json"
    lib.save(path)
    before = path.read_bytes()
    rc = cli.main(["grasp", "teach", "--model", str(tmp_path), "--out", str(tmp_path / "out")])
    assert rc == 2
    assert "--replace" in capsys.readouterr().err
    assert path.read_bytes() == before
