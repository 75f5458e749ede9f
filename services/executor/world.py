"""The executor's world model and the check every planned path passes before it moves (pure:
arrays in, a verdict out; no I/O).

**The world** is a few boxes in the robot's base frame (m): the table (its top at
``table_z`` over ``table_x`` x ``table_y``, a slab below it), the blocks as detected (60 x 30
x 25 mm plus the studs on top, standing on the table; A left out while it is held) and the
obstacles (detections whose label has a size in the executor's ``obstacle_sizes``: a box of
that length, width and height standing on the table at the detection's xy and yaw).

**What moves** is a set of points fixed to the arm, each with a radius: the finger pads
wherever their opening may be during the move (the reading and the last command; the whole
travel when unknown), the palm, the held block's surface (when one is held), and the wrist
and forearm as chains of spheres along their collision capsules (baxter.xml). Points on the
fingers and a held block are at most SPACING (20 mm) apart, so a path that keeps every
point ``margin`` (10 mm) from every box cannot put a box edge between two of them. A path
is sampled finely enough that no point moves more than ``resolution`` between two checked
samples (joint-space interpolation in between, as the executor streams plans).

**The check** (:func:`check_plan`) takes forward kinematics of the whole path at once
(``kinematics.fk_all`` over T samples) and the signed distance of every point to every box,
minus its radius: the clearance. A path is refused when any clearance falls below
``margin``, with one exception.

**The contact rule.** A move may leave an object it *starts* touching (closer than the
margin at its first sample) and arrive at one it *ends* touching, never deeper into it than
``contact_depth``. Such an object is not checked on the samples from the start until the
path first gets the margin clear of it, while the tool point is within ``contact_zone`` of
where it started; and, if the path was clear of it at some point, on the samples after the
last such point, within ``contact_zone`` of where it ends. Nothing names the object a move
is for: the rule finds it from the path's own ends. What it lets each move touch:

- descent onto A: A (the palm ends 2 mm over its studs) and the table (the fingertips end
  5 mm over it), in the last centimetres only;
- lift: the table A starts on; approach after a failed grasp: the block the fingers start
  around; retreat: whatever the open fingers start beside (in the fake and the simulator
  they start 26 mm clear of B);
- align and the press search's moves: B, which the held A starts or ends just above;
- transport, approach, home: nothing (they start and end clear of everything).

Everything else must stay clear everywhere: no touching on the way, no contact lasting
more than ``contact_zone`` of travel (no dragging along the table), nothing deep.
Detection noise (a millimetre) is well inside the margin. The guarded press itself and
follow mode stream no plans and are not checked here (the press is a contact by design;
follow has its own table guard, safety.keep_above_table).

**Over a box** (:func:`overpass`): how high the hand (gripper and held block) passes over
each box's footprint along a path, sampled like the check: the measure of the clearance the
demonstrations kept over an obstacle (services/executor/clearance.py raises a learned carry
that passes lower).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol import kinematics
from protocol.workcell import FINGERTIP_Z

TABLE = "table"
TABLE_DEPTH = 0.5  # m of slab modelled below the table top (the arm has no business there)
# Hand-frame geometry (baxter.xml's gripper, m): the pads are 8 mm thick and 16 mm wide
# along the hand x axis, from the fingers' base 0.04 m down to the tips; the palm is a box
# 50 x 110 mm from 8 to 40 mm along the hand z axis.
PAD_THICKNESS = 0.008
PAD_HALF_WIDTH = 0.008
PAD_TOP_Z = 0.04
PALM_HALF = (0.025, 0.055)
PALM_Z = (0.008, 0.04)
# Pad gap (m) range the fingers can have: closed (8 mm) to fully open.
GAP_RANGE = (0.008, 0.088)
# Wrist and forearm capsules (baxter.xml's arm_collision geoms) between the origins of
# kinematics.fk_all's frames: (from frame, to frame, radius m, spheres, part).
ARM_CAPSULES = (
    (4, 5, 0.045, 13, "forearm"),  # upper forearm, W0 -> W1 (0.27 m)
    (5, 6, 0.042, 6, "wrist"),  # lower forearm, W1 -> W2 (0.116 m)
    (6, 7, 0.040, 6, "wrist"),  # wrist, W2 -> hand (0.114 m)
)
HAND = 7  # index of the hand frame in kinematics.fk_all's poses
# Largest spacing (m) of the points on the fingers and a held block: a 90-degree box edge
# between two points s apart reaches at most (s/2 - margin * sqrt(2)) past them unseen,
# nothing for s <= 2 sqrt(2) margin (28 mm at the default 10 mm margin).
SPACING = 0.02


# --------------------------------------------------------------------------- the world


@dataclass(frozen=True)
class Box:
    """A box in the base frame: ``centre`` (m), ``half`` extents along its own x, y, z (m),
    turned by ``yaw`` (rad) about the base z axis."""

    name: str
    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if len(self.centre) != 3 or not all(math.isfinite(v) for v in self.centre):
            raise ValueError(f"box {self.name!r}: centre must be 3 finite numbers, got {self.centre!r}")
        if len(self.half) != 3 or not all(math.isfinite(v) and v > 0 for v in self.half):
            raise ValueError(f"box {self.name!r}: half extents must be 3 finite numbers > 0, "
                             f"got {self.half!r}")
        if not math.isfinite(self.yaw):
            raise ValueError(f"box {self.name!r}: yaw must be finite, got {self.yaw!r}")

    @property
    def top(self) -> float:
        return self.centre[2] + self.half[2]


def table_box(x_range: tuple[float, float] | list[float], y_range: tuple[float, float] | list[float],
              z: float) -> Box:
    """The table: its top at ``z`` over the given extents, a slab TABLE_DEPTH below."""
    (x0, x1), (y0, y1) = x_range, y_range
    return Box(TABLE, ((x0 + x1) / 2, (y0 + y1) / 2, z - TABLE_DEPTH / 2),
               ((x1 - x0) / 2, (y1 - y0) / 2, TABLE_DEPTH / 2))


def standing_box(name: str, xy: tuple[float, float] | np.ndarray, yaw: float,
                 size: tuple[float, float, float] | list[float], floor_z: float) -> Box:
    """A box of ``size`` (length along its yaw, width, height; m) standing on ``floor_z``."""
    length, width, height = size
    return Box(name, (float(xy[0]), float(xy[1]), floor_z + height / 2),
               (length / 2, width / 2, height / 2), float(yaw))


@dataclass(frozen=True)
class World:
    """What a planned path must keep clear of."""

    boxes: tuple[Box, ...] = ()

    def names(self) -> list[str]:
        return [b.name for b in self.boxes]

    def highest_top(self) -> float:
        """The highest box top (m), -inf in an empty world."""
        return max((b.top for b in self.boxes), default=-math.inf)


def box_distance(points: np.ndarray, world: World) -> np.ndarray:
    """Signed distance (m) of ``points`` (..., 3) to every box of ``world``: (..., B),
    negative inside (the depth to the nearest face)."""
    return np.moveaxis(_distances(np.asarray(points, dtype=float), world), 0, -1)


def _distances(pts: np.ndarray, world: World) -> np.ndarray:
    """:func:`box_distance`, box first: (B, ...)."""
    # One box at a time on contiguous per-axis arrays: several times faster than one
    # broadcast over (..., B, 3) (fewer, smaller temporaries).
    x, y, z = (np.ascontiguousarray(pts[..., i]) for i in range(3))
    out = np.empty((len(world.boxes), *pts.shape[:-1]))
    for j, b in enumerate(world.boxes):
        c, s = math.cos(b.yaw), math.sin(b.yaw)
        dx, dy = x - b.centre[0], y - b.centre[1]
        qx = np.abs(c * dx + s * dy) - b.half[0]
        qy = np.abs(c * dy - s * dx) - b.half[1]
        qz = np.abs(z - b.centre[2]) - b.half[2]
        inside = np.minimum(np.maximum(np.maximum(qx, qy), qz), 0.0)
        outside = np.sqrt(np.square(np.maximum(qx, 0.0)) + np.square(np.maximum(qy, 0.0))
                          + np.square(np.maximum(qz, 0.0)))
        out[j] = outside + inside
    return out


# --------------------------------------------------------------------------- what moves


@dataclass(frozen=True)
class HeldBlock:
    """A block in the gripper, in the hand frame: ``centre`` (m) of its body, its long axis
    ``yaw`` (rad) from the hand x axis about the hand z axis, ``size`` (length, width, body
    height; m) and ``stud_height`` (m, on its top, towards the palm)."""

    centre: tuple[float, float, float]
    yaw: float
    size: tuple[float, float, float]
    stud_height: float = 0.0

    def points(self) -> np.ndarray:
        """Points (N, 3) on the block's surface, hand frame, at most 20 mm apart."""
        length, width, height = self.size
        top = height / 2 + self.stud_height  # towards the palm: hand -z
        axes = [np.linspace(lo, hi, max(2, math.ceil((hi - lo) / SPACING - 1e-9) + 1))
                for lo, hi in ((-length / 2, length / 2), (-width / 2, width / 2),
                               (-top, height / 2))]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        lo = np.array([-length / 2, -width / 2, -top])
        hi = np.array([length / 2, width / 2, height / 2])
        surface = grid[np.isclose(grid, lo).any(axis=1) | np.isclose(grid, hi).any(axis=1)]
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return surface @ rot.T + np.asarray(self.centre, dtype=float)


