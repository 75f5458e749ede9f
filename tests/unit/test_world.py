"""The executor's world model and the check of planned paths (services/executor/world.py):
pure geometry, no robot."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from protocol import kinematics
from protocol.workcell import FINGERTIP_Z
from services.executor import ik, motions
from services.executor import world as w

ARM = "right"
TABLE_Z = -0.18
TCP = 0.055  # tool point along the hand z axis (the executor's default)
TIP = FINGERTIP_Z - TCP  # the fingertips reach this far below the tool point
TABLE = w.table_box((0.35, 1.45), (-0.6, 0.6), TABLE_Z)
OPEN = (0.088, 0.088)  # pad gap range of open fingers


def pose(p: list[float], yaw: float = 0.0) -> np.ndarray:
    """Joints (7,) putting the tool point at ``p`` with the gripper down at ``yaw``."""
    seed = ik.neutral_down(ARM)
    res = ik.solve_down(ARM, np.asarray(p) + [0.0, 0.0, TCP], yaw, seed, q_rest=seed)
    assert res.ok, res.reason
    return res.q


def line(p0: list[float], p1: list[float], yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Times and joints of a straight tool-point line, gripper down (as the executor plans)."""
    off = np.array([0.0, 0.0, TCP])
    plan = motions.cartesian_line(ARM, pose(p0, yaw), np.asarray(p0) + off,
                                  np.asarray(p1) + off, yaw, 0.15, 0.02)
    assert plan.ok, plan.reason
    return plan.times, plan.q


def check(q: np.ndarray, boxes: tuple[w.Box, ...] = (TABLE,), body: w.Body | None = None,
          margin: float = 0.01, **kw) -> w.PlanCheck:
    return w.check_plan(ARM, q, w.World(boxes), body or w.body(OPEN), margin=margin,
                        tcp_offset=TCP, **kw)


def test_box_distance_is_signed_and_follows_the_yaw() -> None:
    box = w.Box("b", (1.0, 0.0, 0.0), (0.1, 0.02, 0.05), yaw=math.pi / 2)  # long side along y
    world = w.World((box,))
    pts = np.array([[1.0, 0.0, 0.0],  # centre: 2 cm inside (its thin side)
                     [1.0, 0.15, 0.0],  # 5 cm past its end along y
                     [1.05, 0.0, 0.0],  # 3 cm beside it along x
                     [1.05, 0.14, 0.08]])  # past a corner: 3, 4 and 3 cm
    d = w.box_distance(pts, world)[:, 0]
    np.testing.assert_allclose(d, [-0.02, 0.05, 0.03, math.sqrt(0.03**2 + 0.04**2 + 0.03**2)],
                               atol=1e-12)


def test_a_path_through_the_table_is_refused_with_how_far_below_and_when() -> None:
    times, q = line([0.7, -0.3, TABLE_Z + 0.15], [0.7, -0.3, TABLE_Z - 0.02])
    res = check(q, times=times)
    assert not res.ok
    # The fingertips go deepest: 2 cm of tool point below the top, plus the tips below it.
    assert res.min_clearance == pytest.approx(-(0.02 + TIP), abs=1e-3)
    assert (res.part, res.obstacle) == ("fingers", "table")
    # At the end (the time law creeps there: the last samples are within a micrometre).
    assert res.index > 0.9 * len(q) and res.time == pytest.approx(times[res.index])
    assert res.reason.startswith(f"fingers {round((0.02 + TIP) * 1e3)} mm below the table top "
                                 f"at t={res.time:.2f} s"), res.reason


def test_a_path_above_the_table_clears_it_by_the_fingertips_height() -> None:
    _, q = line([0.6, -0.4, TABLE_Z + 0.1], [0.8, -0.2, TABLE_Z + 0.1])
    res = check(q)
    assert res.ok and res.reason == "" and res.exempt == ()
    assert res.min_clearance == pytest.approx(0.1 - TIP, abs=1e-3)


def test_the_margin_is_respected_and_named() -> None:
    _, q = line([0.6, -0.4, TABLE_Z + 0.1], [0.8, -0.2, TABLE_Z + 0.1])
    clearance = 0.1 - TIP
    assert check(q, margin=clearance - 0.002).ok
    res = check(q, margin=clearance + 0.002)
    assert not res.ok and res.min_clearance == pytest.approx(clearance, abs=1e-3)
    assert f"{round(clearance * 1e3)} mm from table (margin {round((clearance + 0.002) * 1e3)} mm)" \
        in res.reason, res.reason


