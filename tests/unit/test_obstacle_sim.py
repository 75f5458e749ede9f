"""The obstacle scenes in MuJoCo: the wall is where the layout says and stays put, the head
camera's "green" finds it (and nothing else), and the truth counts what touches it."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import msgspec  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from protocol import codec  # noqa: E402
from protocol.messages import ObstacleTruth, SimTruth  # noqa: E402
from services.perception.color_tracker import ColorSpec, TrackerConfig, track  # noqa: E402
from services.perception.grasps import fold_pi  # noqa: E402
from services.perception.node import PerceptionConfig  # noqa: E402
from sim_bridge.obstacle_truth import ROBOT, ObstacleWatch  # noqa: E402
from sim_bridge.scene import OBSTACLE, OBSTACLE_SIZE, named_layout  # noqa: E402
from sim_bridge.sim import Simulator  # noqa: E402
from sim_bridge.teach_scene import OBSTACLE_TEACH  # noqa: E402


def _yaw(q: np.ndarray) -> float:
    return fold_pi(2.0 * math.atan2(q[3], q[0]))


def _green(sim: Simulator) -> list:
    """Every green blob the head camera sees (up to 4), as perception locates them."""
    info = sim.camera_info("head_camera", 480, 360)
    rgb, depth = sim.render("head_camera", 480, 360, depth=True)
    spec = ColorSpec.preset(OBSTACLE, "green", block_height=0.025, max_objects=4,
                            depth_tolerance=PerceptionConfig().depth_tolerance_by_label[OBSTACLE])
    return track(rgb, depth, info.intrinsics, info.position, info.quaternion, [spec],
                 TrackerConfig())


def test_obstacle_model_is_the_size_the_executor_expects() -> None:
    sim = Simulator("obstacle")
    geom = sim.model.geom(OBSTACLE)
    np.testing.assert_allclose(2 * geom.size, OBSTACLE_SIZE)
    assert sim.model.body(OBSTACLE).mocapid[0] >= 0  # kinematic: nothing pushes or tips it
    # Standing on the table: its bottom at the table top (base z -0.18).
    assert sim.object_poses()[OBSTACLE].position[2] - OBSTACLE_SIZE[2] / 2 == pytest.approx(-0.18)


def test_eval_layout_puts_the_wall_between_a_and_b_and_it_stays() -> None:
    sim = Simulator("obstacle")
    sim.layout = named_layout("eval", sim.objects.movable)
    for seed in (3, 4):
        sim.reset(seed)
        poses = sim.object_poses()
        a, b, o = (poses[n].position for n in ("block_a", "block_b", OBSTACLE))
        np.testing.assert_allclose(o[:2], (a[:2] + b[:2]) / 2, atol=0.025)
        sim.step(300)
        np.testing.assert_allclose(sim.object_poses()[OBSTACLE].position, o, atol=1e-9)
    assert sim.warnings() == {}


def test_head_camera_green_sees_the_wall_and_nothing_else() -> None:
    sim = Simulator("obstacle")
    sim.layout = named_layout("eval", sim.objects.movable)
    errors = []
    for seed in range(6):
        sim.reset(seed)
        truth = sim.object_poses()[OBSTACLE]
        found = _green(sim)
        assert len(found) == 1, f"seed {seed}: {len(found)} green blobs"
        errors.append((np.linalg.norm(found[0].position[:2] - truth.position[:2]),
                       abs(fold_pi(found[0].yaw - _yaw(truth.quaternion)))))
    xy, yaw = np.array(errors).T
    assert xy.max() < 0.002 and np.median(xy) < 0.001, xy  # 0.9 and 0.1 mm measured
    assert yaw.max() < math.radians(2.0), yaw
    # Table, floor, robot: none green. (scene_teach's person wears green; it never runs with
    # the obstacle label: --scene obstacle teaches in obstacle_teach.)
    assert _green(Simulator("assembly")) == []
    # The obstacle teach scene: the person's wall is green (the sequencer measures the
    # carry's clearance over it), and nothing else there is (the person wears grey).
    (wall,) = _green(Simulator("obstacle_teach"))
    truth = OBSTACLE_TEACH.teacher_wall
    assert np.linalg.norm(wall.position[:2] - truth.center[:2]) < 0.003  # 1.7 mm measured
    assert wall.position[2] + 0.0125 == pytest.approx(truth.top, abs=1e-3)  # its top face
    assert abs(fold_pi(wall.yaw - truth.yaw)) < math.radians(2.0)


def test_truth_counts_a_block_pushed_into_the_wall() -> None:
    sim = Simulator("obstacle", seed=1)
    watch = ObstacleWatch.of(sim.model)
    assert watch is not None and ObstacleWatch.of(Simulator("assembly").model) is None
    for _ in range(40):
        sim.step(10)
        watch.tick(sim.data)
    assert watch.contact_samples == {} and watch.min_clearance > 0.03
    # Block A dropped onto the wall's top.
    wall = sim.object_poses()[OBSTACLE].position
    sim.objects.set_pose("block_a", wall + np.array([0.0, 0.0, OBSTACLE_SIZE[2] / 2 + 0.02]))
    for _ in range(60):
        sim.step(10)
        watch.tick(sim.data)
    assert watch.contact_samples.get("block_a", 0) >= 10 and ROBOT not in watch.contact_samples
    assert watch.max_force > 0.1 and 0.0 <= watch.max_penetration < 0.002
    assert watch.min_clearance <= 0.0 + 1e-3
    message = SimTruth(obstacle=ObstacleTruth(**watch.summary()))
    assert codec.decode(codec.encode(message), SimTruth).obstacle == message.obstacle


def test_sim_truth_without_an_obstacle_still_decodes() -> None:
    old = msgspec.json.encode({"objects": [{"name": "block_a", "position": [0, 0, 0],
                                            "orientation": [1, 0, 0, 0]}]})
    assert msgspec.json.decode(old, type=SimTruth).obstacle is None
