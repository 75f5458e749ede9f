"""The teaching scene (``scene_teach.xml``) as every synthetic teacher sees it, and the task
it is asked to demonstrate: the head camera (the Kinect's viewpoint), the person's target
block, the table and the floor, and :class:`Task` (carry block A onto block B with one robot
arm). Pure facts, shared by the teachers and the teacher node; it imports no node package, so
a teacher that must not depend on the mapper or the executor can use it."""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.baxter import ARMS
from protocol.workcell import TABLE_Z  # noqa: F401 - the teach scene's table top, for its users

# scene_teach.xml's head camera (optical frame: x right, y down, z forward) in the base frame,
# as Simulator.camera_info("head_camera") reports it; the Kinect frame is this with x and y
# negated.
HEAD_CAMERA_POSITION = (0.12, 0.0, 1.05)
HEAD_CAMERA_ORIENTATION = (0.29883605, -0.64085647, 0.64085647, -0.29883605)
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
