"""Varied teaching layouts (issue #20): the person sets out a new block start and target for
each demonstration, seeded, within the spread and their reach, the blocks apart, the target
(and in obstacle teaching the wall) moved only while they rest; "fixed" is as it was."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol.arrays import NDArray
from protocol.messages import PuppetState
from sim_bridge.human import HumanTeacher, HumanTeacherConfig
from sim_bridge.human.layouts import BLOCK_REACH, LayoutSpread
from sim_bridge.human.scene import STACK_HEIGHT, TABLE_EDGE_X, TEACHER_TARGET, Scene
from sim_bridge.teach_scene import BLOCK_HALF_HEIGHT, OBSTACLE_TEACH
from sim_bridge.teacher_node import TeacherNode, TeacherNodeConfig, make_teacher

SPREAD = LayoutSpread()
FIXED_BLOCK = np.array(HumanTeacherConfig().block_start)
FIXED_DIRECTION = math.atan2(TEACHER_TARGET[1] - FIXED_BLOCK[1], TEACHER_TARGET[0] - FIXED_BLOCK[0])


def varied(seed: int, demos: int = 4, wall: bool = False, **kw: object) -> HumanTeacher:
    where = ({"block_start": OBSTACLE_TEACH.block_start,
              "scene": Scene(wall=OBSTACLE_TEACH.teacher_wall),
              "layout_spread": LayoutSpread(carry_m=(0.12, 0.22))} if wall else {})
    cfg = HumanTeacherConfig(seed=seed, noise=False, feedback=False, layouts="varied",
                             **{**where, **kw})  # type: ignore[arg-type]
    return HumanTeacher(cfg, demos=demos)


def test_varied_layouts_are_seeded_and_differ_between_demonstrations() -> None:
    a, b, other = varied(3), varied(3), varied(4)
    for i in range(6):
        la, lb = a.layouts(i), b.layouts(i)
        np.testing.assert_array_equal(la.block_start, lb.block_start)
        np.testing.assert_array_equal(la.target, lb.target)
    targets = np.array([a.layouts(i).target for i in range(6)])
    assert np.ptp(targets[:, :2], axis=0).max() > 0.03  # a new layout each time
    assert not np.allclose(targets, [other.layouts(i).target for i in range(6)])
    # The same index always gives the same layout, in whatever order it is asked for.
    late = varied(3)
    np.testing.assert_array_equal(late.layouts(5).target, a.layouts(5).target)


@pytest.mark.parametrize("seed", range(8))
def test_varied_layouts_stay_within_the_spread_on_the_table_and_apart(seed: int) -> None:
    teacher = varied(seed)
    lo, hi = SPREAD.carry_m
    quadrants = []
    middle = 0.5 * (FIXED_BLOCK[:2] + np.array(TEACHER_TARGET[:2]))
    for i in range(12):
        lay = teacher.layouts(i)
        d = lay.carry
        length, angle = float(np.hypot(*d)), math.atan2(d[1], d[0])
        turn = math.remainder(angle - FIXED_DIRECTION, 2 * math.pi)
        assert lo - 1e-12 <= length <= hi + 1e-12 and length >= 0.09  # blocks ~9 cm apart
        assert abs(turn) <= math.radians(SPREAD.turn_deg) + 1e-12
        quadrants.append((length > 0.5 * (lo + hi), turn > 0))
        for p in (lay.block_start, lay.target):
            assert p[0] <= TABLE_EDGE_X - SPREAD.edge_margin_m + 1e-12
            assert p[2] == pytest.approx(-0.18 + BLOCK_HALF_HEIGHT)
        mid = 0.5 * (lay.block_start + lay.target)[:2]
        assert abs(mid[1] - middle[1]) <= SPREAD.shift_m + 1e-12
        assert mid[0] <= middle[0] + SPREAD.shift_m + 1e-12  # moved in only if need be
        assert mid[0] >= middle[0] - 0.1
    # Stratified: each round of four has one carry in each quadrant.
    for r in range(3):
        assert len(set(quadrants[4 * r:4 * r + 4])) == 4, quadrants


@pytest.mark.parametrize("seed", [1, 2, 5])
def test_the_person_reaches_each_layout_and_carries_onto_its_target(seed: int) -> None:
    teacher = varied(seed, demos=4)
    worst = 0.0
    frames = []
    while not teacher.finished:
        frames.append(teacher.step())
        worst = max(worst, teacher._last_solution.shortfall)
    assert worst == 0.0  # never out of reach
    assert all(not f.arm_angles.violations() for f in frames)  # within the joint limits
    assert len(teacher.truth) == 4
    for truth in teacher.truth:
        lay = teacher.layout_of(truth.index)
        np.testing.assert_allclose(truth.block_start, lay.block_start, atol=1e-9)
        np.testing.assert_allclose(truth.block_placed[:2], lay.target[:2], atol=0.02)
        assert truth.block_placed[2] == pytest.approx(lay.target[2] + STACK_HEIGHT, abs=0.01)
    # Between demonstrations the person moves to the next layout's rest, not jumps there (the
    # robot follows them): at 30 Hz under 1 cm a frame for the hand, 5 mm for the pelvis
    # (jumping: 2.5-4.5 cm and 1.3-1.8 cm).
    at_rest = np.array([f.demo < 0 for f in frames])
    near_rest = at_rest[1:] | at_rest[:-1]
    for joint, most in ((teacher.hand_joint, 0.01), (0, 0.005)):  # 0: SpineBase
        path = np.array([f.true_base[joint] for f in frames])
        assert np.linalg.norm(np.diff(path, axis=0), axis=1)[near_rest].max() < most


def test_the_target_moves_only_while_the_person_rests() -> None:
    teacher = varied(2, demos=3)
    frames = teacher.frames()
    shown = [teacher.layout_at(f.t) for f in frames]
    changes = [i for i in range(1, len(frames)) if shown[i] is not shown[i - 1]
               and not np.array_equal(shown[i].target, shown[i - 1].target)]
    assert len(changes) == 2  # before demonstrations 1 and 2
    for i in changes:
        assert frames[i].demo == -1 and frames[i - 1].demo == -1  # at rest
        # The block is put back at the new layout's start as the target moves.
        np.testing.assert_array_equal(frames[i].block_base, shown[i].block_start)
    for f, lay in zip(frames, shown, strict=True):
        if f.demo >= 0:
            np.testing.assert_array_equal(lay.target, teacher.layout_of(f.demo).target)
    first_end, second_start = teacher.truth[0].t_end, teacher.truth[1].t_start
    assert first_end < frames[changes[0]].t < second_start


def test_fixed_layouts_stay_as_they_were() -> None:
    cfg = HumanTeacherConfig(seed=6, noise=False)
    plain = HumanTeacher(cfg, demos=2)
    spread = HumanTeacher(HumanTeacherConfig(seed=6, noise=False,
                                             layout_spread=LayoutSpread(carry_m=(0.1, 0.3))),
                          demos=2)
    fa, fb = plain.frames(), spread.frames()
    assert plain.layouts is None and plain.layout_at(fa[-1].t) is None
    np.testing.assert_array_equal(np.stack([f.true_base for f in fa]),
                                  np.stack([f.true_base for f in fb]))
    for plan in (plain.plan(0), plain.plan(1)):
        np.testing.assert_array_equal(plan.target, TEACHER_TARGET)
        assert np.abs(plan.block_start[:2] - FIXED_BLOCK[:2]).max() <= cfg.block_jitter


@pytest.mark.parametrize("seed", [1, 3])
def test_in_obstacle_teaching_the_wall_stands_across_each_carry(seed: int) -> None:
    teacher = varied(seed, demos=3, wall=True)
    frames = teacher.frames()
    for k in range(3):
        lay = teacher.layout_of(k)
        wall = lay.wall
        assert wall is not None and wall != OBSTACLE_TEACH.teacher_wall
        assert wall.crossing(lay.block_start, lay.target) is not None  # between them
        for p in (lay.block_start, lay.target):
            assert not wall.over(p[:2], BLOCK_REACH)  # neither block touches it
        # Its long side across the carry (turned with it).
        d = lay.carry
        along = math.remainder(wall.yaw - math.atan2(d[1], d[0]), math.pi)
        assert abs(abs(along) - math.pi / 2) < math.radians(12)
        # The person carries over this demonstration's wall (the hurdle is that wall's).
        carried = np.array([f.block_base for f in frames if f.demo == k and f.grasping])
        over = wall.over(carried, BLOCK_REACH)
        assert over.any()
        assert (carried[over, 2] - BLOCK_HALF_HEIGHT - wall.top).min() >= 0.02


def test_bad_layout_settings_are_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match="layouts must be one of fixed, varied"):
        HumanTeacherConfig(layouts="random")
    with pytest.raises(ValueError, match="wall between block and target"):
        HumanTeacherConfig(layouts="varied", scene=Scene(wall=OBSTACLE_TEACH.teacher_wall),
                           layout_spread=LayoutSpread(carry_m=(0.09, 0.18)))
    with pytest.raises(ValueError, match="carry_m"):
        LayoutSpread(carry_m=(0.2, 0.1))
    with pytest.raises(ValueError, match="layouts varied: the human teacher's setting"):
        TeacherNodeConfig(model="robot_inverse", layouts="varied")
    with pytest.raises(ValueError, match="carry_m needs two finite numbers"):
        TeacherNodeConfig(layouts="varied", carry_m=[0.1])
    with pytest.raises(ValueError, match="carry_turn_deg"):
        TeacherNodeConfig(layouts="varied", carry_turn_deg=120.0)
    with pytest.raises(ValueError, match="wall between block and target"):
        make_teacher(TeacherNodeConfig(scene="obstacle_teach", layouts="varied",
                                       carry_m=[0.09, 0.18]))


class _Out:
    def __init__(self) -> None:
        self.sent: list[object] = []

    def put(self, msg: object) -> None:
        self.sent.append(msg)


def _published(config: TeacherNodeConfig, frames: int) -> list[PuppetState]:
    node = TeacherNode(config)
    node.puppet_out, node.skeleton_out = _Out(), _Out()  # type: ignore[assignment]
    node.t0_ns = 0
    for _ in range(frames):
        node._publish(node.teacher.step())
    return node.puppet_out.sent  # type: ignore[attr-defined, return-value]


def test_the_teacher_node_puts_the_layout_on_sim_puppet_when_it_varies() -> None:
    fixed = _published(TeacherNodeConfig(demos=1, noise=False), 3)
    assert all(m.target_position is None and m.wall_pose is None for m in fixed)
    node_cfg = TeacherNodeConfig(demos=2, noise=False, layouts="varied", seed=5)
    sent = _published(node_cfg, 3)
    first = make_teacher(node_cfg).layouts(0)  # type: ignore[attr-defined]
    for m in sent:
        np.testing.assert_allclose(m.target_position, first.target)
        assert m.wall_pose is None
    wall = _published(TeacherNodeConfig(demos=1, noise=False, layouts="varied",
                                        scene="obstacle_teach"), 2)
    teacher_wall = make_teacher(TeacherNodeConfig(demos=1, layouts="varied",
                                                  scene="obstacle_teach")).layouts(0).wall
    np.testing.assert_allclose(wall[-1].wall_pose, [*teacher_wall.center, teacher_wall.yaw])
    with pytest.raises(ValueError, match="wall_pose needs 4 finite numbers"):
        PuppetState(names=[], points=NDArray.of(np.zeros((0, 3))), wall_pose=[0.0, 0.0, 0.0])
