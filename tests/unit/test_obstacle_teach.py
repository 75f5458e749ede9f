"""Teaching over a wall (scene_obstacle_teach): the person lifts their block over their wall
by a few cm, from the scene's known wall geometry; the teach scene's person is unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.human import HumanTeacher, HumanTeacherConfig
from sim_bridge.human.motion import Hurdle, hurdle_lift
from sim_bridge.human.scene import Scene
from sim_bridge.human.teacher import BLOCK_REACH
from sim_bridge.teach_scene import BLOCK_HALF_HEIGHT, OBSTACLE_TEACH, Wall
from sim_bridge.teacher_node import TeacherNodeConfig, make_teacher


def test_wall_footprint_and_crossing() -> None:
    wall = Wall((1.0, 0.0, -0.11), yaw=np.pi / 2)  # long side along base y
    assert wall.top == pytest.approx(-0.04)
    assert wall.over(np.array([1.01, 0.07]))
    assert not wall.over(np.array([1.02, 0.0]))
    assert wall.over(np.array([1.02, 0.0]), grow=0.01)
    u0, u1 = wall.crossing(np.array([0.9, 0.0]), np.array([1.1, 0.0]))
    assert (u0, u1) == (pytest.approx(0.425), pytest.approx(0.575))
    assert wall.crossing(np.array([0.9, 0.2]), np.array([1.1, 0.2])) is None
    with pytest.raises(ValueError, match="half_size"):
        Wall((0.0, 0.0, 0.0), half_size=(0.1, 0.0, 0.1))


def test_hurdle_lift_raises_the_carry_just_enough() -> None:
    wall = Wall((0.0, 0.1, -0.11))
    grasp, place = np.array([0.0, 0.0, -0.15]), np.array([0.0, 0.2, -0.15])
    hurdle = Hurdle(wall, min_z=0.0, grow=0.03)
    lift = hurdle_lift(grasp, place, 0.04, hurdle)
    u = np.linspace(*wall.crossing(grasp, place, 0.03), 50)
    z = grasp[2] + lift + 0.04 * 4 * u * (1 - u)
    assert z.min() == pytest.approx(0.0, abs=1e-4)
    assert hurdle_lift(grasp, np.array([0.3, 0.0, -0.15]), 0.04, hurdle) == 0.0  # misses it


def _teacher(seed: int) -> HumanTeacher:
    cfg = HumanTeacherConfig(seed=seed, noise=False, feedback=False,
                             block_start=OBSTACLE_TEACH.block_start,
                             scene=Scene(wall=OBSTACLE_TEACH.teacher_wall))
    return HumanTeacher(cfg, demos=2)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_person_carries_their_block_a_few_cm_over_their_wall(seed: int) -> None:
    teacher = _teacher(seed)
    frames = teacher.frames()
    wall = OBSTACLE_TEACH.teacher_wall
    blocks = np.array([f.block_base for f in frames if f.grasping])
    bottom = blocks[:, 2] - BLOCK_HALF_HEIGHT
    over = wall.over(blocks, BLOCK_REACH)
    assert over.any(), "the carry does not pass over the wall"
    clearance = bottom[over].min() - wall.top
    peak = bottom.max() - wall.top
    assert 0.025 <= clearance <= 0.07 and peak <= 0.12, (clearance, peak)
    # Still carried onto the target.
    for truth in teacher.truth:
        np.testing.assert_allclose(truth.block_placed[:2], teacher.target[:2], atol=0.02)


def test_without_a_wall_the_person_moves_as_in_the_teach_scene() -> None:
    plain = HumanTeacher(HumanTeacherConfig(seed=4, noise=False), demos=1).plan(0)
    again = HumanTeacher(HumanTeacherConfig(seed=4, noise=False, scene=Scene(wall=None)),
                         demos=1).plan(0)
    for a, b in zip(plain.segments, again.segments, strict=True):
        np.testing.assert_array_equal(a.end, b.end)
        assert a.duration == b.duration
    # Lifts are the usual 5-8 cm there: nothing raised them.
    lift = plain.segments[2]
    assert 0.05 <= lift.end[2] - lift.start[2] <= 0.08


def test_teacher_node_builds_the_wall_teacher_for_the_obstacle_scene() -> None:
    teacher = make_teacher(TeacherNodeConfig(scene="obstacle_teach", demos=1))
    assert teacher.config.scene.wall == OBSTACLE_TEACH.teacher_wall
    assert teacher.config.block_start == OBSTACLE_TEACH.block_start
    assert make_teacher(TeacherNodeConfig(demos=1)).config.scene.wall is None
    with pytest.raises(ValueError, match="scene must be one of"):
        TeacherNodeConfig(scene="kitchen")
    with pytest.raises(ValueError, match="model human"):
        TeacherNodeConfig(scene="obstacle_teach", model="robot_inverse")
