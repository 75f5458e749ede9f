"""`lfd learn`, `lfd regress`, `lfd metrics` through their own argparse parser."""

from __future__ import annotations

import argparse
import csv
import json
import math

import numpy as np
import pytest

from lfd.learner_commands import register
from services.learner.gmm import GMMParams

MAP_HEADER = ["t", "right_s0", "right_s1", "right_e0", "right_e1",
              "left_s0", "left_s1", "left_e0", "left_e1"]


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="lfd")
    register(parser.add_subparsers(dest="verb", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def _motion(n: int, i: int = 0) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 2.0 + 0.1 * i, n) + 5.0
    u = (t - t[0]) / (t[-1] - t[0])
    q = np.column_stack([0.5 * np.sin(np.pi * u) + 0.02 * i, np.cos(np.pi * u), u**2, -u])
    return t, q


def _write_generic(path, n: int = 60, i: int = 0, names=("j0", "j1", "j2", "j3")):
    t, q = _motion(n, i)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", *names])
        for k in range(n):
            w.writerow([repr(float(t[k])), *(repr(float(v)) for v in q[k])])
    return path


def _write_map(path, n: int = 80, i: int = 0):
    """`lfd map` output: both arms, empty fields for frames that could not be mapped."""
    t, q = _motion(n, i)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(MAP_HEADER)
        for k in range(n):
            if k % 7 == 3:
                w.writerow([repr(float(t[k]))] + [""] * 8)
            else:
                w.writerow([repr(float(t[k])), *(repr(float(v)) for v in q[k]),
                            *(repr(float(-v)) for v in q[k])])
    return path


def test_learn_regress_metrics_on_generic_csvs(tmp_path, capsys) -> None:
    demos = [str(_write_generic(tmp_path / f"d{i}.csv", i=i)) for i in range(3)]
    model = tmp_path / "MODEL.json"
    png = tmp_path / "model.png"
    assert _run(["learn", *demos, "-o", str(model), "--states", "4", "--seed", "3",
                 "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "4 states over 3 demos" in out and "converged" in out
    p = GMMParams.load(model)
    assert p.n_states == 4 and p.variables == ("t", "j0", "j1", "j2", "j3")
    assert p.lineage["time_basis"] == "normalised" and p.lineage["seed"] == "3"
    assert p.demo_ids == ("d0", "d1", "d2")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000

    traj = tmp_path / "TRAJ.csv"
    assert _run(["regress", str(model), "-o", str(traj), "--n", "50"]) == 0
    rows = list(csv.reader(traj.open()))
    assert rows[0] == ["t", "j0", "j1", "j2", "j3", "var_j0", "var_j1", "var_j2", "var_j3"]
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (50, 9)
    assert data[0, 0] == 0.0 and data[-1, 0] == 1.0
    assert (data[:, 5:] > 0).all()
    capsys.readouterr()

    assert _run(["regress", str(model), "-o", str(tmp_path / "T2.csv"), "--thesis-covariance"]) == 0
    thesis = np.array(list(csv.reader((tmp_path / "T2.csv").open()))[1:], dtype=float)
    assert thesis.shape == (100, 9)
    capsys.readouterr()

    assert _run(["metrics", str(traj), *demos]) == 0
    result = json.loads(capsys.readouterr().out)
    assert {"M1", "M2", "M3", "final_position_error"} <= set(result)
    assert result["n_demos"] == 3 and result["joints"] == ["j0", "j1", "j2", "j3"]
    assert 0 <= result["M2"] <= result["M1"] < 0.1  # a close fit; DTW can only help
    assert all(math.isfinite(result[k]) for k in ("M1", "M2", "M3", "final_position_error"))


def test_learn_from_lfd_map_output_uses_the_arm_columns(tmp_path, capsys) -> None:
    demo = _write_map(tmp_path / "map.csv")
    for arm, sign in (("right", 1.0), ("left", -1.0)):
        model = tmp_path / f"{arm}.json"
        assert _run(["learn", str(demo), "-o", str(model), "--arm", arm, "--states", "3"]) == 0
        p = GMMParams.load(model)
        assert p.variables == ("t", f"{arm}_s0", f"{arm}_s1", f"{arm}_e0", f"{arm}_e1")
        # cos(pi u) starts near +1 on the right arm and near -1 on the (negated) left one.
        traj = tmp_path / f"{arm}.csv"
        assert _run(["regress", str(model), "-o", str(traj)]) == 0
        first = np.array(list(csv.reader(traj.open()))[1], dtype=float)
        assert first[2] == pytest.approx(sign * 1.0, abs=0.1)
    capsys.readouterr()
    # metrics matches the trajectory's columns by name in the two-arm file
    assert _run(["metrics", str(tmp_path / "left.csv"), str(demo)]) == 0
    assert json.loads(capsys.readouterr().out)["joints"][0] == "left_s0"


def test_auto_states_prints_the_table(tmp_path, capsys) -> None:
    demos = [str(_write_generic(tmp_path / f"d{i}.csv", i=i)) for i in range(2)]
    model = tmp_path / "m.json"
    assert _run(["learn", *demos, "-o", str(model), "--auto-states", "--max-states", "5"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert "BIC" in lines[0] and "M1" in lines[0] and "M3" in lines[0] and "GMR ms" in lines[0]
    assert sum(1 for ln in lines if ln[:3].strip().isdigit()) == 5
    chosen = int(next(ln for ln in lines if ln.startswith("chosen K")).split("=")[1].split()[0])
    assert GMMParams.load(model).n_states == chosen
    assert GMMParams.load(model).lineage["states_selection"] == "bic"


def _bad_csv(tmp_path, name: str, body: str):
    path = tmp_path / name
    path.write_text(body)
    return str(path)


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ("t,a,b\n0,1,2\n1,1,2\n2,1,2\n", "only 3 usable samples, need at least 5"),
        ("t,a,b\n0,1,2\n1,1,2\n2,nan,2\n3,1,2\n4,1,2\n5,1,2\n", "line 4: NaN or infinite value in column a"),
        ("t,a,b\n0,1,2\n1,1,2\n1,1,2\n3,1,2\n4,1,2\n5,1,2\n", "time does not increase"),
        ("t,a,b\n0,1,2\n2,1,2\n1,1,2\n3,1,2\n4,1,2\n5,1,2\n", "time does not increase"),
        ("t,a,b\n0,1,2\n1,x,2\n", "line 3: 'x' is not a number"),
        ("t,a,b\n0,1,2\n1,2\n", "line 3 has 2 fields"),
        ("time,a\n0,1\n", "first column must be 't'"),
        ("", "empty file"),
        (MAP_HEADER[0] + "," + ",".join(MAP_HEADER[1:]) + "\n" + "0,,,,,,,,\n" * 9,
         "0 usable samples (9 unmapped rows dropped)"),
        ("t,left_s0,left_s1\n0,1,2\n", "no columns for the right arm"),
    ],
)
def test_learn_bad_demos_exit_2_naming_the_file(tmp_path, capsys, body, reason) -> None:
    path = _bad_csv(tmp_path, "bad demo.csv", body)
    good = str(_write_generic(tmp_path / "good.csv"))
    assert _run(["learn", good, path, "-o", str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err
    assert path in err and reason in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "m.json").exists()


def test_learn_mismatched_joints(tmp_path, capsys) -> None:
    a = str(_write_generic(tmp_path / "a.csv"))
    b = str(_write_generic(tmp_path / "b.csv", names=("j0", "j1", "j2", "other")))
    assert _run(["learn", a, b, "-o", str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err
    assert "b.csv" in err and "differ" in err and "a.csv" in err


def test_learn_too_many_states(tmp_path, capsys) -> None:
    a = str(_write_generic(tmp_path / "a.csv"))
    assert _run(["learn", a, "-o", str(tmp_path / "m.json"), "--points", "10", "--states", "12"]) == 2
    assert "n_states" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ('{"variables": ["t", "a"], "priors": [1.0', "not valid JSON"),
        ('{"variables": ["t", "a"], "n_states": 1, "priors": [1.0], "means": [[0, 0]], '
         '"covariances": [[[1, 0], [0, -2]]]}', "not positive definite"),
        ('{"variables": ["x", "a"], "n_states": 1, "priors": [1.0], "means": [[0, 0]], '
         '"covariances": [[[1, 0], [0, 2]]]}', "no time variable"),
    ],
)
def test_regress_bad_model_exit_2(tmp_path, capsys, body, reason) -> None:
    model = _bad_csv(tmp_path, "MODEL.json", body)
    assert _run(["regress", model, "-o", str(tmp_path / "t.csv")]) == 2
    err = capsys.readouterr().err
    assert model in err and reason in err and "Traceback" not in err
    assert _run(["regress", str(tmp_path / "missing.json"), "-o", str(tmp_path / "t.csv")]) == 2
    assert "missing.json: cannot read" in capsys.readouterr().err


def test_metrics_bad_inputs(tmp_path, capsys) -> None:
    demo = str(_write_generic(tmp_path / "d.csv"))
    traj = _bad_csv(tmp_path, "traj.csv", "t,j0\n0,1\n0.5,1\n0.2,1\n1,1\n")
    assert _run(["metrics", traj, demo]) == 2
    assert "traj.csv: time does not increase" in capsys.readouterr().err
    traj = _bad_csv(tmp_path, "traj2.csv", "t,zz\n0,1\n0.3,1\n0.6,1\n1,1\n")
    assert _run(["metrics", traj, demo]) == 2
    assert "d.csv: lacks the columns ['zz']" in capsys.readouterr().err


def test_help_texts(capsys) -> None:
    for verb, words in (("learn", "k-means + EM"), ("regress", "var_<joint>"),
                        ("metrics", "DTW")):
        with pytest.raises(SystemExit) as info:
            _run([verb, "--help"])
        assert info.value.code == 0
        assert words in capsys.readouterr().out
