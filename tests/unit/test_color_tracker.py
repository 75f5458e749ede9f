"""Colour tracking: blocks in rendered head-camera frames against ground truth, synthetic
images with known answers, absent colours and unusable depth."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from protocol.cameras import Intrinsics, matrix_to_quat, project
from services.perception.color_tracker import (
    COLOR_PRESETS,
    ColorSpec,
    Detection,
    TrackerConfig,
    top_height,
    track,
)
from sim_bridge.sim import Simulator

W, H = 320, 240  # the head camera's default stream size
N_PLACEMENTS = 50
BLOCK_HEIGHT = 0.025  # body of the MEGA blocks in scene_assembly, studs excluded
SPECS = [ColorSpec.preset("block_a", "red", block_height=BLOCK_HEIGHT),
         ColorSpec.preset("block_b", "blue", block_height=BLOCK_HEIGHT)]


@dataclass
class Shot:
    seed: int
    rgb: np.ndarray
    depth: np.ndarray
    intr: Intrinsics
    cam_position: np.ndarray
    cam_quat: np.ndarray
    truth: dict[str, np.ndarray]  # position
    yaw: dict[str, float]


def _yaw(q: np.ndarray) -> float:
    return 2.0 * math.atan2(q[3], q[0])  # the blocks only turn about z


@pytest.fixture(scope="module")
def sim() -> Simulator:
    s = Simulator("assembly", seed=0)
    yield s
    s.close()


@pytest.fixture(scope="module")
def shots(sim: Simulator) -> list[Shot]:
    """One render per seeded random placement, shared by the tests."""
    out = []
    for seed in range(N_PLACEMENTS):
        sim.reset(seed)
        rgb, depth = sim.render("head_camera", W, H, depth=True)
        info = sim.camera_info("head_camera", W, H)
        poses = sim.object_poses()
        out.append(Shot(seed, rgb, depth, info.intrinsics, info.position, info.quaternion,
                        {k: poses[k].position for k in ("block_a", "block_b")},
                        {k: _yaw(poses[k].quaternion) for k in ("block_a", "block_b")}))
    return out


def _track(shot: Shot, rgb: np.ndarray | None = None, depth: np.ndarray | None = None,
           specs: list[ColorSpec] = SPECS, config: TrackerConfig | None = None):
    return track(shot.rgb if rgb is None else rgb, shot.depth if depth is None else depth,
                 shot.intr, shot.cam_position, shot.cam_quat, specs, config)


def _yaw_error_deg(a: float, b: float) -> float:
    """Difference of two rectangle yaws, modulo pi."""
    return abs(math.degrees((a - b + math.pi / 2) % math.pi - math.pi / 2))


# --- rendered scene_assembly frames -----------------------------------------------------------

def test_block_a_3d_error_over_50_placements(shots: list[Shot]) -> None:
    errors, yaw_errors, clipped = [], [], 0
    for shot in shots:
        found = {d.label: d for d in _track(shot)}
        assert "block_a" in found, f"seed {shot.seed}: block A not found"
        det = found["block_a"]
        errors.append(float(np.linalg.norm(det.position - shot.truth["block_a"])))
        clipped += det.clipped
        if not det.clipped:
            yaw_errors.append(_yaw_error_deg(det.yaw, shot.yaw["block_a"]))
    err_mm = np.array(errors) * 1e3
    print(f"\nblock A 3D error over {len(err_mm)} placements: median {np.median(err_mm):.2f} mm, "
          f"max {err_mm.max():.2f} mm; yaw error median {np.median(yaw_errors):.2f} deg, "
          f"max {np.max(yaw_errors):.2f} deg ({clipped} clipped by the image border)")
    assert np.median(err_mm) <= 10.0
    assert err_mm.max() <= 10.0  # measured 4.1 mm (a block cut by the image's bottom edge)
    assert np.median(yaw_errors) <= 3.0


def test_both_blocks_found_in_every_placement(shots: list[Shot]) -> None:
    errors_b = []
    for shot in shots:
        found = {d.label: d for d in _track(shot)}
        assert set(found) == {"block_a", "block_b"}, f"seed {shot.seed}: found {sorted(found)}"
        errors_b.append(float(np.linalg.norm(found["block_b"].position - shot.truth["block_b"])))
        assert found["block_a"].area_px > 20 and found["block_b"].area_px > 20
        assert 0.5 <= found["block_a"].confidence <= 1.0
    assert np.median(errors_b) <= 0.010


def test_top_face_without_block_height(shots: list[Shot]) -> None:
    """block_height 0 reports the seen top face: half a block above the centre."""
    shot = shots[0]
    (det,) = _track(shot, specs=[ColorSpec.preset("block_a", "red")])
    assert det.position[2] - shot.truth["block_a"][2] == pytest.approx(BLOCK_HEIGHT / 2, abs=0.003)


def test_absent_colour_gives_no_detection(shots: list[Shot], sim: Simulator) -> None:
    shot = shots[0]
    assert _track(shot, specs=[ColorSpec.preset("thing", "green"),
                               ColorSpec.preset("other", "yellow")]) == []
    # Block A moved out of the camera's view: red is gone, blue still there.
    sim.reset(0)
    sim.set_object_pose("block_a", np.array([0.0, -1.5, -0.1]))
    rgb, depth = sim.render("head_camera", W, H, depth=True)
    assert [d.label for d in _track(shot, rgb, depth)] == ["block_b"]


def test_thesis_red_range_alone_misses_hue_zero_red(shots: list[Shot]) -> None:
    """Rendered red sits at hue 0: H 160-180 alone finds nothing, which is why the preset
    adds the wrapped-around 0-10."""
    thesis_only = ColorSpec("block_a", ((160, 100, 100, 180, 255, 255),))
    assert _track(shots[0], specs=[thesis_only]) == []
    assert len(COLOR_PRESETS["red"]) == 2


@pytest.mark.parametrize("fill", [0.0, np.nan, np.inf, -1.0, 100.0])
def test_unusable_depth_gives_no_detection(shots: list[Shot], fill: float) -> None:
    shot = shots[0]
    assert _track(shot, depth=np.full_like(shot.depth, fill)) == []


def test_mostly_missing_depth_in_blob_gives_no_detection(shots: list[Shot]) -> None:
    shot = shots[0]
    depth = shot.depth.copy()
    rng = np.random.default_rng(0)
    holes = rng.random(depth.shape) < 0.7  # 70% of pixels lost (> 1 - min_valid_fraction)
    depth[holes] = np.nan
    assert _track(shot, depth=depth) == []
    # A few lost pixels are tolerated and do not move the estimate much.
    depth = shot.depth.copy()
    depth[rng.random(depth.shape) < 0.1] = 0.0
    found = {d.label: d for d in _track(shot, depth=depth)}
    assert np.linalg.norm(found["block_a"].position - shot.truth["block_a"]) < 0.010


def test_bad_shapes_are_refused(shots: list[Shot]) -> None:
    shot = shots[0]
    with pytest.raises(ValueError, match="does not match"):
        _track(shot, depth=shot.depth[:10])
    with pytest.raises(ValueError, match="uint8"):
        _track(shot, rgb=shot.rgb.astype(np.float32))


# --- synthetic images with a known answer -------------------------------------------------------

# A camera 1 m above the base origin looking straight down: optical x = base -y,
# optical y = base -x, optical z = base -z.
DOWN = matrix_to_quat(np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
CAM_P = np.array([0.0, 0.0, 1.0])
INTR = Intrinsics(300.0, 300.0, 159.5, 119.5, W, H)


def _synthetic(blocks: list[tuple[tuple[int, int, int], np.ndarray, float, float, float]]
               ) -> tuple[np.ndarray, np.ndarray]:
    """Grey table at z = 0 with flat rectangles (colour, centre xy, yaw, length, width) whose
    top face is at z = 0.02 (depth 0.98)."""
    rgb = np.full((H, W, 3), 128, np.uint8)
    depth = np.full((H, W), 1.0, np.float32)
    for color, centre, yaw, length, width in blocks:
        c, s = math.cos(yaw), math.sin(yaw)
        corners = np.array([[sx * length / 2, sy * width / 2] for sx, sy in
                            ((1, 1), (-1, 1), (-1, -1), (1, -1))]) @ np.array([[c, s], [-s, c]])
        pts = np.column_stack([corners + centre, np.full(4, 0.02)])
        uv, _ = project(pts, INTR, CAM_P, DOWN)
        poly = np.round(uv).astype(np.int32)
        cv2.fillPoly(rgb, [poly], color)
        region = np.zeros((H, W), np.uint8)
        cv2.fillPoly(region, [poly], 255)
        depth[region > 0] = 0.98
    return rgb, depth


@pytest.mark.parametrize("yaw", [-1.2, -0.4, 0.0, 0.3, 1.0])
def test_synthetic_block_position_and_yaw(yaw: float) -> None:
    centre = np.array([0.05, -0.08])
    rgb, depth = _synthetic([((220, 20, 20), centre, yaw, 0.12, 0.05)])
    (det,) = track(rgb, depth, INTR, CAM_P, DOWN, [ColorSpec.preset("a", "red", block_height=0.02)])
    np.testing.assert_allclose(det.position, [centre[0], centre[1], 0.01], atol=0.003)
    assert _yaw_error_deg(det.yaw, yaw) < 3.0
    assert -math.pi / 2 < det.yaw <= math.pi / 2
    assert det.extra["length"] == pytest.approx(0.12, abs=0.01)
    assert not det.clipped and det.confidence == 1.0


def test_several_blobs_largest_first_and_wrapped_red() -> None:
    # Hue ~175 (a crimson) and hue 0 (pure red): both are red.
    rgb, depth = _synthetic([((220, 20, 60), np.array([0.0, 0.1]), 0.0, 0.10, 0.06),
                             ((220, 20, 20), np.array([0.0, -0.1]), 0.0, 0.06, 0.04)])
    dets = track(rgb, depth, INTR, CAM_P, DOWN, [ColorSpec.preset("r", "red", max_objects=3)])
    assert len(dets) == 2 and dets[0].area_px > dets[1].area_px
    np.testing.assert_allclose(dets[0].position[:2], [0.0, 0.1], atol=0.003)
    np.testing.assert_allclose(dets[1].position[:2], [0.0, -0.1], atol=0.003)


def test_speckles_and_tiny_blobs_are_ignored() -> None:
    rgb, depth = _synthetic([])
    rng = np.random.default_rng(1)
    r, c = rng.integers(0, H, 40), rng.integers(0, W, 40)
    rgb[r, c] = (230, 10, 10)  # isolated red pixels
    assert track(rgb, depth, INTR, CAM_P, DOWN, [ColorSpec.preset("r", "red")]) == []


def test_block_cut_by_the_border_is_flagged() -> None:
    rgb, depth = _synthetic([((220, 20, 20), np.array([0.0, -0.52]), 0.0, 0.12, 0.05)])
    (det,) = track(rgb, depth, INTR, CAM_P, DOWN, [ColorSpec.preset("r", "red")])
    assert det.clipped and det.confidence == pytest.approx(0.5)


def test_top_height_picks_the_flat_face_not_studs_or_sides() -> None:
    rng = np.random.default_rng(2)
    z = np.concatenate([np.full(60, 0.0125), np.full(20, 0.0185),  # slab top, studs
                        rng.uniform(-0.0125, 0.0125, 25)])  # a side face
    height, n = top_height(z + rng.normal(0, 2e-4, z.size), 0.003)
    assert height == pytest.approx(0.0125, abs=5e-4) and n >= 60


def test_spec_and_config_validation() -> None:
    with pytest.raises(ValueError, match="6 values"):
        ColorSpec("x", ((0, 0, 0),))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="out of order"):
        ColorSpec("x", ((10, 0, 0, 5, 255, 255),))
    with pytest.raises(ValueError, match="unknown colour"):
        ColorSpec.preset("x", "mauve")
    with pytest.raises(ValueError, match="block_height"):
        ColorSpec.preset("x", "red", block_height=-0.1)
    with pytest.raises(ValueError, match="min_depth"):
        TrackerConfig(min_depth=2.0, max_depth=1.0)
    with pytest.raises(ValueError, match="min_valid_fraction"):
        TrackerConfig(min_valid_fraction=0.0)


def test_a_table_pixel_behind_a_block_edge_does_not_stretch_it() -> None:
    """Eval seed 2019: B near the far edge of the layout; one blue edge pixel whose depth is
    the table behind B. With the tracker's 0.05 m depth window it is dropped and B is located
    within a millimetre; a label given a wide window (0.15 m, meant for the obstacle wall)
    lets it in and B comes out 7 mm long and off."""
    from sim_bridge.scene import named_layout

    sim = Simulator("assembly", seed=2019)
    sim.reset(2019, named_layout("eval", list(sim.objects.free_objects)))
    truth = sim.object_poses()["block_b"].position
    info = sim.camera_info("head_camera", 480, 360)
    rgb, depth = sim.render("head_camera", 480, 360, depth=True)
    sim.close()

    def b(tolerance: float | None) -> Detection:
        spec = ColorSpec.preset("block_b", "blue", block_height=0.025,
                                depth_tolerance=tolerance)
        (det,) = track(rgb, depth, info.intrinsics, info.position, info.quaternion, [spec])
        return det

    good, wide = b(None), b(0.15)
    assert np.linalg.norm(good.position[:2] - truth[:2]) < 0.001
    assert good.extra["length"] < 0.062
    assert np.linalg.norm(wide.position[:2] - truth[:2]) > 0.005  # the failure this guards
    with pytest.raises(ValueError, match="depth_tolerance must be > 0"):
        ColorSpec.preset("x", "blue", depth_tolerance=0.0)
