"""Forward kinematics of one Baxter arm, fast (pure: arrays in, arrays out).

Built on :func:`protocol.baxter.forward_kinematics`: the same URDF frames, pre-multiplied once
into a cached chain so one FK + Jacobian costs tens of microseconds (tests/unit/test_kinematics.py
checks the chain against the reference FK to 1e-12). Here, not in the executor, because more
than one node needs it: the executor's IK and safety checks, and the learner's check of what
a demonstration would make the robot do (services/learner/feasibility.py).

Conventions: positions in metres and rotations in the torso (base) frame. "Down" means the
hand z axis along the base -z; ``yaw`` is the angle of the hand x axis in the base xy plane,
measured from base +x towards +y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.baxter import (
    ARMS,
    HAND_FRAME,
    JOINT_FRAMES,
    Frame,
    forward_kinematics,
    mount_frame,
    rpy_matrix,
)

N_JOINTS = 7


# --------------------------------------------------------------------------- kinematic chain


def _frame_matrix(frame: Frame) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(*frame.rpy)
    t[:3, 3] = frame.xyz
    return t


@dataclass(frozen=True)
class Chain:
    """The URDF chain of one arm with the fixed transforms multiplied out once."""

    fixed: np.ndarray  # (7, 4, 4): parent -> joint frame before the joint's own Rz(q)
    hand: np.ndarray  # (4, 4): W2 -> hand
    shoulder: np.ndarray  # (3,): S0 origin in the torso frame, centre of the reach sphere
    max_reach: float  # upper bound on |hand - shoulder| (sum of link offsets)


def _build_chain(arm: str) -> Chain:
    mats = [_frame_matrix(f) for f in JOINT_FRAMES]
    # Fold the arm mount into the first joint's fixed transform: one matmul less per FK.
    mats[0] = _frame_matrix(mount_frame(arm)) @ mats[0]
    reach = sum(math.dist((0, 0, 0), f.xyz) for f in (*JOINT_FRAMES[1:], HAND_FRAME))
    return Chain(np.stack(mats), _frame_matrix(HAND_FRAME), mats[0][:3, 3].copy(), reach)


_CHAINS: dict[str, Chain] = {arm: _build_chain(arm) for arm in ARMS}


def chain(arm: str) -> Chain:
    try:
        return _CHAINS[arm]
    except KeyError:
        raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}") from None


def fk_all(arm: str, q: np.ndarray) -> np.ndarray:
    """Poses (8, 4, 4) of S0..W2 and the hand for ``q`` (7,) or a batch (N, 8, 4, 4) for (N, 7).

    Same result as ``forward_kinematics(arm, q, all_frames=True)``, only faster (cached fixed
    transforms, one batched matmul for the seven local transforms)."""
    ch = chain(arm)
    q = np.asarray(q, dtype=float)
    single = q.ndim == 1
    qb = q.reshape(-1, N_JOINTS)
    n = qb.shape[0]
    c, s = np.cos(qb), np.sin(qb)
    rz = np.zeros((n, N_JOINTS, 4, 4))
    rz[..., 0, 0] = c
    rz[..., 1, 1] = c
    rz[..., 0, 1] = -s
    rz[..., 1, 0] = s
    rz[..., 2, 2] = 1.0
    rz[..., 3, 3] = 1.0
    local = np.matmul(ch.fixed, rz)  # (n, 7, 4, 4)
    out = np.empty((n, N_JOINTS + 1, 4, 4))
    t = local[:, 0]
    out[:, 0] = t
    for i in range(1, N_JOINTS):
        t = t @ local[:, i]
        out[:, i] = t
    out[:, N_JOINTS] = t @ ch.hand
    return out[0] if single else out


def fk_hand(arm: str, q: np.ndarray) -> np.ndarray:
    """Hand pose (4, 4) for ``q`` (7,), or (N, 4, 4) for a batch (N, 7)."""
    return fk_all(arm, q)[..., N_JOINTS, :, :]


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


def jacobian(poses: np.ndarray) -> np.ndarray:
    """Geometric Jacobian (6, 7) of the hand from the ``all_frames`` poses (8, 4, 4).

    Rows 0-2: linear velocity of the hand origin, rows 3-5: angular velocity, both in the base
    frame. Every joint turns about its own z axis, so column i is (z_i x (p - o_i), z_i)."""
    z = poses[:N_JOINTS, :3, 2]
    r = poses[N_JOINTS, :3, 3] - poses[:N_JOINTS, :3, 3]
    jac = np.empty((6, N_JOINTS))
    # Cross product as one einsum with the Levi-Civita tensor: np.cross costs several times
    # more on (7, 3) arrays.
    jac[:3] = np.einsum("ijk,nj,nk->in", _LEVI_CIVITA, z, r)
    jac[3:] = z.T
    return jac


def reference_check(arm: str, q: np.ndarray) -> float:
    """Largest difference between the cached chain and the reference FK (for tests/bench)."""
    return float(np.abs(fk_all(arm, q) - forward_kinematics(arm, q, all_frames=True)).max())


# --------------------------------------------------------------------------- rotations


def down_rotation(yaw: float) -> np.ndarray:
    """Hand orientation (3, 3) with z along base -z and x at ``yaw`` in the base xy plane."""
    c, s = math.cos(yaw), math.sin(yaw)
    # Columns x, y = z cross x, z: a proper rotation (det +1).
    return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])


def hand_yaw(rotation: np.ndarray) -> float:
    """Yaw of a (roughly down-pointing) hand: angle of its x axis projected on the xy plane."""
    return math.atan2(rotation[1, 0], rotation[0, 0])


def down_angle(rotation: np.ndarray) -> float:
    """Angle (rad) between the hand z axis and base -z."""
    return math.acos(max(-1.0, min(1.0, -float(rotation[2, 2]))))


def rotation_log(r: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of a rotation matrix, robust near 0 and pi."""
    # Plain floats: element access on a numpy 3x3 costs more than the arithmetic.
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(r, dtype=float).tolist()
    vx, vy, vz = r21 - r12, r02 - r20, r10 - r01
    sin = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    # atan2 rather than acos: accurate near 0 and near pi alike.
    angle = math.atan2(sin, (r00 + r11 + r22 - 1.0) * 0.5)
    if angle < 1e-7:
        return np.array([0.5 * vx, 0.5 * vy, 0.5 * vz])
    if angle < math.pi - 1e-3:
        k = angle / (2.0 * sin)
        return np.array([vx * k, vy * k, vz * k])
    # Near pi the skew part vanishes: take the axis from the symmetric part,
    # (R + R^T) / 2 - cos(angle) I = (1 - cos(angle)) a a^T.
    r = np.asarray(r, dtype=float)
    sym = (r + r.T) * 0.5 - math.cos(angle) * np.eye(3)
    i = int(np.argmax(np.diag(sym)))
    axis = sym[:, i] / math.sqrt(max(sym[i, i], 1e-12))
    if axis @ np.array([vx, vy, vz]) < 0:  # keep the sign the (tiny) skew part suggests
        axis = -axis
    return axis / np.linalg.norm(axis) * angle


__all__ = [
    "N_JOINTS", "Chain", "chain", "down_angle", "down_rotation", "fk_all", "fk_hand",
    "hand_yaw", "jacobian", "reference_check", "rotation_log",
]
