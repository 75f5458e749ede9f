"""The teaching scene as the person sees it: the facts of ``scene_teach.xml`` (shared with
every teacher in :mod:`sim_bridge.teach_scene`, which imports no node package) and the few
this teacher adds."""

from __future__ import annotations

from dataclasses import dataclass

from sim_bridge.teach_scene import (
    BLOCK_HALF_HEIGHT,
    FLOOR_Z,
    HEAD_CAMERA_ORIENTATION,
    HEAD_CAMERA_POSITION,
    TABLE_Z,
    TEACHER_TARGET,
    Wall,
)

__all__ = ["BLOCK_HALF_HEIGHT", "FLOOR_Z", "HEAD_CAMERA_ORIENTATION", "HEAD_CAMERA_POSITION",
           "STACK_HEIGHT", "TABLE_EDGE_X", "TABLE_Z", "TEACHER_BLOCK", "TEACHER_TARGET", "Scene",
           "Wall"]

TEACHER_BLOCK = (1.38, -0.15, -0.1675)  # where scene_teach.xml parks the person's red block
TABLE_EDGE_X = 1.45  # the table's edge on the person's side (it spans x 0.35-1.45, y +-0.6)
STACK_HEIGHT = 0.025  # a block set on the target sits this much higher


@dataclass(frozen=True)
class Scene:
    """Where things are for the person (base frame)."""

    target: tuple[float, float, float] = TEACHER_TARGET
    table_z: float = TABLE_Z
    table_edge_x: float = TABLE_EDGE_X
    floor_z: float = FLOOR_Z
    camera_position: tuple[float, float, float] = HEAD_CAMERA_POSITION
    camera_orientation: tuple[float, float, float, float] = HEAD_CAMERA_ORIENTATION
    facing_yaw: float = 3.141592653589793  # the person faces the robot (base -x)
    wall: Wall | None = None  # a wall the person carries their block over (obstacle teaching)
