"""Baxter facts shared by every node: joint names, limits, speed limits and the URDF chain.

Numbers come from DESIGN.md §7 (taken from the Baxter URDF). Forward kinematics here is the
reference the MuJoCo model, the IK and the teacher are all checked against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

ARMS: tuple[str, ...] = ("right", "left")
JOINT_SUFFIXES: tuple[str, ...] = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")


def arm_joint_names(arm: str) -> tuple[str, ...]:
    """The seven joint names of one arm, e.g. ``right_s0 … right_w2``."""
    if arm not in ARMS:
        raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}")
    return tuple(f"{arm}_{s}" for s in JOINT_SUFFIXES)


def joint_columns(names: Sequence[str], wanted: Sequence[str]) -> np.ndarray | None:
    """Where each of ``wanted`` sits in ``names`` (a message's joint names; the first, if a
    name repeats), as an index array; None when one of them is missing."""
    where: dict[str, int] = {}
    for i, n in enumerate(names):
        where.setdefault(n, i)
    try:
        return np.array([where[n] for n in wanted], dtype=np.intp)
    except KeyError:
        return None


# Position limits (rad), per joint suffix.
LIMITS: dict[str, tuple[float, float]] = {
    "s0": (-1.70168, 1.70168),
    "s1": (-2.147, 1.047),
    "e0": (-3.05418, 3.05418),
    "e1": (-0.05, 2.618),
    "w0": (-3.059, 3.059),
    "w1": (-1.5708, 2.094),
    "w2": (-3.059, 3.059),
}
# Speed limits (rad/s) and torque limits (N m).
SPEED_LIMITS: dict[str, float] = {"s0": 2.0, "s1": 2.0, "e0": 2.0, "e1": 2.0,
                                  "w0": 4.0, "w1": 4.0, "w2": 4.0}
TORQUE_LIMITS: dict[str, float] = {"s0": 50.0, "s1": 50.0, "e0": 50.0, "e1": 50.0,
                                   "w0": 15.0, "w1": 15.0, "w2": 15.0}

LOWER = np.array([LIMITS[s][0] for s in JOINT_SUFFIXES])
UPPER = np.array([LIMITS[s][1] for s in JOINT_SUFFIXES])
MAX_SPEED = np.array([SPEED_LIMITS[s] for s in JOINT_SUFFIXES])


@dataclass(frozen=True)
class Frame:
    """One link of the URDF chain: offset and roll-pitch-yaw from the parent frame."""

    name: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]


def mount_frame(arm: str) -> Frame:
    """The arm mount in the torso frame (mirror images for right and left)."""
    sign = -1.0 if arm == "right" else 1.0
    return Frame(f"{arm}_arm_mount", (0.024645, sign * 0.219645, 0.118588),
                 (0.0, 0.0, sign * math.pi / 4))


# Joint frames S0..W2 (each joint turns about its own z) and the fixed hand frame.
JOINT_FRAMES: tuple[Frame, ...] = (
    Frame("s0", (0.055695, 0.0, 0.011038), (0.0, 0.0, 0.0)),
    Frame("s1", (0.069, 0.0, 0.27035), (-math.pi / 2, 0.0, 0.0)),
    Frame("e0", (0.102, 0.0, 0.0), (math.pi / 2, 0.0, math.pi / 2)),
    Frame("e1", (0.069, 0.0, 0.26242), (-math.pi / 2, -math.pi / 2, 0.0)),
    Frame("w0", (0.10359, 0.0, 0.0), (math.pi / 2, 0.0, math.pi / 2)),
    Frame("w1", (0.01, 0.0, 0.2707), (-math.pi / 2, -math.pi / 2, 0.0)),
    Frame("w2", (0.115975, 0.0, 0.0), (math.pi / 2, 0.0, math.pi / 2)),
)
HAND_FRAME = Frame("hand", (0.0, 0.0, 0.11355), (0.0, 0.0, 0.0))


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF convention: R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _transform(frame: Frame) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(*frame.rpy)
    t[:3, 3] = frame.xyz
    return t


def _rot_z(q: float) -> np.ndarray:
    c, s = math.cos(q), math.sin(q)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    return t


def forward_kinematics(arm: str, q: np.ndarray, *, all_frames: bool = False) -> np.ndarray:
    """Hand pose (4x4, torso frame) for seven joint angles; with ``all_frames`` the 8 poses
    of S0..W2 and the hand, stacked (8, 4, 4)."""
    q = np.asarray(q, dtype=float)
    if q.shape != (7,):
        raise ValueError(f"expected 7 joint angles, got shape {q.shape}")
    t = _transform(mount_frame(arm))
    poses = []
    for frame, angle in zip(JOINT_FRAMES, q, strict=True):
        t = t @ _transform(frame) @ _rot_z(float(angle))
        poses.append(t)
    t = t @ _transform(HAND_FRAME)
    poses.append(t)
    return np.stack(poses) if all_frames else t


def clamp_to_limits(q: np.ndarray) -> np.ndarray:
    """Joint angles clamped into Baxter's position limits (last axis = 7 joints)."""
    # minimum/maximum, not np.clip: the same result (NaN stays NaN) without np.clip's
    # Python-level wrapper, which costs more than the clamp on a 7-vector (the mapper's
    # per-frame path).
    return np.minimum(np.maximum(q, LOWER), UPPER)
