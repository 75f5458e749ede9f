"""Forward kinematics of one Baxter arm (protocol/kinematics.py): the cached chain and the
Jacobian against the reference FK, known hand poses, the rotation helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from protocol import kinematics
from protocol.baxter import LOWER, UPPER, forward_kinematics
from services.executor import ik

RNG_SEED = 20240601
# The executor's working posture (services/executor/ik.py NEUTRAL_DOWN_RIGHT, found with
# solve_down): the right hand at (0.65, -0.45, 0.10) m pointing down, the left arm mirrored.
NEUTRAL_RIGHT = (-0.17772, -0.43249, 1.0159, 1.58623, -1.08071, 1.06472, 0.369)
MIRROR = (-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0)


def _ref_hand(arm: str, q: np.ndarray) -> np.ndarray:
    return forward_kinematics(arm, q)


@pytest.mark.parametrize("arm", ["right", "left"])
def test_cached_chain_matches_reference_fk(arm: str) -> None:
    rng = np.random.default_rng(RNG_SEED)
    qs = rng.uniform(LOWER, UPPER, size=(20, 7))
    batch = kinematics.fk_all(arm, qs)
    for q, poses in zip(qs, batch, strict=True):
        ref = forward_kinematics(arm, q, all_frames=True)
        assert np.abs(kinematics.fk_all(arm, q) - ref).max() < 1e-12
        assert np.abs(poses - ref).max() < 1e-12


def test_all_zero_hand_position_matches_design() -> None:
    # DESIGN.md §7: with all joints zero the right hand is at about (0.80, -0.99, 0.32).
    p = kinematics.fk_hand("right", np.zeros(7))[:3, 3]
    assert np.allclose(p, [0.80, -0.99, 0.32], atol=0.01)


@pytest.mark.parametrize("arm", ["right", "left"])
def test_jacobian_matches_finite_differences(arm: str) -> None:
    rng = np.random.default_rng(RNG_SEED + 1)
    eps = 1e-6
    for _ in range(5):
        q = rng.uniform(LOWER, UPPER)
        jac = kinematics.jacobian(kinematics.fk_all(arm, q))
        t0 = _ref_hand(arm, q)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = eps
            t1 = _ref_hand(arm, q + dq)
            v = (t1[:3, 3] - t0[:3, 3]) / eps
            w = Rotation.from_matrix(t1[:3, :3] @ t0[:3, :3].T).as_rotvec() / eps
            assert np.allclose(jac[:3, i], v, atol=1e-5)
            assert np.allclose(jac[3:, i], w, atol=1e-5)


@pytest.mark.parametrize("yaw", [-math.pi, -1.0, 0.0, 0.5, math.pi / 2, 3.0])
def test_down_rotation_points_down_at_yaw(yaw: float) -> None:
    r = kinematics.down_rotation(yaw)
    assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    assert np.allclose(r[:, 2], [0, 0, -1])
    assert np.isclose(math.remainder(kinematics.hand_yaw(r) - yaw, 2 * math.pi), 0.0, atol=1e-12)
    assert kinematics.down_angle(r) < 1e-9


def test_rotation_log_round_trip_including_near_pi() -> None:
    rng = np.random.default_rng(RNG_SEED + 2)
    vecs = [rng.normal(size=3) for _ in range(20)]
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    vecs += [axis * (math.pi - 1e-6), axis * math.pi, np.zeros(3), axis * 1e-9]
    for v in vecs:
        m = Rotation.from_rotvec(v).as_matrix()
        back = Rotation.from_rotvec(kinematics.rotation_log(m)).as_matrix()
        assert np.abs(back - m).max() < 1e-8


@pytest.mark.parametrize("arm", ["right", "left"])
def test_known_hand_pose_of_the_working_posture(arm: str) -> None:
    q = np.array(NEUTRAL_RIGHT) * (1.0 if arm == "right" else np.array(MIRROR))
    hand = kinematics.fk_hand(arm, q)
    sign = -1.0 if arm == "right" else 1.0
    assert np.allclose(hand[:3, 3], [0.65, sign * 0.45, 0.10], atol=1e-3)
    assert math.degrees(kinematics.down_angle(hand[:3, :3])) < 0.05
    # A batch gives each configuration's pose.
    batch = kinematics.fk_hand(arm, np.stack([q, np.zeros(7)]))
    assert batch.shape == (2, 4, 4) and np.allclose(batch[0], hand)


def test_chain_reach_and_unknown_arm() -> None:
    ch = kinematics.chain("right")
    rng = np.random.default_rng(RNG_SEED + 3)
    hands = kinematics.fk_hand("right", rng.uniform(LOWER, UPPER, size=(200, 7)))[:, :3, 3]
    assert np.linalg.norm(hands - ch.shoulder, axis=1).max() <= ch.max_reach
    with pytest.raises(ValueError, match="unknown arm"):
        kinematics.fk_all("middle", np.zeros(7))


def test_the_executor_solves_on_this_chain() -> None:
    """One chain, not two: the IK module solves on these functions and offers none of them."""
    assert not set(kinematics.__all__) & set(ik.__all__)
    assert all(getattr(ik, n) is getattr(kinematics, n) for n in ("fk_all", "jacobian", "chain"))
    assert kinematics.reference_check("left", np.full(7, 0.3)) < 1e-12
