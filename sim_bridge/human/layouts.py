"""Where the person sets out their block and target for each demonstration (issue #20).

``fixed`` (the default): one layout, the block put back at its start to ``block_jitter``, the
target where the scene has it. ``varied``: a teacher showing a robot a skill's *range* sets
out a different layout each time, so that the carries the robot learns from (after the
mapping) spread over what it will be asked to do: :class:`LayoutDraws` draws each
demonstration's carry length and direction around the fixed layout's, the block and the
target about the fixed layout's midpoint, and stands the person's wall (obstacle teaching)
across that carry. Pure geometry; no robot (the spread that gives which robot-side range is
measured in docs/human_teacher.md, "Teaching a range")."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.teach_scene import Wall

LAYOUT_MODES = ("fixed", "varied")  # HumanTeacherConfig.layouts
# The held block reaches this far from its centre in any direction on the table (half its
# 60 x 30 mm diagonal): how far from a wall's footprint a block must stand.
BLOCK_REACH = math.hypot(0.03, 0.015)
WALL_GAP = 0.01  # m, at least between a block (its reach) and the wall's footprint
QUADRANTS = ((0, 0), (0, 1), (1, 0), (1, 1))  # (length half, direction half) of a round


@dataclass(frozen=True)
class LayoutSpread:
    """How much a ``varied`` teacher changes the layout between demonstrations."""

    carry_m: tuple[float, float] = (0.09, 0.22)  # block-target distance (m), low..high: mapped,
    #   ~1.5-1.9x longer on the robot's side (docs/human_teacher.md, "Teaching a range")
    turn_deg: float = 45.0  # the carry's direction within +- this of the fixed layout's (deg):
    #   the mapping about halves it on the robot's side
    shift_m: float = 0.01  # the carry's midpoint within +- this (x, y) of the fixed one's (m)
    edge_margin_m: float = 0.04  # block and target centres at least this inside the table's
    #   person-side edge (m): the midpoint moves towards the robot when a carry would not fit

    def __post_init__(self) -> None:
        lo, hi = self.carry_m
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"carry_m must be a finite 0 < low <= high (m), got {self.carry_m!r}")
        if not 0 <= self.turn_deg <= 90:
            raise ValueError(f"turn_deg must be within 0..90, got {self.turn_deg!r}")
        for name in ("shift_m", "edge_margin_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be >= 0 (m), got {getattr(self, name)!r}")

    def min_carry_for(self, wall: Wall | None) -> float:
        """The shortest carry (m) that leaves room for ``wall`` between block and target."""
        if wall is None:
            return 0.0
        return 2 * (wall.half_size[1] + BLOCK_REACH + WALL_GAP)


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class DemoLayout:
    """One demonstration's layout, base frame: the block's start centre, the target's centre
    and the person's wall (None without one)."""

    block_start: np.ndarray
    target: np.ndarray
    wall: Wall | None = None

    @property
    def carry(self) -> np.ndarray:
        """Target minus block start, x-y (m)."""
        return self.target[:2] - self.block_start[:2]


class LayoutDraws:
    """The ``varied`` layouts, demonstration by demonstration, seeded by ``rng`` and drawn
    in order (the same index always gives the same layout). Stratified as a teacher who
    shows a range would: each round of four demonstrations holds one carry in each quadrant
    (the shorter or the longer half of ``carry_m`` x one side or the other of the fixed
    direction), in a seeded order, uniform within it; the midpoint within ``shift_m`` of the
    fixed layout's (moved towards the robot if the carry would not fit on the table)."""

    def __init__(self, spread: LayoutSpread, fixed: DemoLayout, table_edge_x: float,
                 rng: np.random.Generator) -> None:
        need = spread.min_carry_for(fixed.wall)
        if spread.carry_m[0] < need:
            raise ValueError(f"carry_m starts at {spread.carry_m[0]:g} m: with the person's "
                             f"wall between block and target the carry needs at least "
                             f"{need:.3f} m")
        self.spread, self.fixed, self.table_edge_x, self.rng = spread, fixed, table_edge_x, rng
        d = fixed.carry
        self.direction = math.atan2(float(d[1]), float(d[0]))  # the fixed carry's (rad)
        self.middle = 0.5 * (fixed.block_start + fixed.target)
        self._drawn: list[DemoLayout] = []
        self._round: list[tuple[int, int]] = []

    def __call__(self, index: int) -> DemoLayout:
        if index < 0:
            raise IndexError(f"layout index must be >= 0, got {index}")
        while len(self._drawn) <= index:
            self._drawn.append(self._draw())
        return self._drawn[index]

    def _draw(self) -> DemoLayout:
        s, rng = self.spread, self.rng
        if not self._round:
            self._round = [QUADRANTS[i] for i in rng.permutation(len(QUADRANTS))]
        long_half, left_half = self._round.pop(0)
        lo, hi = s.carry_m
        mid_len = 0.5 * (lo + hi)
        length = float(rng.uniform(*((mid_len, hi) if long_half else (lo, mid_len))))
        turn = math.radians(s.turn_deg)
        angle = self.direction + float(rng.uniform(*((0.0, turn) if left_half else (-turn, 0.0))))
        u = np.array([math.cos(angle), math.sin(angle), 0.0])
        middle = self.middle.copy()
        middle[:2] += rng.uniform(-s.shift_m, s.shift_m, 2)
        # Both blocks inside the table: the farther one sets how far the middle may lie out.
        middle[0] = min(middle[0], self.table_edge_x - s.edge_margin_m
                        - 0.5 * length * abs(u[0]))
        block, target = middle - 0.5 * length * u, middle + 0.5 * length * u
        block[2], target[2] = self.fixed.block_start[2], self.fixed.target[2]
        return DemoLayout(block, target, self._wall_for(middle, angle))

    def _wall_for(self, middle: np.ndarray, angle: float) -> Wall | None:
        """The fixed wall moved to the carry's middle (as far off it as the fixed one is
        off the fixed middle, turned with the carry) and turned with the carry."""
        wall = self.fixed.wall
        if wall is None:
            return None
        turn = angle - self.direction
        c, s = math.cos(turn), math.sin(turn)
        off = np.asarray(wall.center[:2]) - self.middle[:2]
        xy = middle[:2] + np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]])
        yaw = math.remainder(wall.yaw + turn, math.pi)  # a box looks the same turned by pi
        return Wall((float(xy[0]), float(xy[1]), wall.center[2]), wall.half_size, yaw)


__all__ = ["BLOCK_REACH", "LAYOUT_MODES", "DemoLayout", "LayoutDraws", "LayoutSpread"]
