"""What `lfd info` and `lfd replay --keys/--start/--end` read from a recording: counts per
key, first and last times, cut-short files, key and time filters, and bad arguments."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from protocol.arrays import NDArray
from protocol.keys import Keys
from protocol.messages import SkeletonFrame, TaskCommand
from services.recorder.mcap_io import (
    McapRecorder,
    first_log_time,
    read_recording,
    recording_info,
)
from services.recorder.node import ReplayConfig

KEYS = Keys()
T0 = 1_700_000_000_000_000_000  # ns, log time of the first message


def _record(path) -> None:
    """10 s: skeleton frames at 30 Hz, a task command every second."""
    rec = McapRecorder(path)
    frame = SkeletonFrame(positions=NDArray.of(np.zeros((25, 3))),
                          states=NDArray.of(np.full(25, 2, np.uint8)))
    for i in range(301):
        t = T0 + round(i * 1e9 / 30)
        rec.write(KEYS.skeleton_raw, frame, log_time_ns=t)
        if i % 30 == 0:
            rec.write(KEYS.task_cmd, TaskCommand(command="teach", skill=str(i // 30)), log_time_ns=t)
    rec.close()


def test_info_counts_each_key(tmp_path) -> None:
    path = tmp_path / "r.mcap"
    _record(path)
    info = recording_info(path)
    assert info.complete and info.messages == 301 + 11
    assert info.start_ns == T0 and info.duration_s == pytest.approx(10.0)
    by_key = {c.key: c for c in info.channels}
    skel, cmd = by_key[KEYS.skeleton_raw], by_key[KEYS.task_cmd]
    assert (skel.type_name, skel.count, cmd.type_name, cmd.count) == (
        "SkeletonFrame", 301, "TaskCommand", 11)
    assert skel.rate_hz == pytest.approx(30.0) and cmd.rate_hz == pytest.approx(1.0)
    assert skel.nbytes > 300 * 100 and cmd.first_ns == T0 and first_log_time(path) == T0


def test_info_of_a_file_cut_short(tmp_path) -> None:
    path = tmp_path / "r.mcap"
    _record(path)
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # as a recorder killed mid-write leaves it
    info = recording_info(cut)
    assert not info.complete and info.messages < 312


def test_read_recording_filters_keys_and_time(tmp_path) -> None:
    path = tmp_path / "r.mcap"
    _record(path)
    only_cmd = list(read_recording(path, keys={KEYS.task_cmd}))
    assert [r.message.skill for r in only_cmd] == [str(i) for i in range(11)]
    cfg = ReplayConfig(input=str(path), keys=[KEYS.prefix + "sensors/**"])
    skel = list(read_recording(path, keys=cfg.key_filter()))
    assert len(skel) == 301 and {r.key for r in skel} == {KEYS.skeleton_raw}
    window = list(read_recording(path, start_ns=T0 + 2_000_000_000, end_ns=T0 + 4_000_000_000))
    assert {r.message.skill for r in window if r.key == KEYS.task_cmd} == {"2", "3", "4"}
    assert all(T0 + 2e9 <= r.log_time_ns <= T0 + 4e9 for r in window)


@pytest.mark.parametrize("fields, field", [
    ({"keys": ["lfd//baxter"]}, "keys"),
    ({"start_s": -1.0}, "start_s"),
    ({"end_s": float("nan")}, "end_s"),
    ({"start_s": 5.0, "end_s": 2.0}, "end_s"),
    ({"speed": 0.0}, "speed"),
])
def test_replay_config_refuses_bad_fields(fields, field, tmp_path) -> None:
    with pytest.raises(ValueError, match=field):
        ReplayConfig(input=str(tmp_path / "r.mcap"), **fields)


def _lfd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lfd.cli", *args], capture_output=True,
                          text=True, timeout=60)


def test_lfd_info_prints_and_refuses(tmp_path) -> None:
    path = tmp_path / "r.mcap"
    _record(path)
    out = _lfd("info", str(path))
    assert out.returncode == 0, out.stderr
    assert "312 messages on 2 keys, 10.0 s" in out.stdout
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("sensors/skeleton/raw"))
    assert line.split()[1:4] == ["SkeletonFrame", "301", "30.0"]
    js = json.loads(_lfd("info", str(path), "--json").stdout)
    assert js["messages"] == 312 and js["complete"] is True
    missing = _lfd("info", str(tmp_path / "nope.mcap"))
    assert missing.returncode == 2 and "nope.mcap" in missing.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    bad = _lfd("info", str(junk))
    assert bad.returncode == 2 and "is not an MCAP file" in bad.stderr
    bad = _lfd("replay", str(junk), "--port", "1")
    assert bad.returncode == 2 and "is not an MCAP file" in bad.stderr
    with pytest.raises(ValueError, match="not an MCAP file"):
        list(read_recording(junk))
