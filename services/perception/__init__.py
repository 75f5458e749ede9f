"""Perception: HSV colour tracking of blocks in RGB-D frames (pure core + node)."""

from services.perception.color_tracker import (
    COLOR_PRESETS,
    ColorSpec,
    Detection,
    TrackerConfig,
    track,
)

__all__ = ["COLOR_PRESETS", "ColorSpec", "Detection", "TrackerConfig", "track"]
