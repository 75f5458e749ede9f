"""`lfd eval` refuses bad arguments with a message naming them, before starting anything."""

from __future__ import annotations

import subprocess
import sys

from tests.helpers import REPO


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", "eval", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def test_no_trials_is_refused() -> None:
    res = run("--trials", "0")
    assert res.returncode == 2 and "--trials must be at least 1" in res.stderr


def test_a_model_directory_without_a_model_is_refused(tmp_path) -> None:
    res = run("--trials", "1", "--model", str(tmp_path), "--out", str(tmp_path / "out"))
    assert res.returncode == 2 and "holds no learned model" in res.stderr
    assert str(tmp_path) in res.stderr
