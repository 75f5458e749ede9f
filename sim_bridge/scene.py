"""The simulated scenes: which MJCF file each is, where ``Simulator.reset`` may put the free
objects (:class:`Layout`, the ``default`` and ``eval`` layouts), and the ground-truth test of
the task's success (:func:`seated`). Pure: no MuJoCo."""

from __future__ import annotations

import math
import os
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MODELS_DIR = Path(__file__).resolve().parent / "models"
SCENES: dict[str, str] = {
    "assembly": "scene_assembly.xml",
    "teach": "scene_teach.xml",
    "grasp": "scene_grasp.xml",
}


def resolve_scene(scene: str | os.PathLike[str]) -> Path:
    """The MJCF file of a scene name (see :data:`SCENES`) or path."""
    if isinstance(scene, str) and scene in SCENES:
        return MODELS_DIR / SCENES[scene]
    path = Path(scene)
    if not path.is_file():
        raise FileNotFoundError(f"unknown scene {scene!r}: use one of {sorted(SCENES)} or an MJCF path")
    return path


@dataclass
class Layout:
    """Where ``reset`` may put the free objects: per body, base-frame ranges of x, y (m) and
    yaw (rad); objects keep ``min_separation`` between centres. Heights are kept."""

    ranges: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = field(
        default_factory=dict)
    min_separation: float = 0.12


def default_layout(scene_objects: Sequence[str]) -> Layout:
    """Sensible defaults: on the table in front of the right arm, within its reach with the
    gripper pointing down (A nearer the middle, B further right), and inside the head
    camera's view (which starts about 0.57 m in front of the torso)."""
    known = {
        "block_a": ((0.58, 0.72), (-0.30, -0.10), (-0.4, 0.4)),
        "block_b": ((0.58, 0.72), (-0.46, -0.28), (-0.4, 0.4)),
        "brick_red": ((0.58, 0.72), (-0.40, -0.25), (-0.5, 0.5)),
        "brick_yellow": ((0.58, 0.72), (-0.20, -0.05), (-0.5, 0.5)),
        "brick_red_blue": ((0.58, 0.72), (0.0, 0.15), (-0.5, 0.5)),
    }
    return Layout({n: known[n] for n in scene_objects if n in known}, 0.12)


# `lfd eval`'s trials (issue 6): A within +/-25 cm and B within +/-10 cm of their nominal
# places (A at x 0.68, y -0.20; B at x 0.67, y -0.37), yaws within +/-15 degrees, cut to the
# table the head camera sees whole (block centres at x >= 0.63 m: the view's edge is at
# about 0.60 m on the table, and a block cut by it is located millimetres off) and the right
# arm reaches pointing down at 38 cm above the table (x <= 0.76 m; at y = 0.05 m only to
# x = 0.72 m, hence A's x range).
_YAW15 = math.radians(15.0)
EVAL_RANGES = {
    "block_a": ((0.63, 0.72), (-0.45, 0.05), (-_YAW15, _YAW15)),
    "block_b": ((0.63, 0.74), (-0.47, -0.27), (-_YAW15, _YAW15)),
}
LAYOUTS = ("default", "eval")


def named_layout(name: str, scene_objects: Sequence[str]) -> Layout:
    """``default`` (:func:`default_layout`) or ``eval`` (:data:`EVAL_RANGES`, the other
    objects as by default)."""
    if name not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {name!r}")
    layout = default_layout(scene_objects)
    if name == "eval":
        layout.ranges.update({n: r for n, r in EVAL_RANGES.items() if n in layout.ranges})
    return layout



def draw_placements(rng: np.random.Generator, layout: Layout, free_objects: Collection[str]
                    ) -> list[tuple[str, np.ndarray, float]]:
    """(name, base-frame x-y, yaw) of every object of ``layout``, drawn from its range; a draw
    where two objects are closer than ``min_separation`` is drawn again as a whole (placing
    them one by one could leave no room for the last)."""
    for name in layout.ranges:
        if name not in free_objects:
            raise KeyError(f"layout names {name!r}, not a free object of this scene")
    items = list(layout.ranges.items())
    for _ in range(1000):
        draw = [(np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)]), rng.uniform(w0, w1))
                for _, ((x0, x1), (y0, y1), (w0, w1)) in items]
        xys = [xy for xy, _ in draw]
        if all(np.linalg.norm(a - b) >= layout.min_separation
               for i, a in enumerate(xys) for b in xys[i + 1:]):
            break
    else:
        raise ValueError(f"could not place {', '.join(layout.ranges)} "
                         f"{layout.min_separation} m apart within their ranges")
    return [(name, xy, yaw) for (name, _), (xy, yaw) in zip(items, draw, strict=True)]


SEATED_DZ = 0.025  # m: A's centre over B's centre when seated (one 25 mm brick body)
SEATED_TOLERANCE = 0.002  # m: height and x-y tolerance of "seated" (studs have 1 mm clearance)


def seated(a_position: Sequence[float], b_position: Sequence[float],
           tolerance: float = SEATED_TOLERANCE) -> tuple[bool, float, float]:
    """Whether A sits on B's studs: (seated, height of A over B minus the seated height,
    x-y offset), all from ground-truth positions in one frame."""
    a, b = np.asarray(a_position, dtype=float), np.asarray(b_position, dtype=float)
    dz = float(a[2] - b[2] - SEATED_DZ)
    dxy = float(np.linalg.norm(a[:2] - b[:2]))
    return abs(dz) <= tolerance and dxy <= tolerance + 0.001, dz, dxy
