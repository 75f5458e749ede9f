"""The obstacle scene's layouts (pure) and what they are for: a minimum-jerk joint carry from
A to above B, which knows nothing of the wall, goes through it in most seeded layouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import baxter
from services.executor.ik import solve_down
from sim_bridge.scene import (
    OBSTACLE,
    OBSTACLE_MIN_X,
    OBSTACLE_SIZE,
    Between,
    Layout,
    draw_placements,
    fold_half_turn,
    named_layout,
)
from sim_bridge.teach_scene import Wall

SCENE_OBJECTS = ["block_a", "block_b", OBSTACLE]
TABLE_Z = -0.18
BLOCK_HALF = np.array([0.03, 0.015, 0.0125])  # MEGA brick body
STUD = 0.006
TCP = 0.055


def _placements(layout: Layout, seed: int) -> dict[str, tuple[np.ndarray, float]]:
    rng = np.random.default_rng(seed)
    return {n: (xy, yaw) for n, xy, yaw in draw_placements(rng, layout, SCENE_OBJECTS)}


@pytest.mark.parametrize("name", ["default", "eval"])
def test_obstacle_stands_between_a_and_b_across_their_line(name: str) -> None:
    layout = named_layout(name, SCENE_OBJECTS)
    assert OBSTACLE in layout.between and OBSTACLE not in layout.ranges
    for seed in range(50):
        p = _placements(layout, seed)
        (a, _), (b, _), (o, yaw) = p["block_a"], p["block_b"], p[OBSTACLE]
        d = np.linalg.norm(b - a)
        assert d >= 0.22
        u = (b - a) / d
        off = o - (a + b) / 2
        assert abs(off @ u) <= 0.01 + 1e-12 and abs(off @ [-u[1], u[0]]) <= 0.02 + 1e-12
        # Its long side (body x) within 8 degrees of square to the A-B line.
        long_side = np.array([math.cos(yaw), math.sin(yaw)])
        assert abs(long_side @ u) <= math.sin(math.radians(8.0)) + 1e-9
        assert -math.pi / 2 < yaw <= math.pi / 2
        # The wall keeps clear of both blocks (their half-diagonal 33.5 mm, its half
        # thickness 15 mm) with room for the fingers.
        assert d / 2 - 0.01 - OBSTACLE_SIZE[1] / 2 - math.hypot(0.03, 0.015) >= 0.05
        assert a[0] >= OBSTACLE_MIN_X and b[0] >= OBSTACLE_MIN_X


def test_layouts_without_an_obstacle_draw_as_before() -> None:
    """No obstacle in the scene: no Between rule and the same ranges (so the same draws)."""
    for name in ("default", "eval"):
        plain = named_layout(name, ["block_a", "block_b"])
        assert plain.between == {}
        assert plain.ranges["block_a"][0][0] < OBSTACLE_MIN_X  # not cut for the wall
    assert named_layout("default", ["block_a", OBSTACLE]).between == {}  # nothing to stand between


def test_between_rule_places_at_the_midpoint_and_checks_its_input() -> None:
    rule = Between("a", "b", along=(0.0, 0.0), across=(0.0, 0.0), yaw=(0.0, 0.0))
    xy, yaw = rule.place(np.random.default_rng(0), np.array([0.0, 0.0]), np.array([0.0, -0.3]))
    np.testing.assert_allclose(xy, [0.0, -0.15])
    assert yaw == pytest.approx(0.0)  # long side along x, across a line along -y
    assert fold_half_turn(math.pi) == pytest.approx(0.0)
    assert fold_half_turn(-math.pi / 2) == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="twice"):
        Between("a", "a")
    with pytest.raises(ValueError, match="along"):
        Between("a", "b", along=(0.1, -0.1))
    ranged = ((0.6, 0.7), (-0.3, -0.1), (0.0, 0.0))
    with pytest.raises(ValueError, match="does not place"):
        Layout({"a": ranged}, between={"o": Between("a", "b")})
    with pytest.raises(ValueError, match="range and a Between"):
        Layout({"a": ranged, "b": ranged}, between={"a": Between("a", "b")})
    far = Layout({"a": ranged, "b": ranged}, between={"o": Between("a", "b", min_distance=1.0)})
    with pytest.raises(ValueError, match="1.0 m apart"):
        draw_placements(np.random.default_rng(0), far, ["a", "b", "o"])


def _hand_down(tcp: np.ndarray, yaw: float, seed: np.ndarray | None) -> np.ndarray:
    res = solve_down("right", tcp + np.array([0.0, 0.0, TCP]), yaw, seed)
    assert res.ok, res.reason
    return res.q


def min_jerk_carry_hits(a: np.ndarray, a_yaw: float, b: np.ndarray, b_yaw: float,
                        wall: Wall, samples: int = 120) -> tuple[bool, float]:
    """Whether the held block A or the fingertips enter the wall on a joint-space line (the
    path of any joint min-jerk move) from A lifted 10 cm to A 2 cm above B's studs; and the
    lowest height of the held block's bottom over the wall's footprint minus its top (NaN:
    never over it)."""
    z_table_block = TABLE_Z + BLOCK_HALF[2]
    start = np.array([*a, z_table_block + 0.10])
    end = np.array([*b, z_table_block + 2 * BLOCK_HALF[2] + STUD + 0.02])
    q0 = _hand_down(start, a_yaw, None)
    q1 = _hand_down(end, b_yaw, q0)
    corners = np.array([[sx, sy, sz] for sx in (-1, 0, 1) for sy in (-1, 1) for sz in (-1, 1)]) * BLOCK_HALF
    half = np.asarray(wall.half_size)
    hit, lowest = False, math.inf
    for s in np.linspace(0.0, 1.0, samples):
        pose = baxter.forward_kinematics("right", q0 + s * (q1 - q0))
        tcp = pose[:3, 3] + TCP * pose[:3, 2]
        # The held block: centred on the tool point, turned with the hand about base z.
        points = tcp + corners @ _yaw_only(pose[:3, :3]).T
        local_xy = np.abs(wall.local_xy(points[:, :2]))
        inside = (local_xy[:, 0] <= half[0]) & (local_xy[:, 1] <= half[1]) & \
            (points[:, 2] <= wall.top) & (points[:, 2] >= wall.center[2] - half[2])
        hit |= bool(inside.any())
        over = wall.over(points[:, :2])
        if over.any():
            lowest = min(lowest, float(points[over, 2].min() - wall.top))
    return hit, (lowest if math.isfinite(lowest) else math.nan)


def _yaw_only(r: np.ndarray) -> np.ndarray:
    """The rotation about base z nearest ``r``'s x axis (a gripper pointing down)."""
    yaw = math.atan2(r[1, 0], r[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_a_min_jerk_joint_carry_hits_the_wall_in_most_eval_layouts() -> None:
    layout = named_layout("eval", SCENE_OBJECTS)
    hits = []
    for seed in range(20):
        p = _placements(layout, seed)
        (a, a_yaw), (b, b_yaw), (o, o_yaw) = p["block_a"], p["block_b"], p[OBSTACLE]
        wall = Wall((float(o[0]), float(o[1]), TABLE_Z + OBSTACLE_SIZE[2] / 2), yaw=o_yaw)
        hit, _ = min_jerk_carry_hits(a, a_yaw, b, b_yaw, wall)
        hits.append(hit)
    fraction = float(np.mean(hits))
    print(f"min-jerk joint carries through the wall: {fraction:.0%} of 20 eval layouts")
    assert fraction >= 0.8
