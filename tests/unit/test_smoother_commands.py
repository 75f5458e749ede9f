"""CLI commands ``smooth``, ``tune-smoother`` and ``map`` through their ``register``."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from lfd import mapper_commands as map_commands
from lfd import smoother_commands as smooth_commands
from protocol.baxter import LOWER, UPPER
from protocol.kinect import JOINT_INDEX, N_JOINTS, TRACKED
from protocol.kinect_csv import read_kinect_csv, shared_data_dir, write_kinect_csv
from services.runtime import config as cfg
from services.smoother.node import SmootherConfig

J = JOINT_INDEX


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="lfd")
    sub = ap.add_subparsers(dest="command", required=True)
    smooth_commands.register(sub)
    map_commands.register(sub)
    return ap


def run(*argv: str) -> int:
    args = parser().parse_args(list(argv))
    return args.func(args)


def synthetic_recording(path, n: int = 60, seed: int = 0, hang_frames: tuple[int, ...] = ()):
    """A teacher waving the right forearm, with Kinect-like noise, written as Kinect CSV.
    In ``hang_frames`` the right arm hangs straight down (cannot be mapped)."""
    rng = np.random.default_rng(seed)
    pos = np.zeros((n, N_JOINTS, 3))
    base = np.array([0.0, 0.0, 2.5])
    for i in range(n):
        p = pos[i]
        p[:] = base + [0, -0.2, 0]
        p[J["SpineMid"]] = base + [0, 0.0, 0]
        p[J["Head"]] = base + [0, 0.5, 0]
        p[J["ShoulderRight"]] = base + [0.18, 0.3, 0]
        p[J["ShoulderLeft"]] = base + [-0.18, 0.3, 0]
        p[J["ElbowRight"]] = p[J["ShoulderRight"]] + [0.1, -0.25, -0.1]
        phase = 2 * math.pi * i / 30
        p[J["HandRight"]] = p[J["ElbowRight"]] + [0.1 * math.sin(phase), 0.15, -0.25]
        p[J["ElbowLeft"]] = p[J["ShoulderLeft"]] + [-0.05, -0.28, -0.05]
        p[J["HandLeft"]] = p[J["ElbowLeft"]] + [0.0, 0.0, -0.3]
        if i in hang_frames:
            p[J["ElbowRight"]] = p[J["ShoulderRight"]] + [0, -0.3, 0]
            p[J["HandRight"]] = p[J["ElbowRight"]] + [0, -0.3, 0]
    pos += rng.normal(scale=0.002, size=pos.shape)
    states = np.full((n, N_JOINTS), TRACKED, dtype=np.int8)
    ticks = 10**11 + 333_333 * np.arange(n)
    write_kinect_csv(path, ticks, pos, states)
    return ticks, pos, states


def test_help_descriptions(capsys):
    for cmd in ("smooth", "tune-smoother", "map"):
        with pytest.raises(SystemExit) as ex:
            parser().parse_args([cmd, "--help"])
        assert ex.value.code == 0
        out = capsys.readouterr().out
        assert "thesis" in out and "usage: lfd " + cmd in out


def test_smooth_writes_same_format(tmp_path, capsys):
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    ticks, pos, states = synthetic_recording(src)
    assert run("smooth", str(src), "-o", str(dst)) == 0
    out = read_kinect_csv(dst, strict=True)
    np.testing.assert_array_equal(out.ticks, ticks)
    np.testing.assert_array_equal(out.states, states)
    diff = np.abs(out.positions - pos)
    assert diff.max() > 1e-4  # actually smoothed
    assert diff.max() < 0.1  # but still the same motion
    assert "smoothed 60 frames" in capsys.readouterr().out


def test_smooth_alpha_one_is_identity(tmp_path):
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    _, pos, _ = synthetic_recording(src)
    assert run("smooth", str(src), "-o", str(dst), "--alpha", "1", "--gamma", "0.5") == 0
    np.testing.assert_allclose(read_kinect_csv(dst).positions, pos, atol=1e-8)


def test_smooth_plot(tmp_path):
    src = tmp_path / "in.csv"
    synthetic_recording(src)
    png = tmp_path / "fig.png"
    assert run("smooth", str(src), "-o", str(tmp_path / "o.csv"), "--plot", str(png)) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_smooth_malformed_lines_strict_and_lenient(tmp_path, capsys):
    src = tmp_path / "in.csv"
    synthetic_recording(src, n=10)
    lines = src.read_text().splitlines()
    lines[4] = lines[4].replace(",", ";", 3)
    src.write_text("\n".join(lines) + "\n")
    dst = tmp_path / "out.csv"
    assert run("smooth", str(src), "-o", str(dst), "--strict") == 1
    err = capsys.readouterr().err
    assert f"{src}:5:" in err
    assert run("smooth", str(src), "-o", str(dst)) == 0
    assert ":5: skipped" in capsys.readouterr().err
    assert read_kinect_csv(dst).n_frames == 9


def test_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit):
        parser().parse_args(["smooth", "x.csv", "-o", "y.csv", "--alpha", "1.5"])
    assert "not in [0, 1]" in capsys.readouterr().err
    assert run("smooth", str(tmp_path / "missing.csv"), "-o", str(tmp_path / "o.csv")) == 1
    assert "cannot read" in capsys.readouterr().err


def test_tune_smoother_json_table_and_plot(tmp_path, capsys):
    src = tmp_path / "in.csv"
    synthetic_recording(src, n=90)
    js, png = tmp_path / "t.json", tmp_path / "t.png"
    code = run("tune-smoother", str(src), "--joints", "HandRight", "ElbowRight",
               "--step", "0.05", "--json", str(js), "--plot", str(png))
    assert code == 0
    cap = capsys.readouterr()
    assert "HandRight" in cap.out and "forecast_mse" in cap.out
    assert "tuning" in cap.err  # progress
    doc = json.loads(js.read_text())
    assert set(doc) == {"HandRight", "ElbowRight", "_meta"}
    hand = doc["HandRight"]
    for crit in ("smoothed_mse", "forecast_mse"):
        for where in ("global", "box"):
            cell = hand[crit][where]
            assert set(cell) == {"alpha", "gamma", "mse"}
            assert 0.01 <= cell["alpha"] <= 0.95 and cell["mse"] > 0
        assert 0.10 <= hand[crit]["box"]["alpha"] <= 0.30
    assert hand["smoothed_mse"]["global"]["alpha"] == pytest.approx(0.91)  # top of the grid
    assert 0.01 <= hand["balanced"]["alpha"] <= 0.95
    assert 0.01 <= hand["balanced"]["gamma"] <= 0.95
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_tuned_json_deploys_as_per_joint_factors(tmp_path, capsys):
    """`lfd tune-smoother --json` output is what the smoother's `params` reads: the tuned
    joints get the chosen criterion's optimum, the others keep the global factors."""
    src = tmp_path / "in.csv"
    synthetic_recording(src, n=90)
    js = tmp_path / "t.json"
    assert run("tune-smoother", str(src), "--joints", "HandRight", "ElbowRight",
               "--step", "0.05", "--json", str(js), "--quiet") == 0
    capsys.readouterr()
    doc = json.loads(js.read_text())
    c = SmootherConfig(alpha=0.5, gamma=0.7, params=str(js))
    assert c.joints == {j: {"alpha": doc[j]["balanced"]["alpha"],
                            "gamma": doc[j]["balanced"]["gamma"]}
                        for j in ("HandRight", "ElbowRight")}
    alpha, gamma = c.factor_arrays()
    assert alpha[J["HandRight"]] == doc["HandRight"]["balanced"]["alpha"]
    assert gamma[J["ElbowRight"]] == doc["ElbowRight"]["balanced"]["gamma"]
    others = np.ones(N_JOINTS, bool)
    others[[J["HandRight"], J["ElbowRight"]]] = False
    assert (alpha[others] == 0.5).all() and (gamma[others] == 0.7).all()
    # Another criterion, and an explicit per-joint entry over the file's.
    c = SmootherConfig(params=str(js), params_criterion="forecast_mse.global",
                       joints={"HandRight": {"gamma": 0.9}, "Head": {"alpha": 0.2}})
    assert c.joints["HandRight"] == {"alpha": doc["HandRight"]["forecast_mse"]["global"]["alpha"],
                                     "gamma": 0.9}
    assert c.joints["Head"] == {"alpha": 0.2}
    assert c.factor_arrays()[1][J["Head"]] == c.gamma  # gamma not given for Head: global


