"""The TP skill's pure core (services/learner/tp_skill.py) and its shell (tp_service.py):
demonstrated joints -> hand paths -> TP demos and frames, a reproduction for a new layout,
the demonstrated range, and the reproduce query's parameters."""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np
import pytest

from protocol import kinematics
from protocol.arrays import NDArray
from protocol.keys import Keys
from protocol.messages import Demonstration, Header, SkillRange
from services.executor import ik
from services.executor.motions import min_jerk_s
from services.learner import tp_skill
from services.learner.gmm import GMMParams, ModelError
from services.learner.store import DemoStore
from services.learner.tp_service import TPSkills, hand_paths
from services.learner.tpgmm import fit_tpgmm

ARM4 = [f"right_{j}" for j in ("s0", "s1", "e0", "e1")]
BUMP = 0.12  # m the demonstrated carries rise above the straight line half-way
# Demonstrated layouts: (hand at the grasp, hand at the place), varied in position,
# distance and direction.
LAYOUTS = (((0.72, -0.15, 0.0), (0.60, -0.45, 0.0)),
           ((0.62, -0.20, 0.02), (0.74, -0.42, -0.01)),
           ((0.58, -0.30, 0.0), (0.78, -0.30, 0.02)),
           ((0.75, -0.35, 0.01), (0.55, -0.25, 0.0)))


