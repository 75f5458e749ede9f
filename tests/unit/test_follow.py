"""`lfd follow`'s pure parts: the following metrics and the replayed person's placement."""

from __future__ import annotations

import numpy as np
import pytest

from lfd.follow import MAPPED_NAMES, follow_metrics, format_summary
from protocol.kinect import JOINT_INDEX, NOT_TRACKED, PUPPET_JOINTS, TRACKED
from protocol.kinect_csv import KinectRecording
from sim_bridge.skeleton_replay import LEVEL_KINECT_TO_BASE, puppet_positions, puppet_state


def _targets(t: np.ndarray) -> np.ndarray:
    q = np.zeros((t.size, 7))
    q[:, 0] = 0.4 * np.sin(2.0 * t)
    q[:, 3] = 1.0 + 0.3 * np.cos(3.0 * t)
    return q


def test_metrics_find_the_lag_of_a_delayed_copy() -> None:
    """The arm repeats its 30 Hz targets 0.12 s late: the best lag is 0.12 s, where the error
    is only the staircase of the target samples, far below the error at no lag."""
    tt = np.arange(0, 6, 1 / 30)
    st = np.arange(0.5, 6, 0.01)
    sq = _targets(st - 0.12)
    m = follow_metrics(tt, _targets(tt), st, sq, tt, _targets(tt))
    assert m["best_lag_s"] == pytest.approx(0.12, abs=0.015)
    assert max(m["rms_deg_at_best_lag"].values()) < 0.4 * max(m["rms_deg_no_lag"].values())
    assert m["rms_deg_no_lag"]["s0"] > 1.0
    assert m["limited_share"] == 0.0
    assert m["scored_samples"] == st.size
    assert set(m["rms_deg_no_lag"]) == set(MAPPED_NAMES)


def test_metrics_count_commands_cut_short_and_skip_stale_targets() -> None:
    tt = np.arange(0, 2, 1 / 30)
    tq = _targets(tt)
    cq = tq.copy()
    cq[::2, 1] += 0.01  # every other command differs from its target by 10 mrad
    # Joint states go on for 1 s after the last target: those are not scored (stale).
    st = np.arange(0, 3, 0.01)
    m = follow_metrics(tt, tq, st, np.zeros((st.size, 7)), tt, cq)
    assert m["limited_share"] == pytest.approx(0.5, abs=0.02)
    assert m["scored_samples"] == int(np.sum(st <= tt[-1] + 0.2 + 1e-9))


def test_metrics_refuse_mismatched_or_unordered_input() -> None:
    t = np.arange(5.0)
    with pytest.raises(ValueError, match="target: 5 times but 4"):
        follow_metrics(t, np.zeros((4, 7)), t, np.zeros((5, 7)), t, np.zeros((5, 7)))
    with pytest.raises(ValueError, match="state times must be ascending"):
        follow_metrics(t, np.zeros((5, 7)), t[::-1], np.zeros((5, 7)), t, np.zeros((5, 7)))


def test_metrics_without_targets_say_nothing_was_scored() -> None:
    m = follow_metrics(np.zeros(0), np.zeros((0, 7)), np.arange(3.0), np.zeros((3, 7)),
                       np.zeros(0), np.zeros((0, 7)))
    assert m["scored_samples"] == 0
    assert "no joint states scored" in format_summary({
        **m, "frames_sent": 3, "mapped_ok": 0, "mapped_frames": 0, "not_mapped": {},
        "follow_ends": []})


def _recording(n: int = 20) -> KinectRecording:
    rng = np.random.default_rng(3)
    pos = rng.normal(0.0, 0.3, size=(n, 25, 3)) + np.array([0.0, 0.0, 2.7])
    states = np.full((n, 25), TRACKED, dtype=np.int8)
    states[3, JOINT_INDEX["HandRight"]] = NOT_TRACKED
    return KinectRecording(source="synthetic", ticks=np.arange(n) * 333_333,
                           t=np.arange(n) / 30.0, positions=pos, states=states)


def test_the_replayed_person_stands_where_asked_and_keeps_their_shape() -> None:
    rec = _recording()
    stand = np.array([1.8, 0.1, -0.03])
    base = puppet_positions(rec, stand)
    spine = base[:, JOINT_INDEX["SpineBase"]]
    np.testing.assert_allclose(np.median(spine, axis=0), stand, atol=1e-12)
    # A rigid placement: every vector between two joints keeps its length.
    i, j = JOINT_INDEX["ShoulderRight"], JOINT_INDEX["ElbowRight"]
    np.testing.assert_allclose(np.linalg.norm(base[:, i] - base[:, j], axis=1),
                               np.linalg.norm(rec.positions[:, i] - rec.positions[:, j], axis=1))
    # The Kinect's up is the base frame's up; its x (the person's right) is the base's +y.
    np.testing.assert_allclose(LEVEL_KINECT_TO_BASE @ [0, 1, 0], [0, 0, 1])
    np.testing.assert_allclose(LEVEL_KINECT_TO_BASE @ [1, 0, 0], [0, 1, 0])
    assert np.isnan(base[3, JOINT_INDEX["HandRight"]]).all()  # not seen: no position


def test_a_puppet_pose_leaves_out_the_joints_not_seen() -> None:
    base = puppet_positions(_recording(), [1.8, 0.0, -0.03])
    pose = puppet_state(base[3], 123)
    assert pose is not None and "hand_right" not in pose.names
    assert set(pose.names) == set(PUPPET_JOINTS) - {"hand_right"}
    assert pose.header.stamp_ns == 123 and pose.points.numpy().shape == (len(pose.names), 3)
    assert puppet_state(np.full((25, 3), np.nan), 0) is None


def test_a_recording_without_spine_base_cannot_be_placed() -> None:
    rec = _recording()
    rec.states[:, JOINT_INDEX["SpineBase"]] = NOT_TRACKED
    with pytest.raises(ValueError, match="never sees SpineBase"):
        puppet_positions(rec, [1.8, 0.0, -0.03])
