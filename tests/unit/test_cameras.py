"""Camera maths (pure) and the rendered cameras: intrinsics, optical-frame pose and depth agree
with what MuJoCo draws."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from protocol import cameras  # noqa: E402
from sim_bridge.sim import Simulator  # noqa: E402

W, H = 640, 480
TABLE_Z = -0.18  # table surface in the base frame


# ---------------------------------------------------------------- pure functions
def test_intrinsics_from_fovy() -> None:
    intr = cameras.intrinsics_from_fovy(60.0, 640, 480)
    assert intr.fy == pytest.approx(240.0 / math.tan(math.radians(30.0)))
    assert intr.fx == intr.fy
    assert (intr.cx, intr.cy) == (319.5, 239.5)
    np.testing.assert_allclose(intr.matrix()[:2, 2], [319.5, 239.5])
    with pytest.raises(ValueError):
        cameras.intrinsics_from_fovy(60.0, 0, 480)


def test_optical_frame_looks_along_mujoco_minus_z() -> None:
    # A MuJoCo camera at identity looks along world -z with image-up = world +y.
    r = cameras.optical_from_mujoco(np.eye(3))
    np.testing.assert_allclose(r[:, 2], [0, 0, -1])  # optical z forward
    np.testing.assert_allclose(r[:, 1], [0, -1, 0])  # optical y down the image
    np.testing.assert_allclose(r[:, 0], [1, 0, 0])  # optical x to the right
    intr = cameras.intrinsics_from_fovy(45.0, 320, 240)
    quat = cameras.matrix_to_quat(r)
    uv, z = cameras.project(np.array([[0.0, 0.1, -2.0]]), intr, np.zeros(3), quat)
    assert z[0] == pytest.approx(2.0)
    assert uv[0, 0] == pytest.approx(intr.cx) and uv[0, 1] < intr.cy  # +y world is up


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
       st.floats(0.2, 5.0), st.floats(0.0, 639.0), st.floats(0.0, 479.0))
def test_project_backproject_round_trip(pos, quat, depth, u, v) -> None:
    intr = cameras.intrinsics_from_fovy(60.0, W, H)
    q = np.array(quat) / np.linalg.norm(quat)
    p = cameras.backproject([u], [v], [depth], intr, np.array(pos), q)
    uv, z = cameras.project(p, intr, np.array(pos), q)
    np.testing.assert_allclose(uv[0], [u, v], atol=1e-6)
    assert z[0] == pytest.approx(depth)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1))
def test_quaternion_matrix_round_trip(quat) -> None:
    q = np.array(quat) / np.linalg.norm(quat)
    r = cameras.quat_to_matrix(q)
    np.testing.assert_allclose(r, Rotation.from_quat(q, scalar_first=True).as_matrix(), atol=1e-9)
    back = cameras.matrix_to_quat(r)
    assert back[0] >= 0
    # q and -q are the same rotation.
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9


def test_reversed_z_depth_conversion() -> None:
    n, f = 0.02, 50.0
    for d in (0.02, 0.5, 2.0, 10.0, 50.0):
        zwin = n * (f - d) / (d * (f - n))  # what the reversed-Z pipeline stores
        assert cameras.depth_from_reversed_z(np.array([zwin]), n, f)[0] == pytest.approx(d, rel=1e-6)


def test_depth_to_points_matches_backproject() -> None:
    intr = cameras.intrinsics_from_fovy(60.0, 8, 6)
    depth = np.full((6, 8), 2.0)
    depth[0, 0] = 0.0
    pts = cameras.depth_to_points(depth, intr)
    assert np.all(np.isnan(pts[0, 0]))
    np.testing.assert_allclose(pts[3, 5], cameras.backproject([5], [3], [2.0], intr)[0])


# ---------------------------------------------------------------- rendered cameras
@pytest.fixture(scope="module")
def sim() -> Simulator:
    s = Simulator("assembly", seed=0)
    yield s
    s.close()


def test_render_shapes_and_types(sim: Simulator) -> None:
    for cam in ("head_camera", "right_hand_camera", "left_hand_camera", "overview"):
        rgb, depth = sim.render(cam, 320, 240, depth=True)
        assert rgb.shape == (240, 320, 3) and rgb.dtype == np.uint8
        assert depth is not None and depth.shape == (240, 320) and depth.dtype == np.float32
        assert rgb.std() > 5  # not a blank frame
    rgb, depth = sim.render("head_camera", 160, 120)
    assert rgb.shape == (120, 160, 3) and depth is None
    with pytest.raises(ValueError):
        sim.render("no_such_camera", 320, 240)
    with pytest.raises(ValueError):
        sim.render("head_camera", 4000, 3000)


def test_head_camera_depth_at_known_table_points_within_2mm(sim: Simulator) -> None:
    info = sim.camera_info("head_camera", W, H)
    assert info.convention.startswith("optical")
    _, depth = sim.render("head_camera", W, H, depth=True)
    rc = cameras.quat_to_matrix(info.quaternion)
    worst = 0.0
    # Bare table points (the bricks sit near y = -0.1 .. -0.46; stay clear of them).
    for point in ([0.9, 0.2, TABLE_Z], [1.2, -0.1, TABLE_Z], [0.7, 0.35, TABLE_Z], [1.0, 0.45, TABLE_Z]):
        uv, _ = cameras.project(np.array(point), info.intrinsics, info.position, info.quaternion)
        u, v = np.round(uv[0]).astype(int)
        assert 0 <= u < W and 0 <= v < H, point
        # Expected depth of the table along the ray through that pixel's centre.
        ray = rc @ np.array([(u - info.cx) / info.fx, (v - info.cy) / info.fy, 1.0])
        expected = (TABLE_Z - info.position[2]) / ray[2]
        worst = max(worst, abs(float(depth[v, u]) - expected))
    assert worst < 0.002, f"depth error {worst * 1000:.2f} mm"


def test_depth_backprojects_onto_the_table_plane(sim: Simulator) -> None:
    info = sim.camera_info("head_camera", W, H)
    _, depth = sim.render("head_camera", W, H, depth=True)
    rows, cols = np.mgrid[300:420:10, 100:540:20]
    pts = cameras.backproject(cols, rows, depth[rows, cols], info.intrinsics, info.position, info.quaternion)
    on_table = (np.abs(pts[:, 2] - TABLE_Z) < 0.01) & (pts[:, 1] > -0.05)  # skip the bricks
    assert on_table.sum() > 50
    np.testing.assert_allclose(pts[on_table, 2], TABLE_Z, atol=0.002)


def test_known_points_project_to_the_expected_pixels(sim: Simulator) -> None:
    info = sim.camera_info("head_camera", W, H)
    rgb, depth = sim.render("head_camera", W, H, depth=True)
    # The table's far edge (x = 1.45 m): table just below its projection, floor just above.
    uv, _ = cameras.project(np.array([1.45, 0.0, TABLE_Z]), info.intrinsics, info.position, info.quaternion)
    u, v = np.round(uv[0]).astype(int)
    assert depth[v + 2, u] < 2.2 and depth[v - 2, u] > 2.2, (depth[v - 2, u], depth[v + 2, u])
    # The top-face centre of red block A projects onto a red pixel at the right depth.
    a = sim.object_poses()["block_a"]
    top = a.position + [0, 0, 0.0125]
    uv, z = cameras.project(top, info.intrinsics, info.position, info.quaternion)
    u, v = np.round(uv[0]).astype(int)
    r, g, b = (int(c) for c in rgb[v, u])
    assert r > 120 and g < 60 and b < 60, (r, g, b)
    # The pixel centre may land next to a stud: allow their 6 mm height.
    assert abs(depth[v, u] - z[0]) < 0.008


def test_wrist_camera_looks_along_the_gripper(sim: Simulator) -> None:
    for arm in ("right", "left"):
        info = sim.camera_info(f"{arm}_hand_camera", 320, 240)
        hand = sim.hand_pose(arm).matrix()
        # Optical z (forward) is the hand's z (approach direction).
        assert cameras.quat_to_matrix(info.quaternion)[:, 2] @ hand[:3, 2] > 0.999
        assert np.linalg.norm(info.position - hand[:3, 3]) < 0.08


def test_head_camera_sees_the_teacher_block_move_with_the_puppet_hand() -> None:
    with Simulator("teach") as teach:
        info = teach.camera_info("head_camera", W, H)
        for hand in ([1.55, -0.2, 0.0], [1.45, 0.15, -0.1]):
            hand = np.array(hand)
            block = hand + [0.0, 0.0, -0.065]  # hanging under the hand sphere, studs up
            teach.pose_puppet({"hand_left": hand, "elbow_left": hand + [0.25, -0.05, 0.2]})
            teach.set_mocap("teacher_block", block)
            teach.step(1)
            assert np.allclose(teach.object_poses()["teacher_block"].position, block)
            rgb, _ = teach.render("head_camera", W, H)
            uv, _ = cameras.project(block, info.intrinsics, info.position, info.quaternion)
            u, v = np.round(uv[0]).astype(int)
            patch = rgb[v - 2:v + 3, u - 2:u + 3].reshape(-1, 3).astype(int)
            red = (patch[:, 0] > 120) & (patch[:, 1] < 60) & (patch[:, 2] < 60)
            assert red.sum() >= 5, patch