def test_smoother_config_per_joint_from_toml_and_command_line(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text("[smoother]\nalpha = 0.5\n[smoother.joints.HandRight]\n"
                    "alpha = 0.78\ngamma = 0.885\n")
    c = cfg.load(SmootherConfig, toml, "smoother")
    assert c.alpha == 0.5 and c.joints == {"HandRight": {"alpha": 0.78, "gamma": 0.885}}
    alpha, gamma = c.factor_arrays()
    assert alpha[J["HandRight"]] == 0.78 and gamma[J["HandRight"]] == 0.885
    assert alpha[J["HandLeft"]] == 0.5 and gamma[J["HandLeft"]] == c.gamma
    c = cfg.load(SmootherConfig, toml, "smoother", {"joints": "HandLeft.gamma=0.6"})
    assert c.joints == {"HandLeft": {"gamma": 0.6}}  # the flag replaces the table


@pytest.mark.parametrize(("table", "message"), [
    ({"joints": {"Hand": {"alpha": 0.7}}}, "unknown joint 'Hand'; valid joints: SpineBase"),
    ({"joints": {"HandRight": {"alpah": 0.7}}}, "joints.HandRight: unknown field.*alpah"),
    ({"joints": {"HandRight": {"alpha": 1.5}}}, r"joints.HandRight.alpha must be in \(0, 1\]"),
    ({"joints": {"HandRight": {"gamma": 0.0}}}, r"joints.HandRight.gamma must be in \(0, 1\]"),
    ({"joints": "HandRight=0.7"}, "not JOINT.alpha=V"),
    ({"joints": "HandRight.alpha=x"}, "joints.HandRight.alpha must be a number"),
    ({"alpha": 0.0}, r"alpha must be in \(0, 1\]"),
    ({"params_criterion": "best"}, "params_criterion must be one of balanced"),
    ({"params": "/no/such/tuned.json"}, "cannot read smoother params /no/such/tuned.json"),
])
def test_smoother_config_refuses_bad_factors(table, message):
    with pytest.raises(cfg.ConfigError, match=message):
        cfg.build(SmootherConfig, table)


@pytest.mark.parametrize(("doc", "message"), [
    ({"HandRigt": {"balanced": {"alpha": 0.5, "gamma": 0.5}}}, "unknown joint 'HandRigt'"),
    ({"HandRight": {"forecast_mse": {}}}, "joint HandRight has no balanced alpha and gamma"),
    ({"HandRight": {"balanced": {"alpha": 2.0, "gamma": 0.5}}}, "HandRight.alpha must be in"),
    ({"_meta": {}}, "no joints in it"),
    ([1, 2], "want a JSON object of joints"),
])
def test_params_file_refused_by_name(tmp_path, doc, message):
    js = tmp_path / "tuned.json"
    js.write_text(json.dumps(doc))
    with pytest.raises(cfg.ConfigError, match=message) as err:
        cfg.build(SmootherConfig, {"params": str(js)})
    assert str(js) in str(err.value)  # the file is named
    js.write_text("{not json")
    with pytest.raises(cfg.ConfigError, match="is not valid JSON"):
        cfg.build(SmootherConfig, {"params": str(js)})


def test_map_writes_angles_and_reports_failures(tmp_path, capsys):
    src, dst = tmp_path / "in.csv", tmp_path / "map.csv"
    synthetic_recording(src, n=30, hang_frames=(10, 11))
    assert run("map", str(src), "-o", str(dst)) == 0
    out = capsys.readouterr().out
    assert "2 with an arm that could not be mapped" in out
    assert "parallel to the body axis" in out
    rows = dst.read_text().splitlines()
    assert rows[0] == ("t,right_s0,right_s1,right_e0,right_e1,left_s0,left_s1,left_e0,"
                       "left_e1")
    assert len(rows) == 31
    cells = [r.split(",") for r in rows[1:]]
    assert all(len(c) == 9 for c in cells)
    assert float(cells[0][0]) == 0.0 and float(cells[3][0]) == pytest.approx(0.1, abs=1e-6)
    assert cells[10][1:5] == ["", "", "", ""] and cells[10][5] != ""
    vals = np.array([[float(v) for v in c[1:]] for i, c in enumerate(cells) if i not in (10, 11)])
    assert np.isfinite(vals).all()
    lo = np.tile(LOWER[:4], 2)
    hi = np.tile(UPPER[:4], 2)
    assert np.all(vals >= lo) and np.all(vals <= hi)


def test_map_mirror_smooth_and_no_clamp(tmp_path, capsys):
    src = tmp_path / "in.csv"
    synthetic_recording(src, n=30)

    def table(*extra: str) -> np.ndarray:
        dst = tmp_path / "m.csv"
        assert run("map", str(src), "-o", str(dst), *extra) == 0
        return np.loadtxt(dst, delimiter=",", skiprows=1)

    plain = table("--no-clamp")
    mirrored = table("--no-clamp", "--mirror")
    np.testing.assert_allclose(mirrored[:, 5:9], plain[:, 1:5] * [-1, 1, -1, 1], atol=2e-6)
    np.testing.assert_allclose(mirrored[:, 1:5], plain[:, 5:9] * [-1, 1, -1, 1], atol=2e-6)
    clamped = table()
    assert (plain[:, 2] > UPPER[1]).any()  # the arms hang low: S1 beyond its limit
    assert clamped[:, 2].max() <= UPPER[1]
    smoothed = table("--smooth", "--alpha", "0.3", "--gamma", "0.85")
    assert smoothed.shape == plain.shape
    assert np.abs(smoothed - clamped).max() > 1e-4
    assert "mirror mode" in capsys.readouterr().out


def test_map_real_recording(tmp_path, capsys):
    d = shared_data_dir()
    if d is None:
        print("skip reason: kinect-gestures data dir absent (set LFD_SHARED_DIR)")
        pytest.skip("kinect-gestures data dir absent (set LFD_SHARED_DIR)")
    src = sorted(d.glob("*.csv"))[0]
    dst = tmp_path / "m.csv"
    assert run("map", str(src), "-o", str(dst), "--smooth") == 0
    rows = dst.read_text().splitlines()
    assert len(rows) == read_kinect_csv(src).n_frames + 1
