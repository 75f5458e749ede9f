"""`lfd eval` refuses bad arguments with a message naming them, before starting anything."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.helpers import REPO


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lfd.cli", "eval", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def test_no_trials_is_refused() -> None:
    res = run("--trials", "0")
    assert res.returncode == 2 and "--trials must be at least 1" in res.stderr


def test_a_model_directory_without_a_model_is_refused(tmp_path) -> None:
    res = run("--trials", "1", "--model", str(tmp_path), "--out", str(tmp_path / "out"))
    assert res.returncode == 2 and "holds no learned model" in res.stderr
    assert str(tmp_path) in res.stderr


def test_pre_insert_error_is_in_bs_frame_and_a_half_turn_is_no_yaw_error() -> None:
    import math

    from lfd.demo import pre_insert_error
    from protocol.messages import ObjectPose, SimTruth

    def quat(yaw: float) -> list[float]:
        return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]

    b_yaw = math.pi / 2  # B's long side along base y
    truth = SimTruth(objects=[
        ObjectPose(name="block_b", position=[0.7, -0.3, 0.0], orientation=quat(b_yaw)),
        # 2 mm along base y = along B's long side; turned half a turn plus 2 degrees.
        ObjectPose(name="block_a", position=[0.7, -0.298, 0.03],
                   orientation=quat(b_yaw + math.pi + math.radians(2.0))),
    ])
    err = pre_insert_error(truth)
    assert err["x_mm"] == 2.0 and err["y_mm"] == 0.0
    assert err["yaw_deg"] == 2.0
    assert pre_insert_error(SimTruth(objects=[])) == {}


def fake_watcher(transport):
    """What Demo.evaluate and Eval.trial read of the watcher, without a bus."""
    import threading
    from types import SimpleNamespace

    return SimpleNamespace(lock=threading.Lock(), last_truth=None, force_log=[],
                           pre_insert_truth=None, transport=transport)


def test_summary_says_which_transport_path_ran_and_why(tmp_path) -> None:
    from lfd.demo import Demo, DemoOptions
    from protocol.messages import ExecutorResult

    demo = Demo(DemoOptions(out=tmp_path))
    fell_back = ExecutorResult(goal_id="g", action="transport", success=True, path="min_jerk",
                               path_reason="learned trajectory refused: refused: too fast")
    demo.evaluate(fake_watcher(fell_back))
    assert demo.summary["transport_path"] == "min_jerk"
    assert demo.summary["transport_reason"] == "learned trajectory refused: refused: too fast"
    demo.evaluate(fake_watcher(None))
    assert demo.summary["transport_path"] is None
    assert demo.summary["transport_reason"] == "no transport result received"


def test_eval_results_and_table_report_the_transport_path_per_trial(tmp_path, capsys) -> None:
    import json

    from lfd.demo import DemoOptions
    from lfd.eval import Eval
    from protocol.messages import ExecutorResult

    ev = Eval(DemoOptions(out=tmp_path), trials=2, model_dir=None)
    paths = {7: ("learned", "learned trajectory received"),
             8: ("min_jerk", "no learned trajectory received")}

    def reproduce(watcher, seed, **sim):  # no simulator: the transport's result comes in
        assert watcher.transport is None  # each trial starts without the last one's result
        path, reason = paths[seed]
        watcher.transport = ExecutorResult(goal_id=str(seed), action="transport", success=True,
                                           path=path, path_reason=reason)
        return True, ""

    ev.reproduce = reproduce
    watcher = fake_watcher(None)
    for seed in paths:
        ev.results.append(ev.trial(watcher, seed))
    ev.write_results()
    results = json.loads((tmp_path / "results.json").read_text())
    trials = results["trials"]
    assert [(t["transport_path"], t["transport_reason"]) for t in trials] == list(paths.values())
    assert results["taught_by"] == "human"  # who taught the skill the trials ran
    ev.print_table()
    out = capsys.readouterr().out
    assert "transport" in out.splitlines()[1]  # the table's header
    assert "transport not on the learned trajectory in 1/2: seed 8: min_jerk (no learned " \
           "trajectory received)" in out


def test_eval_passes_the_teacher_on_and_a_reused_model_says_so(tmp_path) -> None:
    import json

    from lfd.cli import build_parser
    from lfd.demo import DemoOptions
    from lfd.eval import Eval

    args = build_parser().parse_args(["eval", "--teacher", "human", "--trials", "1"])
    assert args.teacher == "human"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["eval", "--teacher", "robot"])
    ev = Eval(DemoOptions(out=tmp_path, teacher="human"), trials=1, model_dir=tmp_path / "m")
    ev.write_results()
    assert json.loads((tmp_path / "results.json").read_text())["taught_by"] == f"model {tmp_path / 'm'}"


def test_eval_counts_out_of_range_trials_apart_and_reports_the_wall(tmp_path, capsys) -> None:
    """A trial whose layout lay outside the demonstrated range is marked and counted apart;
    ground-truth contact with the wall and the carry's figures reach results.json and the
    table."""
    import json

    from lfd.demo import DemoOptions
    from lfd.eval import Eval
    from protocol.messages import ExecutorResult, ObjectPose, ObstacleTruth, SimTruth

    ev = Eval(DemoOptions(out=tmp_path, scene="obstacle", skill="tp"), trials=2, model_dir=None)
    outside = {7: 0.0, 8: 1.0}

    def reproduce(watcher, seed, **sim):
        watcher.transport = ExecutorResult(
            goal_id=str(seed), action="transport", success=True, path="learned",
            path_reason="learned (tp): hand path reproduced for this layout",
            detail={"min_clearance_mm": 31.0, "path_length_mm": 512.0, "move_s": 8.0,
                    "out_of_range": outside[seed], "tcp_error_mm": 0.2,
                    "obstacle_clearance_mm": 45.0 + seed, "demo_clearance_mm": 40.0,
                    **({"raised_mm": 28.0} if seed == 8 else {})})
        watcher.last_truth = SimTruth(
            objects=[ObjectPose(name="block_a", position=[0.7, -0.3, 0.025],
                                orientation=[1.0, 0.0, 0.0, 0.0]),
                     ObjectPose(name="block_b", position=[0.7, -0.3, 0.0],
                                orientation=[1.0, 0.0, 0.0, 0.0])],
            obstacle=ObstacleTruth(contact_samples={"robot": 5} if seed == 8 else {},
                                   sample_s=0.02, min_clearance=0.0 if seed == 8 else 0.042))
        return True, ""

    ev.reproduce = reproduce
    watcher = fake_watcher(None)
    for seed in outside:
        ev.results.append(ev.trial(watcher, seed))
    ev.write_results()
    results = json.loads((tmp_path / "results.json").read_text())
    assert (results["scene"], results["skill"], results["transport"]) == \
        ("obstacle", "tp", "learned")
    t7, t8 = results["trials"]
    assert t7["success"] and t8["success"]
    assert t7["transport_detail"] == {"min_clearance_mm": 31.0, "path_length_mm": 512.0,
                                      "move_s": 8.0, "out_of_range": 0.0,
                                      "obstacle_clearance_mm": 52.0, "demo_clearance_mm": 40.0}
    assert t8["obstacle"]["contact_samples"] == {"robot": 5}
    assert t7["obstacle"]["min_clearance_mm"] == 42.0
    ev.print_table()
    out = capsys.readouterr().out
    assert "* out of the demonstrated range in 1/2 trials (seated 1): 8; within it: " \
           "seated 1/1" in out
    assert "obstacle touched in 1/2 trials: 8" in out
    assert "learned carries over the obstacle: 2, passing 52 mm over it at least (median " \
           "53 mm); the demonstrations kept 40 mm; raised to keep it in 1 (capped 0, raise " \
           "failed 0)" in out
    row8 = next(line for line in out.splitlines() if line.startswith("     8 "))
    assert "learned*" in row8 and "0.10/0" in row8 and "31/512, 8.0" in row8
