"""The bridge's command checks (pure) and the `lfd sim` / `lfd skeleton-replay` commands."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lfd.cli import main  # noqa: E402
from protocol import baxter  # noqa: E402
from protocol.arrays import NDArray  # noqa: E402
from protocol.kinect_csv import parse_kinect_lines  # noqa: E402
from protocol.messages import GripperCommand, JointCommand, PuppetState  # noqa: E402
from sim_bridge.commands import (  # noqa: E402
    CommandRefused,
    check_gripper_command,
    check_joint_command,
    puppet_points,
)
from sim_bridge.node import SimBridgeConfig  # noqa: E402
from sim_bridge.skeleton_replay import SkeletonReplayConfig, frame_offsets  # noqa: E402

RIGHT = list(baxter.arm_joint_names("right"))


def _cmd(q, names=RIGHT, arm="right") -> JointCommand:
    return JointCommand(arm=arm, names=list(names), positions=NDArray.of(np.asarray(q, float)))


def test_joint_command_accepted_in_any_order_and_reordered() -> None:
    q = np.array([0.1, -0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    got = check_joint_command("right", _cmd(q[::-1], RIGHT[::-1]))
    np.testing.assert_array_equal(got, q)
    # Within the tolerance past a limit: accepted (the simulator clamps).
    edge = q.copy()
    edge[0] = baxter.UPPER[0] + 5e-4
    assert check_joint_command("right", _cmd(edge))[0] == edge[0]


@pytest.mark.parametrize("key_arm, msg, code, hold, words", [
    ("right", _cmd(np.zeros(7), RIGHT[:6] + ["left_w2"]), "bad_joint_names", "right",
     ["left_w2", "missing ['right_w2']"]),
    ("right", _cmd(np.zeros(8), RIGHT + ["right_s0"]), "bad_joint_names", "right", ["repeated"]),
    ("right", _cmd([0, 0, 0, 2.7, 0, 0, 0]), "beyond_limits", "right", ["right_e1=2.7000"]),
    ("right", _cmd(np.zeros(7), list(baxter.arm_joint_names("left")), arm="left"), "wrong_arm",
     "right", ["'left'"]),
    ("middle", _cmd(np.zeros(7), arm="middle"), "wrong_arm", None, ["'middle'"]),
])
def test_bad_joint_commands_are_refused_naming_the_problem(key_arm, msg, code, hold, words) -> None:
    with pytest.raises(CommandRefused) as info:
        check_joint_command(key_arm, msg)
    assert info.value.code == code and info.value.hold == hold
    for w in words:
        assert w in str(info.value)


def test_nan_commands_never_decode() -> None:
    with pytest.raises(ValueError, match="NaN"):
        _cmd([np.nan, 0, 0, 0, 0, 0, 0])


def test_gripper_commands() -> None:
    assert check_gripper_command("left", GripperCommand(arm="left", command="close")) == (
        "left", "close", 0.0)
    ok = GripperCommand(arm="right", command="position", position=0.03)
    assert check_gripper_command("right", ok) == ("right", "position", 0.03)
    with pytest.raises(CommandRefused, match="opening") as info:
        check_gripper_command("right", GripperCommand(arm="right", command="position", position=0.2))
    assert info.value.code == "beyond_limits"
    with pytest.raises(CommandRefused) as info:
        check_gripper_command("right", GripperCommand(arm="left", command="open"))
    assert info.value.code == "wrong_arm"


def test_puppet_names_accept_kinect_and_snake_case() -> None:
    msg = PuppetState(names=["HandLeft", "spine_base", "SpineShoulder"],
                      points=NDArray.of(np.arange(9.0).reshape(3, 3)))
    assert sorted(puppet_points(msg)) == ["hand_left", "spine_base", "spine_shoulder"]


@pytest.mark.parametrize("field, value", [("speed", 0.0), ("state_rate_hz", 200.0),
                                          ("head_rate_hz", -1.0), ("head_width", 0),
                                          ("command_timeout_s", -0.1), ("motion", "dance")])
def test_bridge_config_is_validated(field, value) -> None:
    with pytest.raises(ValueError, match=field):
        SimBridgeConfig(**{field: value})


def test_replay_config_and_timing() -> None:
    with pytest.raises(ValueError, match="file"):
        SkeletonReplayConfig()
    line = "{t}," + "0.1,0.2,2.0,2," * 25
    rec = parse_kinect_lines([line.format(t=t) for t in (1000, 334000, 667000, 1333000)])
    t, period = frame_offsets(rec, 30.0)
    np.testing.assert_allclose(t, np.arange(4) / 30)
    assert period == pytest.approx(4 / 30)
    t, period = frame_offsets(rec, 0.0)  # recorded: 33.3 ms twice, then a dropped frame
    np.testing.assert_allclose(t, [0, 0.0333, 0.0666, 0.1332])
    assert period == pytest.approx(0.1332 + 0.0333)  # one usual interval after the last


# --------------------------------------------------------------------------- CLI

def test_lfd_sim_fast_prints_the_real_time_factor(capsys) -> None:
    assert main(["sim", "--scene", "assembly", "--fast", "--duration", "1"]) == 0
    out = capsys.readouterr().out
    assert "real-time factor" in out
    rtf = float(out.strip().rsplit(" ", 1)[-1])
    assert rtf > 0  # speed-independent: a factor it measured; how fast is bench/sim_rtf.py's


def test_lfd_sim_snapshot_and_video(tmp_path, capsys) -> None:
    png = tmp_path / "s.png"
    assert main(["sim", "--scene", "assembly", "--snapshot", str(png)]) == 0
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (480, 1280, 3)
    assert img.std() > 20  # a picture, not a blank frame
    mp4 = tmp_path / "v.mp4"
    assert main(["sim", "--scene", "grasp", "--video", str(mp4), "--duration", "0.2"]) == 0
    cap = cv2.VideoCapture(str(mp4))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert n == 6


def test_lfd_sim_and_replay_errors(tmp_path, capsys) -> None:
    assert main(["sim", "--scene", "nowhere"]) == 2
    assert "unknown scene" in capsys.readouterr().err
    assert main(["skeleton-replay", str(tmp_path / "missing.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sim", "--speed", "2", "--fast"])