@dataclass(frozen=True)
class Body:
    """The moving points: hand-frame points (P, 3) with radii, and which part each is."""

    hand_points: np.ndarray  # (H, 3) hand frame, m
    hand_radii: np.ndarray  # (H,) m
    parts: tuple[str, ...]  # one name per point: the hand points, then the arm's spheres

    def reach_below(self, tcp_offset: float) -> float:
        """How far (m) the lowest hand point reaches below the tool point when the gripper
        points down (the fingertips, or a held block's underside)."""
        return float((self.hand_points[:, 2] + self.hand_radii).max()) - tcp_offset


def _finger_points(gap: tuple[float, float] | None) -> np.ndarray:
    lo, hi = GAP_RANGE if gap is None else np.clip(sorted(gap), *GAP_RANGE)
    # The pads' inner faces anywhere between the two gaps, at most SPACING apart.
    inner = np.linspace(lo / 2, hi / 2, max(1, math.ceil((hi - lo) / 2 / SPACING - 1e-9) + 1))
    ys = np.concatenate((inner, inner + PAD_THICKNESS))
    xs = np.array([-PAD_HALF_WIDTH, PAD_HALF_WIDTH])
    zs = np.linspace(PAD_TOP_Z, FINGERTIP_Z, 3)
    pts = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    return np.concatenate((pts, pts * [1.0, -1.0, 1.0]))


