"""Grasp learning in the real MuJoCo grasp scene: recognition of held-out rendered layouts,
a pick with a kinesthetically taught grasp, and the next best grasp after a failing one.

The accuracy bar: `lfd grasp train` measured 100% on held-out layouts (32/32 objects with
60 layouts, 67/67 with 120; camera noise on), and 100% (19/19) on this test's layouts. 90%
leaves room for one miss among these ~19 objects; the bag of words alone (colour weight 0)
scores 79% here (94% on the 120 layouts), so a broken colour histogram, crop or extraction
fails the test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfd import grasp_actions as ga
from lfd import grasp_scan as gs
from services.perception import recogniser as rec
from services.perception.grasps import GraspLibrary

ACCURACY_BAR = 0.90
LAYOUTS = 27  # one in three held out
CFG = gs.ScanConfig()


@pytest.fixture(scope="module")
def views() -> list[gs.View]:
    return gs.render_views(range(500, 500 + LAYOUTS), CFG)


@pytest.fixture(scope="module")
def recogniser(views: list[gs.View]) -> rec.Recogniser:
    train = [v for v in views if v.seed % 3 != 2]
    return rec.Recogniser().fit([v.crop for v in train], [v.label for v in train])


def test_recognition_of_held_out_layouts_meets_the_bar(views, recogniser) -> None:
    held = [v for v in views if v.seed % 3 == 2]
    assert {v.label for v in held} == set(gs.BRICKS)
    preds = recogniser.predict_many([v.crop for v in held])
    ev = rec.evaluate([v.label for v in held], [p.label for p in preds], recogniser.classes)
    print(f"\nheld-out accuracy {ev.accuracy:.1%} on {len(held)} objects\n{ev.table()}")
    assert len(held) >= 15
    assert ev.accuracy >= ACCURACY_BAR


def scan_and_find(sim, recogniser, body: str) -> gs.ScannedObject:
    scan = gs.line_scan(sim, CFG, recogniser)
    names = gs.match_truth(sim, [o.pose for o in scan.objects])
    assert sorted(names.values()) == sorted(gs.BRICKS), "the scan should find all three bricks"
    obj = next(scan.objects[i] for i, b in names.items() if b == body)
    assert obj.label == body
    truth = gs.true_pose(sim, body)
    # Located within 3 mm and 2 degrees by the wrist camera at 38 cm.
    assert math.hypot(obj.pose.x - truth.x, obj.pose.y - truth.y) < 0.003
    assert abs(math.degrees(gs.fold_pi(obj.pose.theta - truth.theta))) < 2.0
    return obj


def test_a_kinesthetically_taught_edge_grasp_lifts_the_red_blue_brick(recogniser) -> None:
    body = "brick_red_blue"
    with gs.new_sim(4001) as sim:
        obj = scan_and_find(sim, recogniser, body)
        lib = GraspLibrary()
        taught = ga.teach_class(sim, CFG, lib, body, body, obj.pose,
                                ga.TEACHER_GRASPS[body][:1], recogniser)
        # What was stored is what the robot did, near what the teacher meant (or its mirror
        # image through the centre, had perception folded the brick's angle the other way).
        t, i = np.array(taught[0].taught[:2]), np.array(taught[0].intended[:2])
        assert min(np.abs(t - i).max(), np.abs(t + i).max()) < 0.003
        assert taught[0].opening > 0.02  # closed on the brick's 63.5 mm side
        start_z = sim.object_poses()[body].position[2]
        again = ga.relocate(sim, CFG, obj.pose, recogniser, gs.bench_height(sim))
        assert again is not None
        obj.pose = again.pose
        result = ga.pick(sim, CFG, lib, obj, recogniser, body, put_back=False)
        assert result.success and result.first_try
        held = sim.object_poses()[body].position
        hand = sim.hand_pose(CFG.arm).position
        assert held[2] - start_z > 0.08  # lifted (10 cm commanded) per ground truth
        assert np.linalg.norm(held[:2] - hand[:2]) < 0.04
        assert sim.gripper_opening(CFG.arm) > 0.02
        assert lib.ranked(body)[0].successes == 1


def test_a_failing_first_grasp_is_followed_by_the_next_best(recogniser) -> None:
    body = "brick_yellow"
    with gs.new_sim(4002) as sim:
        obj = scan_and_find(sim, recogniser, body)
        lib = GraspLibrary()
        # Ranked first (taught first), but 60 mm along a 63.5 mm plate: the fingers close
        # beyond its end, on nothing.
        lib.add(body, 0.06, 0.0, 0.0, note="misses the plate")
        ga.teach_class(sim, CFG, lib, body, body, obj.pose, ga.TEACHER_GRASPS[body][:1], recogniser)
        again = ga.relocate(sim, CFG, obj.pose, recogniser, gs.bench_height(sim))
        assert again is not None
        obj.pose = again.pose
        assert [g.id for g in lib.ranked(body)] == [0, 1]
        result = ga.pick(sim, CFG, lib, obj, recogniser, body, put_back=False)
        a = result.attempts
        assert [x.grasp_id for x in a] == [0, 1]
        assert not a[0].success and "nothing" in a[0].reason
        assert a[1].success and result.success and not result.first_try
        assert sim.object_poses()[body].position[2] - gs.bench_height(sim) > 0.08
        # The failure is remembered: the working grasp is now tried first.
        assert [g.id for g in lib.ranked(body)] == [1, 0]
