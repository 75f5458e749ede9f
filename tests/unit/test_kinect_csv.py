"""Kinect CSV reader/writer: real files, round trips, malformed lines."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.kinect import N_JOINTS
from protocol.kinect_csv import (
    N_FIELDS,
    KinectCsvError,
    format_kinect_lines,
    parse_kinect_lines,
    read_kinect_csv,
    seconds_to_ticks,
    shared_data_dir,
    write_kinect_csv,
)


def make_lines(n: int = 4, t0: int = 89810293609, seed: int = 0) -> list[str]:
    rng = np.random.default_rng(seed)
    ticks = t0 + 333_000 * np.arange(n)
    pos = np.round(rng.normal(size=(n, N_JOINTS, 3)), 6)
    states = rng.integers(0, 3, size=(n, N_JOINTS))
    return format_kinect_lines(ticks, pos, states)


def data_dir() -> Path:
    d = shared_data_dir()
    if d is None:
        print("skip reason: kinect-gestures data dir absent (set LFD_SHARED_DIR)")
        pytest.skip("kinect-gestures data dir absent (set LFD_SHARED_DIR)")
    return d


def test_reads_real_recordings():
    files = sorted(data_dir().glob("*.csv"))
    assert len(files) == 6
    for f in files:
        rec = read_kinect_csv(f, strict=True)
        assert rec.skipped == []
        assert rec.positions.shape == (rec.n_frames, N_JOINTS, 3)
        assert rec.positions.dtype == np.float64
        assert rec.states.dtype == np.int8 and rec.states.shape == (rec.n_frames, N_JOINTS)
        assert rec.t[0] == 0.0 and np.all(np.diff(rec.t) > 0)
        assert np.median(np.diff(rec.t)) == pytest.approx(0.033, abs=0.002)
        assert set(np.unique(rec.states)) <= {0, 1, 2}
        # Kinect frame: the teacher's right shoulder is on the sensor's left (+x).
        assert np.median(rec.positions[:, 8, 0] - rec.positions[:, 4, 0]) > 0.2


def test_real_round_trip_is_exact(tmp_path):
    f = sorted(data_dir().glob("*.csv"))[0]
    rec = read_kinect_csv(f)
    out = tmp_path / "copy.csv"
    write_kinect_csv(out, rec.ticks, rec.positions, rec.states)
    back = read_kinect_csv(out, strict=True)
    np.testing.assert_array_equal(back.ticks, rec.ticks)
    np.testing.assert_array_equal(back.positions, rec.positions)
    np.testing.assert_array_equal(back.states, rec.states)
    # Same text as the original, line for line.
    assert out.read_text().split() == f.read_text().split()


def test_format_has_trailing_comma_and_field_count():
    line = make_lines(1)[0]
    assert line.endswith(",")
    assert len(line.split(",")) == N_FIELDS + 1


def test_time_in_seconds_from_first_frame():
    rec = parse_kinect_lines(make_lines(3, t0=1000))
    np.testing.assert_allclose(rec.t, [0.0, 0.0333, 0.0666])
    np.testing.assert_array_equal(seconds_to_ticks(rec.t, 1000), rec.ticks)


def test_line_without_trailing_comma_and_blank_lines():
    lines = make_lines(3)
    lines[1] = lines[1].rstrip(",")
    rec = parse_kinect_lines(["", *lines, "   "], strict=True)
    assert rec.n_frames == 3


@pytest.mark.parametrize(("mutate", "reason"), [
    (lambda s: s.rsplit(",", 3)[0] + ",", "expected 101 fields"),
    (lambda s: s.replace(",", ",abc,", 1).rsplit(",", 2)[0] + ",", "is not a number"),
    (lambda s: "12x" + s[3:], "timestamp"),
    (lambda s: s[:-2] + "7,", "tracking state 7"),
    (lambda s: s[:-2] + "x,", "tracking state 'x'"),
])
def test_malformed_lines_are_reported_and_skipped(mutate, reason):
    lines = make_lines(4)
    lines[2] = mutate(lines[2])
    rec = parse_kinect_lines(lines, source="demo.csv")
    assert rec.n_frames == 3
    assert len(rec.skipped) == 1
    assert rec.skipped[0].line == 3
    assert reason in rec.skipped[0].reason
    with pytest.raises(KinectCsvError) as err:
        parse_kinect_lines(lines, source="demo.csv", strict=True)
    assert err.value.line == 3 and err.value.source == "demo.csv"
    assert "demo.csv:3:" in str(err.value)


def test_infinite_coordinate_and_nan():
    lines = make_lines(3)
    parts = lines[1].split(",")
    parts[1] = "inf"
    lines[1] = ",".join(parts)
    parts = lines[2].split(",")
    parts[2] = "nan"
    lines[2] = ",".join(parts)
    rec = parse_kinect_lines(lines)
    assert [s.line for s in rec.skipped] == [2]
    assert "infinite" in rec.skipped[0].reason
    assert np.isnan(rec.positions[1, 0, 1])  # NaN is a value ("no data"), kept


def test_non_increasing_timestamp_is_malformed():
    lines = make_lines(3)
    lines.insert(2, lines[0])
    rec = parse_kinect_lines(lines)
    assert rec.n_frames == 3
    assert rec.skipped[0].line == 3 and "does not increase" in rec.skipped[0].reason


def test_read_file_with_bad_lines_and_strict(tmp_path):
    lines = make_lines(5)
    lines[3] = "garbage"
    p = tmp_path / "bad.csv"
    p.write_text("\n".join(lines) + "\n")
    rec = read_kinect_csv(p)
    assert rec.n_frames == 4 and rec.skipped[0].line == 4
    with pytest.raises(KinectCsvError, match=r"bad\.csv:4"):
        read_kinect_csv(p, strict=True)
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(KinectCsvError, match="UTF-8"):
        read_kinect_csv(p)


def test_empty_input():
    rec = parse_kinect_lines([])
    assert rec.n_frames == 0
    assert rec.positions.shape == (0, N_JOINTS, 3) and rec.t.shape == (0,)


def test_writer_checks_shapes(tmp_path):
    with pytest.raises(ValueError, match="shapes"):
        write_kinect_csv(tmp_path / "x.csv", np.arange(2), np.zeros((3, N_JOINTS, 3)),
                         np.zeros((3, N_JOINTS)))


def test_shared_data_dir_env(tmp_path, monkeypatch):
    (tmp_path / "data" / "kinect-gestures").mkdir(parents=True)
    monkeypatch.setenv("LFD_SHARED_DIR", str(tmp_path))
    assert shared_data_dir() == tmp_path / "data" / "kinect-gestures"
    monkeypatch.setenv("LFD_SHARED_DIR", str(tmp_path / "nowhere"))
    assert shared_data_dir() is None


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 5), seed=st.integers(0, 10_000),
       scale=st.sampled_from([1e-6, 1e-3, 1.0, 7.5]))
def test_property_round_trip(n, seed, scale):
    rng = np.random.default_rng(seed)
    ticks = np.cumsum(rng.integers(1, 10**6, size=n)) + 10**10
    pos = rng.normal(size=(n, N_JOINTS, 3)) * scale
    pos = np.array([[[float(f"{v:.7g}") for v in xyz] for xyz in f] for f in pos])
    states = rng.integers(0, 3, size=(n, N_JOINTS)).astype(np.int8)
    rec = parse_kinect_lines(format_kinect_lines(ticks, pos, states), strict=True)
    np.testing.assert_array_equal(rec.ticks, ticks)
    np.testing.assert_array_equal(rec.positions, pos)
    np.testing.assert_array_equal(rec.states, states)
