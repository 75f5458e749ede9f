"""`lfd eval` refuses bad arguments with a message naming them, before starting anything."""

from __future__ import annotations

import subprocess
import sys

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