def test_a_held_block_counts_below_the_fingers() -> None:
    _, q = line([0.6, -0.4, TABLE_Z + 0.05], [0.6, -0.4, TABLE_Z + 0.024])
    # Ending with the fingertips 11 mm over the table: clear with a 10 mm margin...
    assert check(q).ok
    # ... but a held brick whose underside is 18 mm below the tool point ends 6 mm over it.
    held = w.HeldBlock((0.0, 0.0, TCP + 0.0055), 0.3, (0.06, 0.03, 0.025), 0.006)
    res = check(q, body=w.body(OPEN, held), contact_zone=0.0)
    assert not res.ok and res.part == "held block" and res.obstacle == "table"
    assert res.min_clearance == pytest.approx(0.024 - 0.0055 - 0.0125, abs=1e-3)


def test_an_obstacle_box_in_the_way_is_hit_and_named() -> None:
    wall = w.standing_box("obstacle", (0.7, -0.3), 0.0, (0.16, 0.03, 0.14), TABLE_Z)
    _, q = line([0.7, -0.45, TABLE_Z + 0.1], [0.7, -0.15, TABLE_Z + 0.1])
    res = check(q, boxes=(TABLE, wall))
    assert not res.ok and res.obstacle == "obstacle"
    assert "inside obstacle" in res.reason and res.min_clearance < -0.01
    assert 0.68 < res.point[0] < 0.72 and -0.34 < res.point[1] < -0.26
    # High enough over it, the same crossing is clear (the fingertips lowest).
    _, q_high = line([0.7, -0.45, TABLE_Z + 0.22], [0.7, -0.15, TABLE_Z + 0.22])
    res = check(q_high, boxes=(TABLE, wall))
    assert res.ok and res.min_clearance == pytest.approx(0.22 - TIP - 0.14, abs=2e-3)


def test_samples_far_apart_are_checked_in_between() -> None:
    """Two samples either side of a wall: the joint-space path between them crosses it."""
    wall = w.standing_box("obstacle", (0.7, -0.3), 0.0, (0.16, 0.03, 0.14), TABLE_Z)
    _, q = line([0.7, -0.45, TABLE_Z + 0.1], [0.7, -0.15, TABLE_Z + 0.1])
    ends = q[[0, -1]]
    assert check(ends, boxes=(TABLE,)).ok  # neither end touches anything
    res = check(ends, boxes=(TABLE, wall))
    assert not res.ok and res.obstacle == "obstacle" and res.index in (0, 1)


def test_a_move_may_end_at_the_block_it_goes_to_but_not_touch_it_on_the_way() -> None:
    """The descent onto A: the palm ends 2 mm over A's studs, the fingertips 5 mm over the
    table (the contact rule); the same descent going on down and back up is refused."""
    a = w.standing_box("block_a", (0.7, -0.3), 0.0, (0.06, 0.03, 0.031), TABLE_Z)
    grasp = [0.7, -0.3, TABLE_Z + 0.0125 + 0.0055]
    _, down = line([0.7, -0.3, TABLE_Z + 0.2], grasp)
    res = check(down, boxes=(TABLE, a))
    assert res.ok, res.reason
    assert set(res.exempt) == {"table", "block_a"}
    # Leaving it again, straight up, is a move that starts at it: also fine.
    assert check(down[::-1], boxes=(TABLE, a)).ok
    # Touching it in the middle of a move (down to it and up again) is not.
    res = check(np.concatenate((down, down[::-1])), boxes=(TABLE, a))
    assert not res.ok and res.obstacle in ("block_a", "table")
    # Nor is ending (or starting) deeper in it than the contact depth.
    _, deep = line([0.7, -0.3, TABLE_Z + 0.2], [0.7, -0.3, TABLE_Z + 0.0125 - 0.01])
    res = check(deep, boxes=(TABLE, a))
    assert not res.ok and "inside block_a" in res.reason
    assert not check(deep[::-1], boxes=(TABLE, a)).ok


def test_a_contact_may_not_last_longer_than_the_contact_zone() -> None:
    """Starting with the fingertips 3 mm over the table and dragging them 20 cm along it."""
    z = TABLE_Z + 0.003 + TIP
    _, q = line([0.55, -0.3, z], [0.75, -0.3, z])
    res = check(q, contact_zone=0.05)
    assert not res.ok and res.obstacle == "table" and "3 mm from table" in res.reason, res.reason
    assert res.index > 0
    assert check(q, contact_zone=0.25).ok  # all of it within the zone: allowed


