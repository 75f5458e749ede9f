"""`lfd up`: nodes as child processes, restarted with back-off after a crash, all stopped on SIGTERM."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from services.runtime.supervisor import RestartPolicy, silent_for


def _nodes(port: int) -> dict[str, dict]:
    out = subprocess.run([sys.executable, "-m", "lfd.cli", "nodes", "--json", "--port", str(port),
                          "--wait", "1.2"], capture_output=True, text=True, timeout=20)
    return {r["node"]: r for r in json.loads(out.stdout or "[]") if r["alive"]}


def _wait_for(port: int, pred, timeout: float) -> dict[str, dict]:
    deadline = time.monotonic() + timeout
    rows: dict[str, dict] = {}
    while time.monotonic() < deadline:
        rows = _nodes(port)
        if pred(rows):
            return rows
    return rows


def test_up_restarts_a_killed_node_and_stops_all(port, tmp_path) -> None:
    sup = subprocess.Popen([sys.executable, "-m", "lfd.cli", "up", "--nodes", "smoother,recorder",
                            "--port", str(port), "--log-dir", str(tmp_path / "logs")],
                           cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        rows = _wait_for(port, lambda r: {"smoother", "recorder"} <= set(r) and all(
            r[n]["pid"] for n in ("smoother", "recorder")), 30)
        assert {"smoother", "recorder"} <= set(rows), rows
        old_pid = rows["smoother"]["pid"]
        os.kill(old_pid, signal.SIGKILL)
        killed = time.monotonic()
        rows = _wait_for(port, lambda r: r.get("smoother", {}).get("pid") not in (None, "", old_pid), 30)
        restarted_after = time.monotonic() - killed
        assert rows["smoother"]["pid"] != old_pid
        print(f"smoother back (new pid) {restarted_after:.1f} s after SIGKILL")
        assert (tmp_path / "logs" / "smoother.log").exists()
    finally:
        sup.send_signal(signal.SIGTERM)
        sup.wait(20)
    rows = _nodes(port)
    assert not rows, f"nodes still alive after the supervisor stopped: {rows}"


def test_restart_policy_validation() -> None:
    with pytest.raises(ValueError):
        RestartPolicy(backoff_initial_s=0)
    with pytest.raises(ValueError):
        RestartPolicy(backoff_initial_s=5, backoff_max_s=1)
    with pytest.raises(ValueError, match="hang_timeout_s"):
        RestartPolicy(hang_timeout_s=-1)


def test_silence_counts_only_after_health_from_this_run() -> None:
    policy = RestartPolicy(hang_timeout_s=5)
    assert silent_for(100.0, started=10.0, last_health=None, policy=policy) is None  # never heard
    assert silent_for(100.0, started=10.0, last_health=8.0, policy=policy) is None  # an earlier run
    assert silent_for(100.0, started=10.0, last_health=96.0, policy=policy) is None  # 4 s: fine
    assert silent_for(100.0, started=10.0, last_health=94.0, policy=policy) == 6.0  # hung
    assert silent_for(100.0, 10.0, 94.0, RestartPolicy(hang_timeout_s=0)) is None  # watchdog off


def test_up_kills_and_restarts_a_hung_node(port, tmp_path) -> None:
    sup = subprocess.Popen([sys.executable, "-m", "lfd.cli", "up", "--nodes", "smoother",
                            "--hang-timeout", "3", "--port", str(port), "--log-dir",
                            str(tmp_path / "logs")], cwd=tmp_path, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    stopped = None
    try:
        rows = _wait_for(port, lambda r: r.get("smoother", {}).get("pid"), 30)
        stopped = rows["smoother"]["pid"]
        os.kill(stopped, signal.SIGSTOP)  # alive, but silent: as a node whose loop is stuck
        frozen = time.monotonic()
        rows = _wait_for(port, lambda r: r.get("smoother", {}).get("pid") not in (None, "", stopped), 40)
        assert rows.get("smoother", {}).get("pid") not in (None, "", stopped), rows
        print(f"hung smoother replaced {time.monotonic() - frozen:.1f} s after it froze")
    finally:
        if stopped is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(stopped, signal.SIGCONT)
        sup.send_signal(signal.SIGTERM)
        _, err = sup.communicate(timeout=20)
    assert "published no health for" in err and "hung; killing it" in err, err
    with pytest.raises(ProcessLookupError):
        os.kill(stopped, 0)  # the frozen process is gone, not left behind
