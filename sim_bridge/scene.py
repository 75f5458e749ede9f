"""The simulated scenes: which MJCF file each is, where ``Simulator.reset`` may put the free
objects and the obstacle (:class:`Layout`, the ``default`` and ``eval`` layouts; the obstacle
:class:`Between` blocks A and B), and the ground-truth test of the task's success
(:func:`seated`). Pure: no MuJoCo."""

from __future__ import annotations

import math
import os
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol import workcell

MODELS_DIR = Path(__file__).resolve().parent / "models"
SCENES: dict[str, str] = {
    "assembly": "scene_assembly.xml",
    "teach": "scene_teach.xml",
    "grasp": "scene_grasp.xml",
    "obstacle": "scene_obstacle.xml",
    "obstacle_teach": "scene_obstacle_teach.xml",
}
# The obstacle scenes' wall (a mocap body, between A and B in a layout): its name and size.
OBSTACLE, OBSTACLE_SIZE = workcell.OBSTACLE, workcell.OBSTACLE_SIZE


def resolve_scene(scene: str | os.PathLike[str]) -> Path:
    """The MJCF file of a scene name (see :data:`SCENES`) or path."""
    if isinstance(scene, str) and scene in SCENES:
        return MODELS_DIR / SCENES[scene]
    path = Path(scene)
    if not path.is_file():
        raise FileNotFoundError(f"unknown scene {scene!r}: use one of {sorted(SCENES)} or an MJCF path")
    return path


Range = tuple[float, float]


@dataclass(frozen=True)
class Between:
    """An object placed between two others of a layout (``first``, ``second``: both drawn
    from their ranges, at least ``min_distance`` apart): at their midpoint offset by a draw
    from ``along`` (m, along first -> second) and ``across`` (m, to its left), its long side
    (body x) across the first -> second line turned by a draw from ``yaw`` (rad)."""

    first: str
    second: str
    min_distance: float = 0.22
    along: Range = (-0.01, 0.01)
    across: Range = (-0.02, 0.02)
    yaw: Range = (-math.radians(8.0), math.radians(8.0))

    def __post_init__(self) -> None:
        if self.first == self.second:
            raise ValueError(f"Between needs two objects, got {self.first!r} twice")
        if not (math.isfinite(self.min_distance) and self.min_distance > 0):
            raise ValueError(f"Between.min_distance must be > 0, got {self.min_distance!r}")
        for name in ("along", "across", "yaw"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"Between.{name} must be a finite (low, high), got "
                                 f"{getattr(self, name)!r}")

    def place(self, rng: np.random.Generator, first: np.ndarray, second: np.ndarray
              ) -> tuple[np.ndarray, float]:
        """Base-frame x-y and yaw (in (-pi/2, pi/2]: the box is symmetric) between the
        ``first`` and ``second`` x-y."""
        d = np.asarray(second, dtype=float) - np.asarray(first, dtype=float)
        u = d / np.linalg.norm(d)
        left = np.array([-u[1], u[0]])
        xy = 0.5 * (first + second) + rng.uniform(*self.along) * u + rng.uniform(*self.across) * left
        yaw = math.atan2(u[1], u[0]) + math.pi / 2 + rng.uniform(*self.yaw)
        return xy, fold_half_turn(yaw)


def fold_half_turn(yaw: float) -> float:
    """``yaw`` folded into (-pi/2, pi/2] (a box looks the same turned by pi)."""
    folded = math.remainder(yaw, math.pi)
    return math.pi / 2 if folded <= -math.pi / 2 else folded


