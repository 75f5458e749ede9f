"""A real Kinect recording drives the simulated Baxter over real Zenoh, as `lfd follow` runs
it: skeleton replay (posing the puppet), smoother, mapper, executor in follow mode, simulator.

The recording waves the right hand: the robot's right arm must be brought onto the first
frame's pose before the recording plays, every played frame must map, the arm must move
with the wave (its measured S0-E1 follow the targets better at the best lag than a still arm
would), and the puppet must be posed from the recording.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from lfd import follow
from protocol.messages import PuppetState
from services.runtime import Node
from tests.helpers import running

RECORDING = "Ges01_wavehand.csv"


class PuppetProbe(Node):
    kind = "puppet_probe"
    inputs = ("puppet",)

    async def setup(self) -> None:
        self.hands: list[np.ndarray] = []
        self.subscribe(self.keys.puppet, self.on_puppet, delivery="fifo")

    def on_puppet(self, key: str, msg: PuppetState) -> None:
        if "hand_right" in msg.names:
            self.hands.append(msg.points.numpy()[msg.names.index("hand_right")])


@pytest.mark.slow
@pytest.mark.timeout(180)
async def test_a_recorded_wave_drives_the_robot_arm(bus, kinect_dir, tmp_path) -> None:
    opt = follow.FollowOptions(file=str(kinect_dir / RECORDING), out=str(tmp_path),
                               lead_in_s=15.0)
    probe = PuppetProbe(bus=bus)
    lines: list[str] = []
    async with running(probe):
        code, nodes, since = await follow.run_session(opt, bus, lines.append)
    print("\n".join(lines))
    assert code == 0, lines
    assert since is not None, "the recording never played"
    s = follow.summarise(opt, nodes, since)
    print(follow.format_summary(s))
    assert any("on the first frame's pose" in line for line in lines), \
        "the hold ended by its time limit, not because the arm reached the first pose"
    frames = nodes["replay"].recording.n_frames  # type: ignore[attr-defined]
    assert s["mapped_frames"] >= frames - 3 and s["mapped_ok"] >= s["mapped_frames"] - 3
    data = nodes["operator"].arrays(since)  # type: ignore[attr-defined]
    sweep = np.degrees(np.ptp(data["state_q"][:, :4], axis=0))
    assert sweep.max() > 40.0, f"the arm hardly moved: S0-E1 swept {sweep.round(1)} deg"
    # Against a still arm (holding the first target) the moving one is much closer.
    still = follow.follow_metrics(data["target_t"], data["target_q"], data["state_t"],
                                  np.repeat(data["target_q"][:1], data["state_t"].size, axis=0),
                                  data["cmd_t"], data["cmd_q"])
    moving = np.mean(np.square(list(s["rms_deg_at_best_lag"].values())))
    assert moving < 0.7 * np.mean(np.square(list(still["rms_deg_no_lag"].values())))
    assert 0.0 < s["limited_share"] <= 1.0  # a wave is faster than Baxter may move
    assert len(probe.hands) > frames / 2
    hands = np.stack(probe.hands)
    assert np.ptp(hands[:, 2]) > 0.4, "the puppet's right hand did not wave"


def test_lfd_follow_refuses_a_missing_recording(tmp_path) -> None:
    r = subprocess.run([sys.executable, "-m", "lfd.cli", "follow", str(tmp_path / "nope.csv"),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "nope.csv: no such file" in r.stderr
    assert not (tmp_path / "out").exists()


def test_lfd_follow_refuses_a_file_with_no_frames_before_starting(tmp_path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("hello,world\n1,2,3\n")
    r = subprocess.run([sys.executable, "-m", "lfd.cli", "follow", str(bad),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "bad.csv: no valid frames" in r.stderr and "nodes up" not in r.stdout
    assert not (tmp_path / "out").exists()