def _palm_points() -> np.ndarray:
    hx, hy = PALM_HALF
    bottom = np.stack(np.meshgrid(np.linspace(-hx, hx, 3), np.linspace(-hy, hy, 5),
                                  [PALM_Z[1]], indexing="ij"), axis=-1).reshape(-1, 3)
    upper = np.array([[x, y, PALM_Z[0]] for x in (-hx, hx) for y in (-hy, 0.0, hy)])
    return np.concatenate((bottom, upper))


def body(finger_gap: tuple[float, float] | None = None, held: HeldBlock | None = None) -> Body:
    """The hand's points: fingers anywhere with a pad gap (m) in the range ``finger_gap``
    (None: anywhere in their travel), the palm, and ``held`` if a block is held."""
    groups = [("fingers", _finger_points(finger_gap)), ("palm", _palm_points())]
    if held is not None:
        groups.append(("held block", held.points()))
    pts = np.concatenate([g for _, g in groups])
    parts = tuple(name for name, g in groups for _ in range(len(g)))
    arm_parts = tuple(part for *_, n, part in ARM_CAPSULES for _ in range(n))
    return Body(pts, np.zeros(len(pts)), parts + arm_parts)


def _arm_spheres(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centres (T, S, 3) along the wrist and forearm capsules, and radii (S,)."""
    centres, radii = [], []
    for i, j, r, n, _ in ARM_CAPSULES:
        u = np.linspace(0.0, 1.0, n)[None, :, None]
        a, b = poses[:, i, :3, 3][:, None], poses[:, j, :3, 3][:, None]
        centres.append(a + u * (b - a))
        radii.append(np.full(n, r))
    return np.concatenate(centres, axis=1), np.concatenate(radii)


def moving_points(poses: np.ndarray, what: Body) -> tuple[np.ndarray, np.ndarray]:
    """Every moving point (T, P, 3) in the base frame for the arm's frames ``poses``
    (T, 8, 4, 4) as kinematics.fk_all gives them, and the points' radii (P,)."""
    hand = poses[:, HAND]
    pts = np.matmul(what.hand_points, hand[:, :3, :3].transpose(0, 2, 1)) + hand[:, None, :3, 3]
    spheres, radii = _arm_spheres(poses)
    return np.concatenate((pts, spheres), axis=1), np.concatenate((what.hand_radii, radii))


# --------------------------------------------------------------------------- the check


@dataclass(frozen=True)
class PlanCheck:
    """The verdict on one path. ``min_clearance`` (m) is the smallest clearance of any checked
    point to any box (+inf with nothing to check); when refused (``ok`` False) ``reason``
    says what would touch what, by how much, where and when, at sample ``index`` (of the
    plan as given) and ``time`` (s, NaN without times), ``part`` against ``obstacle`` at
    ``point`` (base frame m). ``exempt`` names the objects the contact rule let the move
    start or end at."""

    ok: bool
    min_clearance: float
    reason: str = ""
    index: int = -1
    time: float = math.nan
    part: str = ""
    obstacle: str = ""
    point: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    exempt: tuple[str, ...] = ()

    @property
    def min_clearance_mm(self) -> float:
        return round(self.min_clearance * 1e3, 1) if math.isfinite(self.min_clearance) else math.inf


def _validate(q_path: np.ndarray, times: np.ndarray | None, margin: float, contact_zone: float,
              resolution: float) -> tuple[np.ndarray, np.ndarray | None]:
    q = np.asarray(q_path, dtype=float)
    if q.ndim != 2 or q.shape[1] != kinematics.N_JOINTS or q.shape[0] < 1:
        raise ValueError(f"q_path must be (T, 7) joint angles with T >= 1, got shape {q.shape}")
    bad = ~np.isfinite(q)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise ValueError(f"q_path has a non-finite joint angle at sample {k} (joint {j}): "
                         f"{q[k, j]}")
    t = None
    if times is not None:
        t = np.asarray(times, dtype=float)
        if t.shape != (q.shape[0],) or not np.isfinite(t).all() or np.any(np.diff(t) < 0):
            raise ValueError(f"times must be ({q.shape[0]},), finite and non-decreasing, got "
                             f"shape {t.shape}")
    for name, v in (("margin", margin), ("contact_zone", contact_zone)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    if not (math.isfinite(resolution) and resolution > 0):
        raise ValueError(f"resolution must be a finite number > 0, got {resolution!r}")
    return q, t


def _densify(q: np.ndarray, times: np.ndarray | None, steps: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """The path with interval i cut into ``steps[i]`` (joint-space interpolation), and the
    original sample index of every new sample (fractional)."""
    u = np.concatenate([i + np.arange(n) / n for i, n in enumerate(steps)] + [[len(q) - 1.0]])
    k = np.minimum(np.floor(u).astype(int), len(q) - 2)
    w = (u - k)[:, None]
    qd = q[k] + w * (q[k + 1] - q[k])
    td = None if times is None else times[k] + w[:, 0] * (times[k + 1] - times[k])
    return qd, td, u


def _sampled(arm: str, q: np.ndarray, t: np.ndarray | None, what: Body, resolution: float
             ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray, np.ndarray,
                        np.ndarray]:
    """The path sampled finely enough that no moving point travels more than ``resolution``
    between two samples: joints, times, each sample's (fractional) index in the path as
    given, the arm's frames, the moving points (T, P, 3) and their radii (P,)."""
    poses = kinematics.fk_all(arm, q).reshape(-1, kinematics.N_JOINTS + 1, 4, 4)
    pts, radii = moving_points(poses, what)
    u = np.arange(len(q), dtype=float)
    if len(q) > 1:
        move = np.sqrt(np.square(np.diff(pts, axis=0)).sum(axis=-1).max(axis=1))  # (T-1,)
        steps = np.maximum(np.ceil(move / resolution).astype(int), 1)
        if (steps > 1).any():
            q, t, u = _densify(q, t, steps)
            poses = kinematics.fk_all(arm, q)
            pts, radii = moving_points(poses, what)
    return q, t, u, poses, pts, radii


def _describe(part: str, box: Box, clearance: float, margin: float, point: np.ndarray) -> str:
    if clearance < 0 and box.name == TABLE and point[2] < box.top:
        return f"{part} {-clearance * 1e3:.0f} mm below the table top"
    if clearance < 0:
        return f"{part} {-clearance * 1e3:.0f} mm inside {box.name}"
    return (f"{part} {clearance * 1e3:.0f} mm from {box.name} "
            f"(margin {margin * 1e3:.0f} mm)")


def check_plan(arm: str, q_path: np.ndarray, world: World, what: Body, *, margin: float,
               tcp_offset: float, times: np.ndarray | None = None, contact_zone: float = 0.05,
               contact_depth: float = 0.01, resolution: float = 0.005) -> PlanCheck:
    """Check a joint path (T, 7) against ``world`` before it runs: every point of ``what``
    must keep ``margin`` (m) from every box, except where the contact rule (module
    docstring) lets the move start or end at an object, at most ``contact_depth`` (m) into
    it, the tool point (``tcp_offset`` along the hand z axis) within ``contact_zone`` (m) of
    that end. ``times`` (T,) only name the moment in the reason. Bad input (wrong shape,
    NaN) raises ValueError."""
    q, t = _validate(q_path, times, margin, contact_zone, resolution)
    if not (math.isfinite(contact_depth) and contact_depth >= 0):
        raise ValueError(f"contact_depth must be a finite number >= 0, got {contact_depth!r}")
    if not world.boxes:
        return PlanCheck(True, math.inf)
    q, t, u, poses, pts, radii = _sampled(arm, q, t, what, resolution)
    clear = _distances(pts, world) - radii  # (B, T, P)
    per_box = clear.min(axis=2).T  # (T, B)
    hand = poses[:, HAND]
    tcp = hand[:, :3, 3] + hand[:, :3, 2] * tcp_offset
    near_start = np.linalg.norm(tcp - tcp[0], axis=1) <= contact_zone
    near_end = np.linalg.norm(tcp - tcp[-1], axis=1) <= contact_zone
    touching = per_box < margin
    # The contact the move starts in (ends in): the samples up to the first clear one (after
    # the last clear one; none if it never was clear), per box, and never deep.
    leaving = np.cumprod(touching, axis=0).astype(bool)
    arriving = np.cumprod(touching[::-1], axis=0)[::-1].astype(bool) & ~touching.all(axis=0)
    exempt_mask = ((leaving & near_start[:, None]) | (arriving & near_end[:, None])) \
        & (per_box >= -contact_depth)
    checked = np.where(exempt_mask, np.inf, per_box)
    exempt = tuple(b.name for b, s, e in zip(world.boxes, touching[0], touching[-1], strict=True)
                   if s or e)
    k, j = np.unravel_index(int(np.argmin(checked)), checked.shape)
    worst = float(checked[k, j])
    if worst >= margin:
        return PlanCheck(True, worst, exempt=exempt)
    p = int(np.argmin(clear[j, k]))
    point = pts[k, p]
    box = world.boxes[j]
    index = int(round(u[k]))
    when = math.nan if t is None else float(t[k] - t[0])
    at = f"t={when:.2f} s" if t is not None else f"sample {index}/{int(u[-1])}"
    reason = (f"{_describe(what.parts[p], box, worst, margin, point)} at {at}, "
              f"({point[0]:.3f}, {point[1]:.3f}, {point[2]:.3f}) m")
    return PlanCheck(False, worst, reason, index, when, what.parts[p], box.name,
                     (float(point[0]), float(point[1]), float(point[2])), exempt)


# --------------------------------------------------------------------------- over a box


def height_over(points: np.ndarray, box: Box) -> np.ndarray:
    """Height (m) of ``points`` (..., 3) above ``box``'s top where their xy lies over its
    footprint (negative: below the top), +inf where it does not: (...,)."""
    pts = np.asarray(points, dtype=float)
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    dx, dy = pts[..., 0] - box.centre[0], pts[..., 1] - box.centre[1]
    over = (np.abs(c * dx + s * dy) <= box.half[0]) & (np.abs(c * dy - s * dx) <= box.half[1])
    return np.where(over, pts[..., 2] - box.top, np.inf)


@dataclass(frozen=True)
class Overpass:
    """How a path passes over each box of a world: at every checked sample (``index``, its
    fractional sample index in the path as given, (N,)), the least height (m) of the hand's
    points (fingers, palm, held block) above each box's top among those over its footprint,
    +inf where none is: ``height`` (N, B)."""

    index: np.ndarray
    height: np.ndarray

    def least(self) -> np.ndarray:
        """Per box (B,): the least height over it along the path (+inf: never over it)."""
        return self.height.min(axis=0) if len(self.height) else np.full(self.height.shape[1],
                                                                         np.inf)

    def span(self, j: int) -> tuple[float, float] | None:
        """The first and last (fractional) sample index at which the hand is over box ``j``,
        or None if it never is."""
        over = np.flatnonzero(np.isfinite(self.height[:, j]))
        if not len(over):
            return None
        return float(self.index[over[0]]), float(self.index[over[-1]])


def overpass(arm: str, q_path: np.ndarray, world: World, what: Body, *,
             resolution: float = 0.005) -> Overpass:
    """The vertical clearance of the hand (``what``'s hand points: the gripper and a held
    block) over every box of ``world`` along a joint path (T, 7), sampled like
    :func:`check_plan` (no point travels more than ``resolution`` between samples). The
    wrist and forearm are left out: they pass higher, and check_plan keeps them clear."""
    q, _ = _validate(q_path, None, 0.0, 0.0, resolution)
    _, _, u, _, pts, radii = _sampled(arm, q, None, what, resolution)
    n = len(what.hand_points)
    low = pts[:, :n].copy()
    low[..., 2] -= radii[:n]  # a point's lowest reach
    height = np.stack([height_over(low, b).min(axis=1) for b in world.boxes], axis=1) \
        if world.boxes else np.empty((len(u), 0))
    return Overpass(u, height)


__all__ = [
    "ARM_CAPSULES", "TABLE", "Body", "Box", "HeldBlock", "Overpass", "PlanCheck", "World",
    "body", "box_distance", "check_plan", "height_over", "moving_points", "overpass",
    "standing_box", "table_box",
]
