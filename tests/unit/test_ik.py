"""IK for one Baxter arm: reach and refusal (the chain and Jacobian: tests/unit/test_kinematics.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from protocol import kinematics
from protocol.baxter import LOWER, UPPER, forward_kinematics
from services.executor import ik

RNG_SEED = 20240601
POS_TOL = 2e-3  # m: the acceptance goal of the brief
ORI_TOL = math.radians(1.0)


def _ref_hand(arm: str, q: np.ndarray) -> np.ndarray:
    return forward_kinematics(arm, q)


def _ori_error(r_a: np.ndarray, r_b: np.ndarray) -> float:
    return float(np.linalg.norm(Rotation.from_matrix(r_a @ r_b.T).as_rotvec()))


@pytest.mark.parametrize("arm", ["right", "left"])
def test_neutral_down_postures_point_down_inside_limits(arm: str) -> None:
    q = ik.neutral_down(arm)
    assert np.all(q > LOWER + 0.1) and np.all(q < UPPER - 0.1)
    hand = _ref_hand(arm, q)
    assert math.degrees(kinematics.down_angle(hand[:3, :3])) < 0.05
    sign = -1.0 if arm == "right" else 1.0
    assert np.allclose(hand[:3, 3], [0.65, sign * 0.45, 0.10], atol=1e-3)


def _near_down_poses(n: int, max_deg: float, seed: int) -> list[np.ndarray]:
    """FK hand poses of random in-limit configurations whose hand points roughly down."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = rng.uniform(LOWER, UPPER)
        t = _ref_hand("right", q)
        if math.degrees(kinematics.down_angle(t[:3, :3])) < max_deg:
            out.append(t)
    return out


def _check_solution(arm: str, r: ik.IKResult, p: np.ndarray, rot: np.ndarray | None) -> None:
    """An ok result really reaches the target (checked with the reference FK) within limits."""
    assert r.ok, r.reason
    assert np.all(r.q >= LOWER) and np.all(r.q <= UPPER)
    hand = _ref_hand(arm, r.q)
    assert np.linalg.norm(hand[:3, 3] - p) < POS_TOL
    if rot is not None:
        assert _ori_error(hand[:3, :3], rot) < ORI_TOL


def test_reaches_random_reachable_poses_anywhere_in_the_joint_range() -> None:
    # Whole joint range, hand within 30 deg of down: includes poses at joint limits and next
    # to singularities, where a few seeds may not suffice. Any "ok" must be a real solution,
    # any failure must say unreachable; at least 95 % must be solved.
    poses = _near_down_poses(60, 30.0, RNG_SEED + 3)
    solved = 0
    for t in poses:
        r = ik.solve_pose("right", t[:3, 3], t[:3, :3])
        if r.ok:
            _check_solution("right", r, t[:3, 3], t[:3, :3])
            solved += 1
        else:
            assert r.reason.startswith("unreachable")
    assert solved >= 0.95 * len(poses), f"solved {solved}/{len(poses)}"


def _workspace_down_targets(n: int, seed: int) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """Exactly-down targets near the working posture: random arm joints around the neutral
    posture, wrist solved down at a random yaw, pose read back with the reference FK."""
    rng = np.random.default_rng(seed)
    base = ik.neutral_down("right")
    out = []
    while len(out) < n:
        q = base.copy()
        q[:4] = np.clip(base[:4] + rng.uniform(-0.5, 0.5, 4), LOWER[:4], UPPER[:4])
        yaw = rng.uniform(-math.pi, math.pi)
        w = ik.solve_wrist_down("right", q, yaw)
        if not w.ok:
            continue
        t = _ref_hand("right", w.q)
        assert math.degrees(kinematics.down_angle(t[:3, :3])) < 0.2
        out.append((t[:3, 3], kinematics.hand_yaw(t[:3, :3]), w.q))
    return out


def test_solve_down_reaches_every_workspace_target_within_2mm_1deg() -> None:
    iterations = []
    for p, yaw, _ in _workspace_down_targets(40, RNG_SEED + 4):
        r = ik.solve_down("right", p, yaw)
        _check_solution("right", r, p, kinematics.down_rotation(yaw))
        iterations.append(r.iterations)
    # Speed proxy that does not depend on the machine: typical solves take few iterations.
    assert np.median(iterations) <= 20