def test_open_fingers_reach_further_out_than_closed_ones() -> None:
    """A bar 4 cm beside the tool point, across the fingers: open fingers (pads 44-52 mm out)
    hit it, fingers closed on a brick (15-23 mm) keep 17 mm."""
    bar = w.standing_box("bar", (0.7, -0.3 + 0.055), 0.0, (0.3, 0.03, 0.031), TABLE_Z)
    _, q = line([0.65, -0.3, TABLE_Z + 0.04], [0.75, -0.3, TABLE_Z + 0.04])  # hand y along y
    closed = check(q, boxes=(bar,), body=w.body((0.03, 0.03)))
    assert closed.ok and closed.min_clearance == pytest.approx(0.04 - 0.023, abs=2e-3)
    res = check(q, boxes=(bar,), body=w.body(OPEN))
    assert not res.ok and res.part == "fingers" and res.obstacle == "bar"
    assert not check(q, boxes=(bar,), body=w.body(None)).ok  # unknown: anywhere


@pytest.mark.parametrize("bad, message", [
    (np.zeros((5, 6)), r"q_path must be \(T, 7\)"),
    (np.zeros(7), r"q_path must be \(T, 7\)"),
    (np.zeros((0, 7)), r"q_path must be \(T, 7\)"),
    (np.array([[0.0] * 7, [0.0, math.nan, 0, 0, 0, 0, 0]]), r"non-finite joint angle at sample 1 \(joint 1\)"),
], ids=["six_joints", "one_dimensional", "empty", "nan"])
def test_bad_paths_are_refused_with_a_clear_error(bad: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        check(bad)


def test_bad_times_margin_and_boxes_are_refused_with_a_clear_error() -> None:
    q = np.tile(ik.neutral_down(ARM), (3, 1))
    with pytest.raises(ValueError, match=r"times must be \(3,\)"):
        check(q, times=np.zeros(2))
    with pytest.raises(ValueError, match="margin must be a finite number >= 0"):
        check(q, margin=math.nan)
    with pytest.raises(ValueError, match="half extents must be 3 finite numbers > 0"):
        w.Box("flat", (0.0, 0.0, 0.0), (0.1, 0.1, 0.0))
    with pytest.raises(ValueError, match="centre must be 3 finite numbers"):
        w.standing_box("lost", (math.nan, 0.0), 0.0, (0.1, 0.1, 0.1), TABLE_Z)


def test_a_400_sample_plan_is_checked_in_well_under_50_ms() -> None:
    rng = np.random.default_rng(0)
    wall = w.standing_box("obstacle", (0.7, -0.3), 0.3, (0.16, 0.03, 0.14), TABLE_Z)
    blocks = tuple(w.standing_box(f"b{i}", (0.6 + 0.05 * i, -0.5), rng.uniform(-1, 1),
                                  (0.06, 0.03, 0.031), TABLE_Z) for i in range(2))
    q0 = pose([0.65, -0.2, TABLE_Z + 0.12])
    q1 = pose([0.65, -0.45, TABLE_Z + 0.3], yaw=0.5)
    q = q0 + (q1 - q0) * np.linspace(0.0, 1.0, 400)[:, None]
    held = w.HeldBlock((0.0, 0.0, TCP + 0.0055), 0.1, (0.06, 0.03, 0.025), 0.006)
    body = w.body((0.03, 0.03), held)
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        res = check(q, boxes=(TABLE, wall, *blocks), body=body)
        best = min(best, time.perf_counter() - t0)
    print(f"400 samples, {len(body.parts)} points, 4 boxes: {best * 1e3:.1f} ms "
          f"(clearance {res.min_clearance_mm} mm)")
    assert math.isfinite(res.min_clearance)
    assert best < 0.05


def test_the_arm_model_follows_the_forward_kinematics() -> None:
    """The wrist spheres run from W0 to the hand, the hand points sit on the hand frame."""
    q = ik.neutral_down(ARM)
    poses = kinematics.fk_all(ARM, q)[None]
    body = w.body(OPEN)
    pts, radii = w.moving_points(poses, body)
    assert pts.shape == (1, len(body.parts), 3) and radii.shape == (len(body.parts),)
    spheres = pts[0, [i for i, p in enumerate(body.parts) if p in ("forearm", "wrist")]]
    np.testing.assert_allclose(spheres[0], poses[0, 4, :3, 3])
    np.testing.assert_allclose(spheres[-1], poses[0, 7, :3, 3])
    tips = pts[0, [i for i, p in enumerate(body.parts) if p == "fingers"], 2]
    hand = poses[0, 7]
    assert tips.min() == pytest.approx(hand[2, 3] - FINGERTIP_Z, abs=1e-3)  # pointing down
