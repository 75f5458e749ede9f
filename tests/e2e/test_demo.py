"""The end-to-end check of `lfd demo --fast`: the whole mission on one machine (every node its
own process on loopback Zenoh), seated by ground truth, with the summary and the MCAP file."""


from __future__ import annotations

import json
import subprocess
import sys
import time

from mcap.reader import make_reader

from services.recorder.mcap_io import read_recording
from services.runtime import free_port


def test_lfd_demo_fast_seats_the_block(tmp_path) -> None:
    out = tmp_path / "demo-out"
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "lfd.cli", "demo", "--fast", "--out", str(out),
                           "--port", str(free_port()), "--timeout", "400"],
                          capture_output=True, text=True, timeout=900)
    wall = time.monotonic() - t0
    print(proc.stdout[-4000:])
    print(proc.stderr[-3000:])
    summary = json.loads((out / "summary.json").read_text())
    print(f"lfd demo --fast: exit {proc.returncode} in {wall:.0f} s; summary {summary}")
    assert proc.returncode == 0, summary.get("cause")
    assert summary["seated"] is True and summary["success"] is True
    for field in ("peak_force_n", "alignment_error_mm", "stages", "n_demos", "n_states", "metrics",
                  "wall_s"):
        assert field in summary, field
    assert summary["n_demos"] == 3
    with open(out / "session.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "lfd/baxter/task/status" in topics
    states = [r.message.state for r in read_recording(out / "session.mcap",
                                                      keys={"lfd/baxter/task/status"})]
    for expected in ("teach/recording", "learn", "reproduce/insert/descend", "done"):
        assert any(s.startswith(expected) for s in states), (expected, sorted(set(states)))
    # Every transition is on the channel: each status follows from the one before it.
    transitions = [r.message for r in read_recording(out / "session.mcap",
                                                     keys={"lfd/baxter/task/status"})
                   if not r.message.detail.get("repeat") and r.message.trigger != "startup"]
    for before, after in zip(transitions, transitions[1:], strict=False):
        assert after.previous == before.state, (before.state, after.previous, after.state)
    assert (out / "reproduction.mp4").stat().st_size > 10_000
    assert (out / "learned_assembly.png").stat().st_size > 10_000
