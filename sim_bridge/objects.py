"""The simulator's objects: the free bodies (bricks) and the mocap bodies (the teaching
puppet, the teacher's bricks) of a MuJoCo scene, in the robot base frame: their ground-truth
poses, teleports, the puppet posed from body points, and the random placement of
``Simulator.reset`` (drawn by :func:`sim_bridge.scene.draw_placements`)."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import mujoco  # noqa: E402

from protocol import cameras  # noqa: E402
from sim_bridge.scene import Layout, draw_placements  # noqa: E402


@dataclass(frozen=True)
class Pose:
    """A pose in the base frame: position (m) and unit quaternion (w, x, y, z)."""

    position: np.ndarray
    quaternion: np.ndarray

    def matrix(self) -> np.ndarray:
        """As a 4x4 homogeneous transform."""
        t = np.eye(4)
        t[:3, :3] = cameras.quat_to_matrix(self.quaternion)
        t[:3, 3] = self.position
        return t



class SceneObjects:
    """The free and mocap bodies of ``model``; the base frame is at ``base_position`` and
    ``base_rotation`` (quaternion ``base_quaternion``) in the world (the torso is welded)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, base_position: np.ndarray,
                 base_rotation: np.ndarray, base_quaternion: np.ndarray) -> None:
        m = self.model = model
        self.data = data
        self._p0, self._r0, self._q0 = base_position, base_rotation, base_quaternion
        # Bodies with a free joint (bricks) and mocap bodies (puppet, teacher bricks).
        self.free_objects: dict[str, int] = {}
        for j in range(m.njnt):
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                self.free_objects[m.body(m.jnt_bodyid[j]).name] = int(m.jnt_qposadr[j])
        self.mocap_bodies: dict[str, int] = {
            m.body(b).name: int(m.body_mocapid[b]) for b in range(m.nbody) if m.body_mocapid[b] >= 0}

    @property
    def movable(self) -> list[str]:
        """What a layout may place: the free bodies and the mocap bodies (the obstacle; the
        layouts name no puppet part)."""
        return [*self.free_objects, *self.mocap_bodies]

    def _to_base(self, p_world: np.ndarray) -> np.ndarray:
        return self._r0.T @ (np.asarray(p_world, dtype=float) - self._p0)

    def _to_world(self, p_base: np.ndarray) -> np.ndarray:
        return self._r0 @ np.asarray(p_base, dtype=float) + self._p0

    def poses(self) -> dict[str, Pose]:
        """Ground-truth base-frame poses of the free objects (bricks) and the mocap bodies
        (puppet parts, the teacher's bricks)."""
        d = self.data
        p0, r0 = self._p0, self._r0
        q_base_inv = cameras.matrix_to_quat(r0.T)
        out: dict[str, Pose] = {}
        for name, adr in self.free_objects.items():
            out[name] = self._pose_from_world(d.qpos[adr:adr + 3], d.qpos[adr + 3:adr + 7], p0, r0, q_base_inv)
        for name, mid in self.mocap_bodies.items():
            out[name] = self._pose_from_world(d.mocap_pos[mid], d.mocap_quat[mid], p0, r0, q_base_inv)
        return out

    @staticmethod
    def _pose_from_world(p: np.ndarray, q: np.ndarray, p0: np.ndarray, r0: np.ndarray,
                         q_base_inv: np.ndarray) -> Pose:
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, q_base_inv, np.asarray(q, dtype=float))
        return Pose(r0.T @ (np.asarray(p) - p0), quat / np.linalg.norm(quat))

    def set_pose(self, name: str, position: np.ndarray, quaternion: np.ndarray | None = None) -> None:
        """Teleport a free object (base frame) and zero its velocity (tests, scripted setups)."""
        if name not in self.free_objects:
            raise KeyError(f"no free object {name!r}; have {sorted(self.free_objects)}")
        adr = self.free_objects[name]
        p = self._to_world(position)
        self.data.qpos[adr:adr + 3] = p
        if quaternion is not None:
            self.data.qpos[adr + 3:adr + 7] = self._quat_to_world(quaternion)
        dof = self.model.jnt_dofadr[self.model.body_jntadr[self.model.body(name).id]]
        self.data.qvel[dof:dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _quat_to_world(self, q_base: np.ndarray) -> np.ndarray:
        out = np.empty(4)
        mujoco.mju_mulQuat(out, self._q0, np.asarray(q_base, dtype=float) / np.linalg.norm(q_base))
        return out

    def set_mocap(self, name: str, position: np.ndarray, quaternion: np.ndarray | None = None) -> None:
        """Pose a mocap body (puppet part, teacher brick) in the base frame. Takes effect in
        the next physics step (and the next render)."""
        if name not in self.mocap_bodies:
            raise KeyError(f"no mocap body {name!r}; have {sorted(self.mocap_bodies)}")
        mid = self.mocap_bodies[name]
        p = self._to_world(position)
        self.data.mocap_pos[mid] = p
        if quaternion is not None:
            self.data.mocap_quat[mid] = self._quat_to_world(quaternion)

    def pose_puppet(self, points: Mapping[str, Sequence[float]]) -> None:
        """Pose the teaching puppet from body points in the base frame. Keys (any subset):
        head, neck, spine_shoulder, spine_base, shoulder_left/right, elbow_left/right,
        hand_left/right (hip and feet are implied by spine_base). Spheres go to the points,
        limb capsules between them."""
        pts = {k: np.asarray(v, dtype=float) for k, v in points.items()}
        for key in ("head", "shoulder_left", "shoulder_right", "elbow_left", "elbow_right",
                    "hand_left", "hand_right"):
            if key in pts and f"puppet_{key}" in self.mocap_bodies:
                self.set_mocap(f"puppet_{key}", pts[key])
        segments = {
            "puppet_torso": ("spine_shoulder", "spine_base"),
            "puppet_neck": ("head", "spine_shoulder"),
            "puppet_upper_arm_left": ("shoulder_left", "elbow_left"),
            "puppet_upper_arm_right": ("shoulder_right", "elbow_right"),
            "puppet_forearm_left": ("elbow_left", "hand_left"),
            "puppet_forearm_right": ("elbow_right", "hand_right"),
        }
        for body, (a, b) in segments.items():
            if a in pts and b in pts and body in self.mocap_bodies:
                self.set_mocap(body, (pts[a] + pts[b]) / 2, _quat_z_to(pts[b] - pts[a]))
        if "spine_base" in pts and "puppet_legs" in self.mocap_bodies:
            base = pts["spine_base"]
            floor_z = self._to_base(np.zeros(3))[2]
            self.set_mocap("puppet_legs", np.array([base[0], base[1], (base[2] + floor_z) / 2]))

    def place(self, rng: np.random.Generator, layout: Layout) -> None:
        """Put the free and mocap bodies of ``layout`` where
        :func:`~sim_bridge.scene.draw_placements` draws them (heights kept)."""
        d = self.data
        for name, xy, yaw in draw_placements(rng, layout, self.movable):
            if name in self.free_objects:
                adr = self.free_objects[name]
                pos, quat = d.qpos[adr:adr + 3], d.qpos[adr + 3:adr + 7]
            else:
                mid = self.mocap_bodies[name]
                pos, quat = d.mocap_pos[mid], d.mocap_quat[mid]
            z_base = self._to_base(np.array([0.0, 0.0, pos[2]]))[2]
            pos[:] = self._to_world(np.array([xy[0], xy[1], z_base]))
            quat[:] = self._quat_to_world(np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]))

def _quat_z_to(direction: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) turning +z onto ``direction`` (identity if it is ~zero)."""
    n = np.linalg.norm(direction)
    if n < 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    a = direction / n
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, a))
    if c < -1.0 + 1e-9:
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = np.cross(z, a)
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