def test_position_only_reaches_random_configurations() -> None:
    rng = np.random.default_rng(RNG_SEED + 5)
    qs = rng.uniform(LOWER, UPPER, size=(40, 7))
    solved = 0
    for q in qs:
        p = _ref_hand("right", q)[:3, 3]
        r = ik.solve_position("right", p)
        if r.ok:
            _check_solution("right", r, p, None)
            solved += 1
        assert r.orientation_error == 0.0
    assert solved >= 39


def test_left_arm_mirror_target() -> None:
    p = np.array([0.7, 0.3, -0.05])
    r = ik.solve_down("left", p, 0.3)
    _check_solution("left", r, p, kinematics.down_rotation(0.3))


@pytest.mark.parametrize("target", [
    (2.0, -1.0, 0.0),  # far outside the reach sphere: refused without iterating
    (0.0, -0.22, 2.0),  # straight up, 2 m
    (0.90, -0.20, -0.15),  # inside the sphere, but not with the gripper down at table height
])
def test_refuses_unreachable_targets(target: tuple[float, float, float]) -> None:
    seed = ik.neutral_down("right")
    r = ik.solve_down("right", np.array(target), 0.0, seed)
    assert not r.ok
    assert r.reason.startswith("unreachable")
    assert np.array_equal(r.q, seed)  # the seed back, not a half-solved pose
    assert r.position_error > POS_TOL


def test_invalid_inputs_are_refused_not_raised() -> None:
    r = ik.solve_down("right", np.array([0.7, np.nan, 0.0]), 0.0)
    assert not r.ok and r.reason.startswith("invalid")
    r = ik.solve_down("right", np.array([0.7, -0.3, 0.0]), math.inf)
    assert not r.ok and r.reason.startswith("invalid")
    r = ik.solve_pose("right", np.array([0.7, -0.3, 0.0]), np.eye(3) * 2)
    assert not r.ok and r.reason.startswith("invalid")
    with pytest.raises(ValueError):
        ik.solve_down("centre", np.array([0.7, -0.3, 0.0]), 0.0)


def test_solution_respects_joint_limits_from_an_out_of_range_seed() -> None:
    seed = UPPER + 1.0
    r = ik.solve_down("right", np.array([0.65, -0.3, 0.0]), math.pi, seed)
    assert r.ok
    assert np.all(r.q >= LOWER) and np.all(r.q <= UPPER)


def test_solve_is_deterministic() -> None:
    p = np.array([0.6, -0.2, 0.05])
    a = ik.solve_down("right", p, 1.0)
    b = ik.solve_down("right", p, 1.0)
    assert np.array_equal(a.q, b.q)


def test_wrist_down_points_down_at_requested_yaw() -> None:
    rng = np.random.default_rng(RNG_SEED + 6)
    base = ik.neutral_down("right")
    for _ in range(30):
        q = base.copy()
        q[:4] = np.clip(base[:4] + rng.uniform(-0.4, 0.4, 4), LOWER[:4], UPPER[:4])
        yaw = rng.uniform(-math.pi, math.pi)
        r = ik.solve_wrist_down("right", q, yaw)
        assert r.ok, r.reason
        assert np.array_equal(r.q[:4], q[:4])  # the arm joints are not touched
        hand = _ref_hand("right", r.q)
        assert math.degrees(kinematics.down_angle(hand[:3, :3])) < 1.0
        assert abs(math.degrees(ik.wrap_angle(kinematics.hand_yaw(hand[:3, :3]) - yaw))) < 1.0


def test_wrist_down_refuses_when_the_forearm_points_up() -> None:
    # Arm joints that raise the forearm far above horizontal: W1 cannot bend the hand down.
    q = np.array([0.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    r = ik.solve_wrist_down("right", q, 0.0)
    assert not r.ok and r.reason.startswith("unreachable")


def test_symmetric_yaw_picks_the_short_way() -> None:
    assert math.isclose(ik.symmetric_yaw(0.1, math.pi), math.pi + 0.1)
    assert math.isclose(ik.symmetric_yaw(0.1, 0.0), 0.1)
    assert math.isclose(ik.symmetric_yaw(-3.0, 3.0), 3.0 + ik.wrap_angle(-3.0 - 3.0))


def test_config_validation() -> None:
    with pytest.raises(ValueError):
        ik.IKConfig(tol_position=0.0)
    with pytest.raises(ValueError):
        ik.IKConfig(restarts=-1)