@dataclass
class Layout:
    """Where ``reset`` may put the free objects: per body, base-frame ranges of x, y (m) and
    yaw (rad); objects keep ``min_separation`` between centres. Objects in ``between`` are
    placed between two of those (:class:`Between`) instead. Heights are kept."""

    ranges: dict[str, tuple[Range, Range, Range]] = field(default_factory=dict)
    min_separation: float = 0.12
    between: dict[str, Between] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, rule in self.between.items():
            if name in self.ranges:
                raise ValueError(f"layout: {name!r} has a range and a Between rule; give one")
            missing = [n for n in (rule.first, rule.second) if n not in self.ranges]
            if missing:
                raise ValueError(f"layout: {name!r} is placed between {', '.join(missing)}, "
                                 f"which the layout does not place")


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
    return _with_obstacle(Layout({n: known[n] for n in scene_objects if n in known}, 0.12),
                          scene_objects)


# The obstacle's long side lies along x when A -> B runs along y, so its near end is 8 cm
# nearer the robot than its centre: the head camera sees it whole (not cut by the view's
# lower edge, which locates it up to 16 mm off) from a centre at x >= ~0.65 m. Hence A's and
# B's x ranges start here in a scene with the obstacle.
OBSTACLE_MIN_X = 0.67


def _with_obstacle(layout: Layout, scene_objects: Sequence[str]) -> Layout:
    """``layout`` with the obstacle between A and B, in a scene that has all three (the
    teach scene's obstacle has no A and B to stand between: it stays where its MJCF puts
    it), A and B from :data:`OBSTACLE_MIN_X` on."""
    if not all(n in scene_objects for n in (OBSTACLE, "block_a", "block_b")):
        return layout
    ranges = dict(layout.ranges)
    for name in ("block_a", "block_b"):
        (x0, x1), y, yaw = ranges[name]
        ranges[name] = ((max(x0, OBSTACLE_MIN_X), x1), y, yaw)
    return Layout(ranges, layout.min_separation, {OBSTACLE: Between("block_a", "block_b")})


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
    objects as by default; the obstacle, if the scene has one, between A and B)."""
    if name not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {name!r}")
    if name == "default":
        return default_layout(scene_objects)
    known = [n for n in scene_objects if n != OBSTACLE]
    layout = default_layout(known)
    layout.ranges.update({n: r for n, r in EVAL_RANGES.items() if n in layout.ranges})
    return _with_obstacle(layout, scene_objects)



def draw_placements(rng: np.random.Generator, layout: Layout, free_objects: Collection[str]
                    ) -> list[tuple[str, np.ndarray, float]]:
    """(name, base-frame x-y, yaw) of every object of ``layout``: those with a range drawn
    from it, then those :class:`Between` two of them. A draw where two ranged objects are
    closer than ``min_separation``, or a Between pair closer than its ``min_distance``, is
    drawn again as a whole (placing them one by one could leave no room for the last).
    ``free_objects``: what the scene can move (free and mocap bodies)."""
    for name in (*layout.ranges, *layout.between):
        if name not in free_objects:
            raise KeyError(f"layout names {name!r}, not a movable object of this scene")
    items = list(layout.ranges.items())
    index = {name: i for i, (name, _) in enumerate(items)}
    for _ in range(1000):
        draw = [(np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)]), rng.uniform(w0, w1))
                for _, ((x0, x1), (y0, y1), (w0, w1)) in items]
        xys = [xy for xy, _ in draw]
        if all(np.linalg.norm(a - b) >= layout.min_separation
               for i, a in enumerate(xys) for b in xys[i + 1:]) and all(
                np.linalg.norm(xys[index[r.first]] - xys[index[r.second]]) >= r.min_distance
                for r in layout.between.values()):
            break
    else:
        pairs = "".join(f", {r.first} and {r.second} {r.min_distance} m apart"
                        for r in layout.between.values())
        raise ValueError(f"could not place {', '.join(layout.ranges)} "
                         f"{layout.min_separation} m apart{pairs} within their ranges")
    out = [(name, xy, yaw) for (name, _), (xy, yaw) in zip(items, draw, strict=True)]
    for name, rule in layout.between.items():
        xy, yaw = rule.place(rng, xys[index[rule.first]], xys[index[rule.second]])
        out.append((name, xy, yaw))
    return out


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
