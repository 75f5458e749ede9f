"""The least clearance of a carried block over the obstacles it passed over
(statemachine/clearance.py): a path over, beside and dipping; the meter's demo windows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.messages import ObjectDetection
from protocol.workcell import OBSTACLE, OBSTACLE_SIZE, TABLE_Z
from services.executor import world
from statemachine.clearance import (
    BLOCK_FOOTPRINT_RADIUS,
    BLOCK_HALF_HEIGHT,
    ClearanceMeter,
    StandingBox,
    clearances,
    least_clearance,
    obstacle_boxes,
)

WALL = StandingBox((0.8, 0.0), 0.0)  # long side along base x: a carry along y crosses it
TOP = TABLE_Z + OBSTACLE_SIZE[2]


def carry(z: np.ndarray | float, x: float = 0.8, n: int = 81) -> np.ndarray:
    """Block centres on a straight carry along y from -0.2 to 0.2 m at height(s) ``z``."""
    y = np.linspace(-0.2, 0.2, n)
    return np.column_stack([np.full(n, x), y, np.broadcast_to(z, (n,))])


def test_a_box_stands_on_the_table_where_the_executor_has_it() -> None:
    assert WALL.top == pytest.approx(TOP)
    box = world.standing_box(OBSTACLE, WALL.xy, 0.4, OBSTACLE_SIZE, TABLE_Z)
    turned = StandingBox(WALL.xy, 0.4)
    assert box.top == pytest.approx(turned.top)
    # Just under the top: inside the executor's box exactly where the footprint is.
    g = np.stack(np.meshgrid(np.linspace(0.68, 0.92, 49), np.linspace(-0.12, 0.12, 49)), -1)
    pts = np.concatenate([g, np.full((*g.shape[:2], 1), TOP - 1e-3)], -1).reshape(-1, 3)
    inside = world.box_distance(pts, world.World((box,)))[:, 0] < 0
    np.testing.assert_array_equal(turned.footprint_distance(pts[:, :2]) == 0, inside)


def test_a_path_over_the_wall_clears_it_by_its_height_above_the_top() -> None:
    got = least_clearance(carry(TOP + 0.05 + BLOCK_HALF_HEIGHT), [WALL])
    assert got == pytest.approx(0.05)
    # Per sample: NaN away from the wall, the clearance over it (the footprint reach counts).
    c = clearances(carry(TOP + 0.05 + BLOCK_HALF_HEIGHT), [WALL])
    y = carry(0.0)[:, 1]
    over = np.abs(y) <= OBSTACLE_SIZE[1] / 2 + BLOCK_FOOTPRINT_RADIUS + 1e-9
    np.testing.assert_array_equal(np.isfinite(c), over)
    assert over.sum() >= 3


def test_a_path_beside_the_wall_passes_over_nothing() -> None:
    # Along the wall, 20 mm from its side, low: the brick's 15 mm half width does not reach.
    y = OBSTACLE_SIZE[1] / 2 + 0.02
    path = np.column_stack([np.linspace(0.6, 1.0, 41), np.full(41, y), np.full(41, -0.1)])
    assert least_clearance(path, [WALL]) is None
    assert least_clearance(path, []) is None
    # 10 mm from it the brick reaches over its edge: below the top, that is a touch.
    path[:, 1] = OBSTACLE_SIZE[1] / 2 + 0.01
    assert least_clearance(path, [WALL]) == pytest.approx(-0.1 - BLOCK_HALF_HEIGHT - TOP)
    # Past its end (along x) as well: nothing.
    assert least_clearance(carry(-0.1, x=0.8 + OBSTACLE_SIZE[0] / 2 + 0.02), [WALL]) is None


def test_a_path_that_dips_over_the_wall_is_measured_at_its_lowest() -> None:
    y = carry(0.0)[:, 1]
    high = TOP + 0.08 + BLOCK_HALF_HEIGHT
    z = high - 0.05 * np.exp(-(((y - 0.01) / 0.01) ** 2))  # 5 cm dip 1 cm past the centre
    got = least_clearance(carry(z), [WALL])
    lowest = np.argmin(z)
    assert got == pytest.approx(z[lowest] - BLOCK_HALF_HEIGHT - TOP)
    assert got == pytest.approx(0.03)  # the dip's bottom, not the 8 cm of the rest
    # The same dip beside the carry's crossing (15 cm along y) is not over the wall.
    z_away = high - 0.05 * np.exp(-(((y - 0.15) / 0.01) ** 2))
    assert least_clearance(carry(z_away), [WALL]) == pytest.approx(0.08, abs=1e-9)


def test_the_least_over_several_obstacles_and_a_turned_one() -> None:
    turned = StandingBox((0.9, 0.1), math.pi / 2)  # long side along base y
    path = np.array([[0.8, 0.0, TOP + 0.07 + BLOCK_HALF_HEIGHT],  # over WALL, 70 mm
                     [0.9, 0.15, TOP + 0.04 + BLOCK_HALF_HEIGHT],  # over turned, 40 mm
                     [0.95, 0.1, TOP + 0.01 + BLOCK_HALF_HEIGHT]])  # 35 mm off its side
    np.testing.assert_allclose(clearances(path, [WALL, turned]), [0.07, 0.04, np.nan])
    assert least_clearance(path, [WALL, turned]) == pytest.approx(0.04)
    tall = StandingBox((0.8, 0.0), 0.0, size=(0.16, 0.03, 0.2))
    assert least_clearance(path[:1], [WALL, tall]) == pytest.approx(0.01)  # the taller counts


def test_obstacles_from_detections_by_label() -> None:
    dets = [ObjectDetection(label="block_a", position=[0.7, 0.0, -0.17]),
            ObjectDetection(label=OBSTACLE, position=[0.9, 0.1, -0.05], yaw=0.3)]
    (box,) = obstacle_boxes(dets)
    assert box == StandingBox((0.9, 0.1), 0.3)
    assert box.size == OBSTACLE_SIZE and box.top == pytest.approx(TOP)
    assert obstacle_boxes(dets, label="wall") == []


@pytest.mark.parametrize("bad", [dict(xy=(0.0,), yaw=0.0), dict(xy=(0.0, math.nan), yaw=0.0),
                                 dict(xy=(0.0, 0.0), yaw=0.0, size=(0.1, 0.0, 0.1))])
def test_a_bad_box_is_refused(bad: dict) -> None:
    with pytest.raises(ValueError, match="StandingBox"):
        StandingBox(**bad)


def _feed(meter: ClearanceMeter, path: np.ndarray, t0: int, dt: int = 33_000_000) -> int:
    for i, p in enumerate(path):
        meter.block_seen(t0 + i * dt, p)
    return t0 + (len(path) - 1) * dt


def test_meter_takes_the_demo_window_and_the_obstacles_seen_before_it() -> None:
    meter = ClearanceMeter()
    early = _feed(meter, carry(TOP + 0.02 + BLOCK_HALF_HEIGHT), 0)  # before any obstacle
    assert meter.demo(0, early).why_none == "no obstacle seen"
    meter.obstacles_seen([WALL])
    low = _feed(meter, carry(TOP + 0.01 + BLOCK_HALF_HEIGHT), early + 10**9)  # not in the demo
    meter.obstacles_seen([])  # a frame without it keeps it
    # During the demo the carrying arm shifts the wall's detection off the carry: ignored.
    meter.obstacles_seen([StandingBox((0.8, 0.3), 0.0)], during_demo=True)
    start = low + 10**9
    end = _feed(meter, carry(TOP + 0.06 + BLOCK_HALF_HEIGHT), start)
    got = meter.demo(start, end)
    assert got.clearance_m == pytest.approx(0.06) and got.samples == 81
    assert got.samples_over == 13 and got.why_none == ""  # |y| <= 30 mm, 5 mm apart
    assert meter.demo(0, end).samples == 0  # asked once: those samples are gone


def test_meter_says_why_a_demo_has_no_clearance() -> None:
    meter = ClearanceMeter()
    meter.obstacles_seen([WALL], during_demo=True)  # none before: taken during the demo
    assert meter.obstacles == [WALL]
    assert meter.demo(0, 10**9).why_none == "block never seen during the demonstration"
    # Seen only before and after the crossing (hidden by the hand over the wall).
    path = carry(TOP + 0.05 + BLOCK_HALF_HEIGHT)
    seen = path[np.abs(path[:, 1]) > 0.1]
    end = _feed(meter, seen, 2 * 10**9)
    got = meter.demo(2 * 10**9, end)
    assert got.clearance_m is None and got.samples == len(seen) and got.samples_over == 0
    assert got.why_none == "block never seen over an obstacle"
    meter.reset()
    assert meter.obstacles == [] and meter.demo(0, 10**19).samples == 0
    with pytest.raises(ValueError, match="radius"):
        ClearanceMeter(radius=-0.01)