def carry_joints(grasp, place, bump: float = BUMP, n: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Phase (n,) and S0-E1 (n, 4) of a carry from ``grasp`` to ``place`` (hand positions)
    over a bump, gripper down, by IK."""
    g, p = np.asarray(grasp, dtype=float), np.asarray(place, dtype=float)
    u = np.linspace(0.0, 1.0, n)
    s = min_jerk_s(u)
    points = g + s[:, None] * (p - g)
    points[:, 2] += bump * np.sin(np.pi * s)
    q, out = ik.neutral_down("right"), []
    for x in points:
        r = ik.solve_down("right", x, math.pi, q, config=ik.IKConfig(restarts=0))
        assert r.ok, r.reason
        q = r.q
        out.append(q[:4])
    return u, np.array(out)


def bump_demos(duration_s: float = 3.0) -> list[Demonstration]:
    """The demonstrations of LAYOUTS as the learner stores them (S0-E1, seconds)."""
    demos = []
    for k, (g, p) in enumerate(LAYOUTS):
        u, q = carry_joints(g, p)
        demos.append(Demonstration(demo_id=f"demo-{k + 1}", skill="assembly", arm="right",
                                   joint_names=ARM4, times=NDArray.of(u * duration_s),
                                   positions=NDArray.of(q)))
    return demos


def stacked(demos: list[Demonstration]) -> np.ndarray:
    """(M, T, 1 + 4): phase and joints, as the learner's stack gives them (same lengths)."""
    return np.stack([np.column_stack([d.times.numpy() / d.times.numpy()[-1],
                                      d.positions.numpy()]) for d in demos])


def test_neutral_wrist_is_the_executors() -> None:
    np.testing.assert_array_equal(tp_skill.NEUTRAL_DOWN_WRIST["right"], ik.NEUTRAL_DOWN_RIGHT[4:])
    np.testing.assert_array_equal(tp_skill.NEUTRAL_DOWN_WRIST["left"], ik.NEUTRAL_DOWN_LEFT[4:])


@pytest.mark.parametrize("arm", ["right", "left"])
def test_hand_path_is_the_hand_of_the_wrist_down_ik(arm: str) -> None:
    """From S0-E1 alone, the hand the executor gets when it solves the wrist pointing down
    (on the wrist branch near its neutral posture)."""
    rng = np.random.default_rng(1)
    names = [f"{arm}_{j}" for j in ("s0", "s1", "e0", "e1")]
    checked = 0
    for _ in range(30):
        q = ik.neutral_down(arm) + rng.normal(0.0, 0.25, 7)
        r = ik.solve_wrist_down(arm, q, 0.4)
        if not r.ok or abs(ik.wrap_angle(r.q[4] - ik.neutral_down(arm)[4])) > 1.0:
            continue
        hand = tp_skill.hand_path(arm, names, r.q[None, :4])[0]
        np.testing.assert_allclose(hand, kinematics.fk_hand(arm, r.q)[:3, 3], atol=1e-3)
        checked += 1
    assert checked >= 15


def test_hand_path_needs_the_arm_joints() -> None:
    with pytest.raises(ValueError, match="missing"):
        tp_skill.hand_path("right", ARM4[:3], np.zeros((5, 3)))
    with pytest.raises(ValueError, match="positions must be"):
        tp_skill.hand_path("right", ARM4, np.zeros((5, 3)))


def test_demo_frames_sit_at_its_ends_turned_by_its_direction() -> None:
    u, q = carry_joints(*LAYOUTS[0])
    hand = tp_skill.hand_path("right", ARM4, q)
    np.testing.assert_allclose(hand[0], LAYOUTS[0][0], atol=1e-3)  # the IK'd carry's own ends
    np.testing.assert_allclose(hand[-1], LAYOUTS[0][1], atol=1e-3)
    demo = tp_skill.tp_demo("d", u, hand)
    grasp, place = demo.frames
    np.testing.assert_allclose(grasp.origin, hand[0])
    np.testing.assert_allclose(place.origin, hand[-1])
    d = hand[-1] - hand[0]
    yaw = math.atan2(d[1], d[0])
    for f in (grasp, place):  # x along the carry, z up
        np.testing.assert_allclose(f.rotation[:, 0], [math.cos(yaw), math.sin(yaw), 0.0], atol=1e-12)
        np.testing.assert_allclose(f.rotation[:, 2], [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="no direction"):
        tp_skill.tp_demo("still", u[:2], np.array([[0.6, -0.3, 0.0], [0.601, -0.3, 0.1]]))


@pytest.fixture(scope="module")
def model():
    demos = bump_demos()
    hands = hand_paths("right", tuple(ARM4), stacked(demos))
    assert hands is not None
    return fit_tpgmm([tp_skill.tp_demo(d.demo_id, s[:, 0], h)
                      for d, s, h in zip(demos, stacked(demos), hands, strict=True)], 5)


@pytest.mark.parametrize("grasp, place", [
    ((0.66, -0.22, 0.0), (0.66, -0.42, 0.0)),  # a direction between the demonstrated ones
    ((0.70, -0.40, 0.01), (0.60, -0.18, 0.0)),  # the other way round, longer
], ids=["new-position", "new-direction"])
def test_reproduction_carries_the_demonstrated_bump_to_a_new_layout(model, grasp, place) -> None:
    g, p = np.array(grasp), np.array(place)
    layout = tp_skill.Layout(g, p, tp_skill.direction(g, p, "layout"))
    traj = tp_skill.reproduce(model, layout, "assembly", "right", 3.0, 100)
    mean = traj.means.numpy()
    assert traj.joint_names == ["hand_x", "hand_y", "hand_z"]
    assert traj.times.numpy()[-1] == pytest.approx(3.0) and mean.shape == (100, 3)
    assert traj.covariances is not None and tuple(traj.covariances.shape) == (100, 3, 3)
    # Starts at the new grasp and ends at the new place (within the model's smoothing).
    assert np.linalg.norm(mean[0] - g) < 0.01 and np.linalg.norm(mean[-1] - p) < 0.01
    # Half-way it is as high above the straight line as the demonstrations were.
    mid = mean[len(mean) // 2]
    assert mid[2] - 0.5 * (g[2] + p[2]) > 0.8 * BUMP
    # And on the way from one to the other in xy (no detour sideways).
    assert np.linalg.norm(mid[:2] - 0.5 * (g[:2] + p[:2])) < 0.03


def test_demo_range_spreads_over_the_demonstrations_and_across_pi() -> None:
    starts = np.zeros((3, 3))
    ends = np.array([[0.3 * math.cos(a), 0.3 * math.sin(a), dz] for a, dz in
                     ((math.radians(170), 0.01), (math.radians(-170), -0.02),
                      (math.radians(180), 0.0))])
    ends[2, :2] *= 0.5
    r = tp_skill.demo_range(starts, ends)
    assert r.n_demos == 3
    assert (r.distance_min_m, r.distance_max_m) == pytest.approx((0.15, 0.3))
    # 170 .. 190 degrees, not -170 .. 170 the long way round.
    assert math.degrees(r.direction_max_rad - r.direction_min_rad) == pytest.approx(20.0)
    assert (r.height_min_m, r.height_max_m) == pytest.approx((-0.02, 0.01))
    assert tp_skill.range_from_lineage(tp_skill.range_lineage(r)) == r
    assert tp_skill.range_from_lineage({"range.n_demos": "3"}) is None


def test_layout_parameters_parse() -> None:
    lay = tp_skill.parse_layout("grasp=0.6,-0.2,0.01;place=0.6,-0.4,0.0")
    np.testing.assert_allclose(lay.grasp, [0.6, -0.2, 0.01])
    np.testing.assert_allclose(lay.place, [0.6, -0.4, 0.0])
    assert lay.yaw == pytest.approx(-math.pi / 2)  # from grasp to place
    assert tp_skill.parse_layout(" grasp = 1,2,3 ; place=1,2,3;yaw=0.5 ").yaw == 0.5
    assert lay.as_dict()["place_y"] == pytest.approx(-0.4)


@pytest.mark.parametrize("params, message", [
    ("", "missing grasp and place"),
    ("grasp=0.6,-0.2,0", "missing place"),
    ("grasp=0.6,-0.2;place=0.6,-0.4,0", "grasp must be three finite numbers"),
    ("grasp=a,b,c;place=0.6,-0.4,0", "grasp must be three finite numbers"),
    ("grasp=0.6,-0.2,0;place=0.6,nan,0", "place must be three finite numbers"),
    ("grasp=0.6,-0.2,0;place=0.6,-0.4,0;speed=2", "unknown parameter 'speed'"),
    ("grasp=0.6,-0.2,0;grasp=0.6,-0.2,0;place=0.6,-0.4,0", "given twice"),
    ("grasp=0.6,-0.2,0;place=0.6,-0.4,0;yaw=inf", "yaw must be a finite angle"),
    ("grasp;place=0.6,-0.4,0", "has no value"),
    ("grasp=0.6,-0.2,0;place=0.6,-0.2,0.2", "no direction"),
])
def test_bad_layout_parameters_are_refused_with_what_is_wrong(params, message) -> None:
    with pytest.raises(ValueError, match=message):
        tp_skill.parse_layout(params)


def test_service_fits_stores_and_answers_and_refuses_bad_requests(tmp_path: Path) -> None:
    store = DemoStore(tmp_path)
    keys = Keys()
    service = TPSkills(store, threading.Lock(), keys, "right", 100, 0.0)
    demos = bump_demos()
    data = stacked(demos)
    hands = hand_paths("right", tuple(ARM4), data)
    r = tp_skill.demo_range(hands[:, 0], hands[:, -1])
    lineage = {"arm": "right", "duration_s": "3.0", **tp_skill.range_lineage(r)}
    model = service.fit("assembly", [d.demo_id for d in demos], data, hands, 5, 0, lineage,
                        Header(stamp_ns=7))
    assert store.list_tp_models() == ["assembly"] and model.lineage["skill_kind"] == "tp-gmm"
    assert store.list_models() == []  # the joint shelf is apart
    # A fresh service (a restarted learner) answers from the store.
    again = TPSkills(DemoStore(tmp_path), threading.Lock(), keys, "right", 100, 0.0)
    replies = again.answer(keys.reproduce("assembly"), "grasp=0.66,-0.22,0;place=0.66,-0.42,0")
    assert [k for k, _ in replies] == [keys.reproduce("assembly")]
    reply = replies[0][1]
    assert reply.ok and reply.path is not None and reply.path.demo_range == r
    assert reply.layout["grasp_y"] == pytest.approx(-0.22)
    assert reply.path.times.numpy()[-1] == pytest.approx(3.0)
    bad = again.reproduce("assembly", "grasp=0.66,-0.22;place=0.66,-0.42,0")
    assert not bad.ok and "bad reproduce request" in bad.reason and "grasp must be" in bad.reason
    unknown = again.answer(keys.reproduce("other"), "grasp=0.66,-0.22,0;place=0.66,-0.42,0")
    assert len(unknown) == 1 and not unknown[0][1].ok
    assert "no TP model of skill 'other'" in unknown[0][1].reason
    assert again.answer(keys.pattern("reproduce"), "grasp=0,0,0;place=1,0,0")[0][1].ok


def test_store_refuses_a_tp_model_that_is_not_one(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(60, 1))
    from services.learner.gmm import fit_gmm

    joint = fit_gmm(np.column_stack([np.linspace(0, 1, 60), x]), ("t", "q"), 2)
    store = DemoStore(tmp_path)
    store.save_tp_model(joint.to_skill_model("assembly"))  # a joint model on the TP shelf
    reopened = DemoStore(tmp_path)
    assert reopened.list_tp_models() == []
    assert any("tp_models" in str(p.path) and "stacked frame views" in p.reason
               for p in reopened.problems)
    with pytest.raises(ModelError):
        from services.learner.tpgmm import TPGMM

        TPGMM.from_params(GMMParams.from_skill_model(joint.to_skill_model("x")))
    with pytest.raises(ValueError, match="min"):
        SkillRange(n_demos=1, distance_min_m=0.2, distance_max_m=0.1, direction_min_rad=0.0,
                   direction_max_rad=0.0, height_min_m=0.0, height_max_m=0.0)


def test_demo_clearance_is_the_least_over_the_demos_that_passed_over_an_obstacle() -> None:
    assert tp_skill.demo_clearance([0.05, None, 0.03]) == pytest.approx(0.03)
    assert tp_skill.demo_clearance([None, None]) is None
    assert tp_skill.demo_clearance([-0.004, 0.02]) == 0.0  # a dip below the top: touching
    lineage = tp_skill.clearance_lineage(0.03, 2)
    assert lineage["demo_clearance_n"] == "2"
    assert tp_skill.clearance_from_lineage(lineage) == pytest.approx(0.03)
    assert tp_skill.clearance_lineage(None, 0) == {}
    assert tp_skill.clearance_from_lineage({}) is None
