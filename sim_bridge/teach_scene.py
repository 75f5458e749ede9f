"""The teaching scene (``scene_teach.xml``) as every synthetic teacher sees it, and the task
it is asked to demonstrate: the head camera (the Kinect's viewpoint), the person's target
block, the table and the floor, and :class:`Task` (carry block A onto block B with one robot
arm); for ``scene_obstacle_teach.xml`` also the person's wall, which they carry their block
over (:class:`Wall`, :data:`OBSTACLE_TEACH`). Pure facts, shared by the teachers and the teacher node; it imports
no node package, so a teacher that must not depend on the mapper or the executor can use it."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.baxter import ARMS
from protocol.cameras import quat_to_matrix
from protocol.workcell import (
    OBSTACLE_SIZE,
    TABLE_Z,  # noqa: F401 - the teach scene's table top, for its users
)

# Half sizes (long, thick, tall; m) of the obstacle scenes' wall.
WALL_HALF_SIZE = (OBSTACLE_SIZE[0] / 2, OBSTACLE_SIZE[1] / 2, OBSTACLE_SIZE[2] / 2)

# scene_teach.xml's head camera (optical frame: x right, y down, z forward) in the base frame,
# as Simulator.camera_info("head_camera") reports it; the Kinect frame is this with x and y
# negated.
HEAD_CAMERA_POSITION = (0.12, 0.0, 1.05)
HEAD_CAMERA_ORIENTATION = (0.29883605, -0.64085647, 0.64085647, -0.29883605)
KINECT_FROM_OPTICAL = np.diag([-1.0, -1.0, 1.0])


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class KinectFrame:
    """The Kinect's frame in the base frame: its ``origin`` and its axes (the columns of
    ``rotation``), the head camera's optical frame with x and y negated."""

    origin: np.ndarray
    rotation: np.ndarray

    @classmethod
    def of(cls, camera_position: tuple[float, float, float],
           camera_orientation: tuple[float, float, float, float]) -> KinectFrame:
        """For a head camera at ``camera_position`` with the optical-frame quaternion
        ``camera_orientation`` (w, x, y, z)."""
        r_opt = quat_to_matrix(np.asarray(camera_orientation, dtype=float))
        return cls(np.asarray(camera_position, dtype=float), r_opt @ KINECT_FROM_OPTICAL)

    def to_kinect(self, p_base: np.ndarray) -> np.ndarray:
        """Base-frame points (..., 3) in the Kinect frame."""
        return (np.asarray(p_base) - self.origin) @ self.rotation

    def to_base(self, p_kinect: np.ndarray) -> np.ndarray:
        """Kinect-frame points (..., 3) in the base frame."""
        return np.asarray(p_kinect) @ self.rotation.T + self.origin

# scene_teach.xml's teacher_target (blue) block centre, base frame; the table top is at
# z = -0.18 and the floor at z = -0.93.
TEACHER_TARGET = (1.38, 0.15, -0.1675)
FLOOR_Z = -0.93
BLOCK_HALF_HEIGHT = 0.0125  # MEGA-style brick body (studs not counted)


@dataclass(frozen=True)
class Task:
    """Carry block A (centre, base frame) onto block B with the robot's ``arm``."""

    arm: str = "right"
    block_a: tuple[float, float, float] = (0.65, -0.20, -0.1675)
    block_b: tuple[float, float, float] = (0.65, -0.37, -0.1675)

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {self.arm!r}")
        for name in ("block_a", "block_b"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{name} must be three finite numbers, got {v!r}")

    @classmethod
    def default(cls, arm: str = "right") -> Task:
        """The default task for ``arm`` (the left arm's is the mirror image in y)."""
        t = cls()
        if arm == "right":
            return t
        a, b = t.block_a, t.block_b
        return cls(arm, (a[0], -a[1], a[2]), (b[0], -b[1], b[2]))


@dataclass(frozen=True)
class Wall:
    """A box standing on the table, base frame: ``center`` (m), ``half_size`` (long, thick,
    tall; m) and the ``yaw`` of its long side (rad); by default the obstacle scenes' wall
    (:data:`WALL_HALF_SIZE`)."""

    center: tuple[float, float, float]
    half_size: tuple[float, float, float] = WALL_HALF_SIZE
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if len(self.center) != 3 or not all(math.isfinite(v) for v in self.center):
            raise ValueError(f"Wall.center must be three finite numbers, got {self.center!r}")
        if len(self.half_size) != 3 or not all(v > 0 for v in self.half_size):
            raise ValueError(f"Wall.half_size must be three positive numbers, got "
                             f"{self.half_size!r}")

    @property
    def top(self) -> float:
        """Height of its top face (base z, m)."""
        return self.center[2] + self.half_size[2]

    def local_xy(self, xy: np.ndarray) -> np.ndarray:
        """Base-frame x-y points (..., 2) in the wall's frame (x along its long side)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = np.asarray(xy, dtype=float)[..., :2] - np.asarray(self.center[:2])
        return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)

    def over(self, xy: np.ndarray, grow: float = 0.0) -> np.ndarray:
        """Whether x-y points (..., 2) lie over its footprint grown by ``grow`` (m)."""
        local = np.abs(self.local_xy(xy))
        return (local[..., 0] <= self.half_size[0] + grow) & (local[..., 1] <= self.half_size[1] + grow)

    def crossing(self, start: np.ndarray, end: np.ndarray, grow: float = 0.0
                 ) -> tuple[float, float] | None:
        """The part (u0, u1) of the straight x-y line ``start`` -> ``end`` (u from 0 to 1)
        over the footprint grown by ``grow``; None if the line misses it."""
        a, b = self.local_xy(np.asarray(start)[:2]), self.local_xy(np.asarray(end)[:2])
        lo, hi = 0.0, 1.0
        for k in range(2):
            half = self.half_size[k] + grow
            d = b[k] - a[k]
            if abs(d) < 1e-12:
                if abs(a[k]) > half:
                    return None
                continue
            u0, u1 = sorted(((-half - a[k]) / d, (half - a[k]) / d))
            lo, hi = max(lo, u0), min(hi, u1)
        return (lo, hi) if lo <= hi else None


@dataclass(frozen=True)
class ObstacleTeach:
    """``scene_obstacle_teach.xml``'s facts: the person's block start (their target is the
    teach scene's) and the person's wall between the two. The robot's side has no wall: the
    teach scene has no robot-side blocks, and where the robot's hand goes depends on the
    person (the mapped carries' middles spread over x 0.64-0.84, y -0.30..-0.51 m for
    teacher seeds 1-8), so a fixed wall there stood under only 5 of 24 carries and the
    robot, following live, ran into it. What the robot learns is the carry relative to A
    and B; the assembly scene's wall stands between those."""

    block_start: tuple[float, float, float]
    teacher_wall: Wall


# The person's block starts 12 cm from their target (the teach scene's 9.5 cm leaves no room
# for a 3 cm wall between them), the wall midway, its long side across the carry.
OBSTACLE_TEACH = ObstacleTeach(
    block_start=(1.40, 0.03, -0.1675),
    teacher_wall=Wall((1.39, 0.09, TABLE_Z + 0.07)),
)
