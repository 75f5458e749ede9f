"""Skeleton-joint mapping from Kinect joints to Baxter arm angles (pure core + CLI)."""

from services.mapper.skeleton_map import (
    MapperConfig,
    MapResult,
    map_batch,
    map_frame,
    map_frame_arms,
)

__all__ = ["MapResult", "MapperConfig", "map_batch", "map_frame", "map_frame_arms"]
