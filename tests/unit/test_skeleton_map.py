"""Skeleton-joint mapping: constructed poses, sign conventions via Baxter FK, degenerate
geometry, mirror mode, clamping and the real recordings."""

from __future__ import annotations

import itertools
import math
import timeit

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from protocol import codec
from protocol.arrays import NDArray
from protocol.baxter import LOWER, UPPER, forward_kinematics
from protocol.kinect import INFERRED, JOINT_INDEX, N_JOINTS, NOT_TRACKED, TRACKED
from protocol.kinect_csv import read_kinect_csv, shared_data_dir
from protocol.messages import MappedJoints
from services.mapper.skeleton_map import (
    DEFAULT_W1,
    MapperConfig,
    Reason,
    describe,
    map_batch,
    map_frame,
)
from services.smoother.holt import smooth_recording

PI = math.pi
J = JOINT_INDEX
ORIGIN = np.array([0.0, 0.0, 2.5])  # person 2.5 m in front of the sensor, facing it


def body(v) -> np.ndarray:
    """A direction in the teacher's body frame (forward, left, up) -- the same axes as Baxter's
    base frame -- in Kinect camera coordinates (x to the sensor's left = the teacher's right,
    y up, z towards the teacher, so forward is -z)."""
    f, left, u = v
    return np.array([-left, u, -f], dtype=float)


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def skeleton(right_upper, right_fore, left_upper=None, left_fore=None, *,
             bend_forward: float = 0.0, upper: float = 0.3, fore: float = 0.3) -> np.ndarray:
    """25 joints: upright torso (or bent forward at the hips by ``bend_forward`` rad), arm
    segments given as body-frame directions; unused joints at the spine base."""
    p = np.tile(ORIGIN + body((0, 0, 0.9)), (N_JOINTS, 1))
    axis = np.array([math.sin(bend_forward), 0.0, math.cos(bend_forward)])  # hips -> head
    hips = ORIGIN + body((0, 0, 0.9))
    p[J["SpineMid"]] = hips + body(0.2 * axis)
    p[J["Head"]] = hips + body(0.7 * axis)
    sr = hips + body(0.5 * axis) + body((0, -0.18, 0))
    sl = hips + body(0.5 * axis) + body((0, 0.18, 0))
    p[J["ShoulderRight"]], p[J["ShoulderLeft"]] = sr, sl
    left_upper = (0.3, 0.2, -1.0) if left_upper is None else left_upper
    left_fore = (1.0, 0.0, -0.2) if left_fore is None else left_fore
    for s, ua, fa, e, h in ((sr, right_upper, right_fore, "ElbowRight", "HandRight"),
                            (sl, left_upper, left_fore, "ElbowLeft", "HandLeft")):
        p[J[e]] = s + upper * body(unit(ua))
        p[J[h]] = p[J[e]] + fore * body(unit(fa))
    return p


def robot_directions(arm: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Baxter's upper-arm and forearm directions: the E0 and W0 roll axes (their local z)."""
    frames = forward_kinematics(arm, q, all_frames=True)
    return frames[2, :3, 2], frames[4, :3, 2]


def deg_between(u: np.ndarray, v: np.ndarray) -> float:
    return math.degrees(math.atan2(np.linalg.norm(np.cross(u, v)), float(np.dot(u, v))))


SMALL_BEND = math.radians(15)


# --- thesis Fig. 4.12 poses ----------------------------------------------------------------

def test_lateral_raise():
    """Both arms out sideways, horizontal, elbows slightly bent forward (Fig. 4.12a)."""
    fore_r = (math.sin(SMALL_BEND), -math.cos(SMALL_BEND), 0)
    fore_l = (math.sin(SMALL_BEND), math.cos(SMALL_BEND), 0)
    res = map_frame(skeleton((0, -1, 0), fore_r, (0, 1, 0), fore_l), config=MapperConfig())
    assert res.ok, res.reason
    r, lf = res.right.raw, res.left.raw
    np.testing.assert_allclose(r[:4], [-PI / 4, 0.0, PI / 2, SMALL_BEND], atol=1e-9)
    np.testing.assert_allclose(lf[:4], [PI / 4, 0.0, -PI / 2, SMALL_BEND], atol=1e-9)


def test_forward_reach():
    """Both arms straight ahead, horizontal, forearms slightly down (Fig. 4.12b)."""
    fore = (math.cos(SMALL_BEND), 0, -math.sin(SMALL_BEND))
    res = map_frame(skeleton((1, 0, 0), fore, (1, 0, 0), fore))
    assert res.ok, res.reason
    np.testing.assert_allclose(res.right.raw[:4], [PI / 4, 0.0, 0.0, SMALL_BEND], atol=1e-9)
    np.testing.assert_allclose(res.left.raw[:4], [-PI / 4, 0.0, 0.0, SMALL_BEND], atol=1e-9)
    # Robot arm points forward (+x) from each shoulder.
    du, _ = robot_directions("right", res.right.raw)
    assert deg_between(du, np.array([1.0, 0, 0])) < 1e-6


@pytest.mark.parametrize("bend_deg", [30.0, 60.0, 80.0])
def test_forward_bend(bend_deg):
    """Torso bent forward, arms hanging vertically (Fig. 4.12c): relative to the trunk the
    arms are raised forward by the bend angle, S1 = pi/2 - bend."""
    bend = math.radians(bend_deg)
    fore = (math.sin(SMALL_BEND), 0, -math.cos(SMALL_BEND))
    res = map_frame(skeleton((0, 0, -1), fore, (0, 0, -1), fore, bend_forward=bend))
    assert res.ok, res.reason
    assert res.right.raw[1] == pytest.approx(PI / 2 - bend, abs=1e-9)
    assert res.left.raw[1] == pytest.approx(PI / 2 - bend, abs=1e-9)
    assert res.right.raw[0] == pytest.approx(PI / 4, abs=1e-9)
    assert res.left.raw[0] == pytest.approx(-PI / 4, abs=1e-9)


def test_arm_raised_up_front_and_elbow_flexion():
    res = map_frame(skeleton((1, 0, 1), (0, 0, 1)))  # upper arm 45 deg up, forearm vertical
    assert res.ok
    assert res.right.raw[1] == pytest.approx(-PI / 4, abs=1e-9)  # S1 < 0 raises the arm
    assert res.right.raw[3] == pytest.approx(PI / 4, abs=1e-9)
    assert res.right.raw[2] == pytest.approx(PI, abs=1e-9)  # forearm on the head's side


# --- sign conventions against Baxter's kinematics -----------------------------------------

directions = st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: np.linalg.norm(v) > 0.3)


@settings(max_examples=150, deadline=None)
@given(ua=directions, fa=directions)
def test_property_signed_mapping_reproduces_arm_directions(ua, fa):
    """With signed angles the robot's upper arm and forearm point exactly like the teacher's
    (body frame = Baxter base axes) whenever the angles are inside the joint limits, for both
    arms (left arm: mirror image pose)."""
    ua, fa = unit(ua), unit(fa)
    mirror = np.array([1.0, -1.0, 1.0])
    cfg = MapperConfig(signed_s0=True, signed_e0=True, clamp=False)
    res = map_frame(skeleton(ua, fa, ua * mirror, fa * mirror), config=cfg)
    assume(res.ok)
    for arm, u, f in (("right", ua, fa), ("left", ua * mirror, fa * mirror)):
        q = res.arms[arm].raw
        assume(bool(np.all((q >= LOWER) & (q <= UPPER))))
        du, df = robot_directions(arm, q)
        assert deg_between(du, u) < 1e-6
        assert deg_between(df, f) < 1e-6


def test_unsigned_thesis_angles_agree_on_their_half_and_fold_on_the_other():
    # Right arm forward-out, forearm swung in: both signs positive, unsigned == signed.
    p = skeleton((1, -0.5, 0), (0.3, 1, -0.2))
    a = map_frame(p).right.raw
    b = map_frame(p, config=MapperConfig(signed_s0=True, signed_e0=True)).right.raw
    np.testing.assert_allclose(a, b, atol=1e-12)
    # Reach across the body: unsigned S0 folds back to the outer side.
    p = skeleton((1, 0.5, 0), (1, 0.5, -0.3))
    plain = map_frame(p).right.raw[0]
    signed = map_frame(p, config=MapperConfig(signed_s0=True)).right.raw[0]
    theta = math.atan2(0.5, 1.0)
    assert plain == pytest.approx(PI / 4 - theta, abs=1e-9)
    assert signed == pytest.approx(PI / 4 + theta, abs=1e-9)


def test_left_arm_matches_listing_b4_formulas():
    """Left arm: S0 = w (3pi/4 - theta0), E0 = -w theta2 with the listing's vectors,
    computed here independently with arccos."""
    p = skeleton((1, -0.3, -0.4), (0.2, 1, 0.1), (0.7, 0.6, -0.2), (0.1, -0.8, 0.5))
    cfg = MapperConfig(w_s0=0.9, w_s1=1.1, w_e0=0.8, w_e1=1.2)
    res = map_frame(p, config=cfg)

    def ang(u, v):
        return math.acos(np.dot(u, v) / np.linalg.norm(u) / np.linalg.norm(v))

    s, sx, e, h = (p[J["ShoulderLeft"]], p[J["ShoulderRight"]], p[J["ElbowLeft"]],
                   p[J["HandLeft"]])
    v_het = p[J["SpineMid"]] - p[J["Head"]]
    v_se, v_eh, v_ss = e - s, h - e, sx - s
    n1, n2 = np.cross(v_se, v_het), np.cross(v_se, v_eh)
    expected = [0.9 * (3 * PI / 4 - ang(n1, v_ss)), 1.1 * (PI / 2 - ang(v_het, v_se)),
                -0.8 * ang(n1, n2), 1.2 * ang(v_se, v_eh)]
    np.testing.assert_allclose(res.left.raw[:4], expected, atol=1e-9)


def test_mirror_mode_drives_opposite_arm_with_mirrored_joints():
    p = skeleton((1, -0.4, -0.3), (0.4, 0.9, 0.2), (0.8, 0.5, -0.6), (1, 0, 0.4))
    plain = map_frame(p, config=MapperConfig(clamp=False))
    mir = map_frame(p, config=MapperConfig(clamp=False, mirror=True))
    flip = np.array([-1, 1, -1, 1, -1, 1, -1])
    np.testing.assert_allclose(mir.left.raw, plain.right.raw * flip, atol=1e-12)
    np.testing.assert_allclose(mir.right.raw, plain.left.raw * flip, atol=1e-12)
    # Geometrically: the robot's left arm is the mirror image (y -> -y) of the teacher's
    # right arm, as seen in a mirror.
    cfg = MapperConfig(clamp=False, mirror=True, signed_s0=True, signed_e0=True)
    q = map_frame(p, config=cfg).left.raw
    if np.all((q >= LOWER) & (q <= UPPER)):
        du, df = robot_directions("left", q)
        assert deg_between(du, unit((1, 0.4, -0.3))) < 1e-6
        assert deg_between(df, unit((0.4, -0.9, 0.2))) < 1e-6


def test_scale_weights_and_fixed_wrist():
    p = skeleton((1, -0.3, -0.3), (0.5, 0.5, 0.2))
    base = map_frame(p, config=MapperConfig(clamp=False)).right.raw
    cfg = MapperConfig(w_s0=0.5, w_s1=2.0, w_e0=1.5, w_e1=0.7, wrist=(0.1, -0.5, 0.2),
                       clamp=False)
    res = map_frame(p, config=cfg)
    np.testing.assert_allclose(res.right.raw[:4], base[:4] * [0.5, 2.0, 1.5, 0.7], atol=1e-12)
    np.testing.assert_allclose(res.right.raw[4:], [0.1, -0.5, 0.2])
    np.testing.assert_allclose(res.left.raw[4:], [-0.1, -0.5, -0.2])  # mirrored wrist
    assert MapperConfig().wrist == (0.0, DEFAULT_W1, 0.0)


def test_default_w1_points_gripper_roughly_down_in_a_tabletop_pose():
    """Hand in front of the belly over a table, elbow down and out: gripper within 35 deg
    of straight down with the default W1 (and much worse with W1 = 0)."""
    sh = np.array([0.0, -0.18, 1.4])
    hand = sh + np.array([0.35, 0.05, -0.4])
    elbow = sh + np.array([0.08, -0.12, -0.27])
    p = skeleton(elbow - sh, hand - elbow)
    q = map_frame(p).right.angles
    down = np.array([0.0, 0.0, -1.0])
    z_default = forward_kinematics("right", q)[:3, 2]
    q0 = q.copy()
    q0[5] = 0.0
    z_zero = forward_kinematics("right", q0)[:3, 2]
    assert deg_between(z_default, down) < 35
    assert deg_between(z_zero, down) > deg_between(z_default, down) + 20


# --- clamping -------------------------------------------------------------------------------

def test_clamping_and_raw_values():
    p = skeleton((0.2, -0.1, -1), (1, 0, 0))  # arm nearly hanging: S1 above its 1.047 limit
    res = map_frame(p)
    assert res.ok
    assert res.right.raw[1] > UPPER[1]
    assert res.right.angles[1] == UPPER[1]
    assert np.all(res.right.angles >= LOWER) and np.all(res.right.angles <= UPPER)
    unclamped = map_frame(p, config=MapperConfig(clamp=False))
    np.testing.assert_array_equal(unclamped.right.angles, unclamped.right.raw)
    d = res.right.as_dict()
    assert list(d) == ["right_s0", "right_s1", "right_e0", "right_e1", "right_w0",
                       "right_w1", "right_w2"]


# --- degenerate geometry ---------------------------------------------------------------------

def test_arm_hanging_straight_down_cannot_be_mapped():
    res = map_frame(skeleton((0, 0, -1), (0.5, 0, -1)))
    assert not res.ok and not res.right.ok and res.left.ok
    assert res.right.angles is None and res.right.raw is None
    assert "parallel to the body axis" in res.reason and "right" in res.reason
    assert res.right.as_dict() == {}


def test_straight_elbow_cannot_be_mapped():
    res = map_frame(skeleton((1, 0, 0), (1, 0, 0)))
    assert not res.right.ok
    assert "elbow straight" in res.right.reason
    assert "E0" in res.right.reason


def test_missing_nan_and_untracked_joints():
    p = skeleton((1, -0.3, -0.3), (0.5, 0.5, 0.2))
    q = p.copy()
    q[J["HandRight"], 0] = np.nan
    res = map_frame(q)
    assert not res.right.ok and res.left.ok and "missing" in res.right.reason
    q = p.copy()
    q[J["Head"]] = np.inf  # the head is needed by both arms
    res = map_frame(q)
    assert not res.right.ok and not res.left.ok
    states = np.full(N_JOINTS, TRACKED)
    states[J["ElbowLeft"]] = NOT_TRACKED
    res = map_frame(p, states)
    assert res.right.ok and not res.left.ok
    states[J["ElbowLeft"]] = INFERRED
    assert map_frame(p, states).ok
    assert not map_frame(p, states, MapperConfig(accept_inferred=False)).left.ok


def test_zero_length_segment():
    p = skeleton((1, -0.3, -0.3), (0.5, 0.5, 0.2))
    p[J["ElbowRight"]] = p[J["ShoulderRight"]]
    res = map_frame(p)
    assert not res.right.ok and "too short" in res.right.reason


def test_huge_coordinates_never_give_nan():
    p = skeleton((1, -0.3, -0.3), (0.5, 0.5, 0.2)) * 1e200
    res = map_frame(p)
    assert not res.ok
    assert res.right.angles is None


def test_batch_reason_codes_and_nan_fill():
    frames = np.stack([skeleton((1, -0.3, -0.3), (0.5, 0.5, 0.2)),
                       skeleton((0, 0, -1), (0.5, 0, -1)),
                       skeleton((1, 0, 0), (1, 0, 0))])
    res = map_batch(frames)
    assert res.ok[:, 0].tolist() == [True, False, False]
    assert res.reason[:, 0].tolist() == [Reason.OK, Reason.UPPER_ARM_ALONG_BODY,
                                         Reason.ARM_STRAIGHT]
    assert np.isnan(res.angles[1:, 0]).all() and np.isfinite(res.angles[0]).all()
    assert res.detail[1, 0] < 2.0


def test_batch_equals_per_frame():
    rng = np.random.default_rng(4)
    frames = np.stack([skeleton(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3),
                                rng.normal(size=3)) for _ in range(20)])
    batch = map_batch(frames)
    for i in range(20):
        one = map_frame(frames[i])
        for k, arm in enumerate(("right", "left")):
            assert one.arms[arm].ok == batch.ok[i, k]
            if batch.ok[i, k]:
                np.testing.assert_allclose(one.arms[arm].angles, batch.angles[i, k], rtol=0,
                                           atol=1e-12)


# --- single-frame (float) path == batch (numpy) path ----------------------------------------
# map_frame runs the same equations as map_batch, with Python floats instead of numpy arrays
# (skeleton_map._FloatOps vs _ArrayOps); these tests pin the two backends together.

CONFIGS = [MapperConfig(), MapperConfig(mirror=True),
           MapperConfig(clamp=False), MapperConfig(mirror=True, clamp=False),
           MapperConfig(signed_s0=True, signed_e0=True, clamp=False),
           MapperConfig(mirror=True, signed_s0=True, signed_e0=True),
           MapperConfig(w_s0=0.5, w_s1=2.0, w_e0=1.5, w_e1=0.7, wrist=(0.1, -0.5, 0.2)),
           MapperConfig(w_s0=1.3, w_e0=0.6, mirror=True, clamp=False, wrist=(-0.2, 0.3, 1.0)),
           MapperConfig(accept_inferred=False, min_segment=0.1, min_angle_deg=10.0)]


def assert_frame_matches_batch(frames: np.ndarray, states: np.ndarray | None,
                               cfg: MapperConfig) -> int:
    """map_frame on each frame == map_batch on all of them, for both robot arms (and for each
    arm on its own): same ok, same reason text, angles and raw to 1e-12. Returns how many arms
    mapped."""
    batch = map_batch(frames, states, cfg)
    for i in range(len(frames)):
        st_i = None if states is None else states[i]
        both = map_frame(frames[i], st_i, cfg)
        assert both.ok == bool(batch.ok[i].all())
        for k, arm in enumerate(("right", "left")):
            alone = map_frame(frames[i], st_i, cfg, arms=(arm,))
            for res in (both.arms[arm], alone.arms[arm]):
                assert res.ok == batch.ok[i, k], (i, arm, res.reason)
                if batch.ok[i, k]:
                    assert res.reason == ""
                    np.testing.assert_allclose(res.raw, batch.raw[i, k], rtol=0, atol=1e-12)
                    np.testing.assert_allclose(res.angles, batch.angles[i, k], rtol=0,
                                               atol=1e-12)
                else:
                    human = arm if not cfg.mirror else ("left" if arm == "right" else "right")
                    want = (f"robot {arm} arm (teacher's {human}): "
                            + describe(batch.reason[i, k], batch.detail[i, k], cfg))
                    assert res.reason == want
                    assert res.angles is None and res.raw is None
    return int(batch.ok.sum())


@pytest.mark.parametrize("cfg", CONFIGS, ids=range(len(CONFIGS)))
def test_frame_path_matches_batch_on_random_skeletons(cfg):
    rng = np.random.default_rng(11)
    frames = np.stack([skeleton(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3),
                                rng.normal(size=3), bend_forward=rng.uniform(-0.5, 1.2),
                                upper=rng.uniform(0.02, 0.4), fore=rng.uniform(0.02, 0.4))
                       for _ in range(150)])
    frames += rng.normal(scale=0.01, size=frames.shape)  # not exactly symmetric bodies
    assert assert_frame_matches_batch(frames, None, cfg) > 100
    states = rng.choice([NOT_TRACKED, INFERRED, TRACKED], p=[0.02, 0.2, 0.78],
                        size=frames.shape[:2])
    assert_frame_matches_batch(frames, states, cfg)


def constructed_poses() -> np.ndarray:
    """The poses of the tests above (thesis figures, signs, clamping, degenerate ones)."""
    r_lat = (math.sin(SMALL_BEND), -math.cos(SMALL_BEND), 0)
    l_lat = (math.sin(SMALL_BEND), math.cos(SMALL_BEND), 0)
    fwd = (math.cos(SMALL_BEND), 0, -math.sin(SMALL_BEND))
    hang = (math.sin(SMALL_BEND), 0, -math.cos(SMALL_BEND))
    sh = np.array([0.0, -0.18, 1.4])
    hand, elbow = sh + np.array([0.35, 0.05, -0.4]), sh + np.array([0.08, -0.12, -0.27])
    poses = [skeleton((0, -1, 0), r_lat, (0, 1, 0), l_lat),
             skeleton((1, 0, 0), fwd, (1, 0, 0), fwd),
             *[skeleton((0, 0, -1), hang, (0, 0, -1), hang, bend_forward=math.radians(b))
               for b in (30.0, 60.0, 80.0)],
             skeleton((1, 0, 1), (0, 0, 1)),
             skeleton((1, -0.5, 0), (0.3, 1, -0.2)),
             skeleton((1, 0.5, 0), (1, 0.5, -0.3)),
             skeleton((1, -0.3, -0.4), (0.2, 1, 0.1), (0.7, 0.6, -0.2), (0.1, -0.8, 0.5)),
             skeleton((1, -0.4, -0.3), (0.4, 0.9, 0.2), (0.8, 0.5, -0.6), (1, 0, 0.4)),
             skeleton((1, -0.3, -0.3), (0.5, 0.5, 0.2)),
             skeleton(elbow - sh, hand - elbow),
             skeleton((0.2, -0.1, -1), (1, 0, 0)),
             skeleton((0, 0, -1), (0.5, 0, -1)),
             skeleton((1, 0, 0), (1, 0, 0)),
             skeleton((0, 0, 1), (0, 0.3, 1), (0, 0, 1), (0, 0, -1))]
    return np.stack(poses)


@pytest.mark.parametrize("cfg", CONFIGS, ids=range(len(CONFIGS)))
def test_frame_path_matches_batch_on_constructed_poses(cfg):
    assert assert_frame_matches_batch(constructed_poses(), None, cfg) > 0


def degenerate_frames() -> tuple[np.ndarray, np.ndarray]:
    """Frames that each trip one "cannot map" check (or sit just beside it), with states."""
    base = skeleton((1, -0.3, -0.3), (0.5, 0.5, 0.2), (0.8, 0.5, -0.6), (1, 0, 0.4))
    frames, states = [], []

    def add(p, st=None):
        frames.append(p)
        states.append(np.full(N_JOINTS, TRACKED) if st is None else st)

    for joint in ("Head", "SpineMid", "ShoulderRight", "ShoulderLeft", "ElbowRight",
                  "HandRight", "ElbowLeft", "HandLeft"):
        for bad in (np.nan, np.inf, -np.inf, 2e3, 1e200):
            p = base.copy()
            p[J[joint], 1] = bad
            add(p)
        st_ = np.full(N_JOINTS, TRACKED)
        st_[J[joint]] = NOT_TRACKED
        add(base, st_)
        st_ = st_.copy()
        st_[J[joint]] = INFERRED
        add(base, st_)
    add(base * 1e200)
    add(np.zeros((N_JOINTS, 3)))
    for seg, eps in itertools.product((("ElbowRight", "ShoulderRight"), ("HandLeft", "ElbowLeft"),
                                       ("SpineMid", "Head"), ("ShoulderLeft", "ShoulderRight")),
                                      (0.0, 1e-9, 0.0299, 0.0301)):
        p = base.copy()
        p[J[seg[0]]] = p[J[seg[1]]] + eps * unit((1, 2, 3))
        add(p)
    for deg in (0.0, 1e-6, 1.99, 2.01, 5.0, 178.0, 179.99, 180.0):
        a = math.radians(deg)
        add(skeleton((math.sin(a), 0, -math.cos(a)), (1, 0, 0), (-math.sin(a), 0, -math.cos(a)),
                     (1, 0, 0)))  # upper arm near the body axis
        add(skeleton((1, 0, 0), (math.cos(a), math.sin(a), 0), (1, 0, 0),
                     (math.cos(a), 0, math.sin(a))))  # elbow near straight (or folded)
    return np.stack(frames), np.stack(states)


@pytest.mark.parametrize("cfg", CONFIGS, ids=range(len(CONFIGS)))
def test_frame_path_matches_batch_on_degenerate_frames(cfg):
    frames, states = degenerate_frames()
    assert_frame_matches_batch(frames, states, cfg)
    batch = map_batch(frames, states, cfg)
    for code in Reason:  # every reason occurs
        assert (batch.reason == code).any(), code.name


@settings(max_examples=300, deadline=None)
@given(pts=st.lists(st.tuples(*[st.one_of(st.floats(-3, 3), st.just(0.0),
                                          st.just(float("nan")), st.just(float("inf")),
                                          st.just(1e200))] * 3),
                    min_size=8, max_size=8),
       cfg=st.sampled_from(CONFIGS))
def test_property_frame_path_matches_batch(pts, cfg):
    p = skeleton((1, 0, 0), (1, 0, 0))
    for name, xyz in zip(("Head", "SpineMid", "ShoulderRight", "ShoulderLeft", "ElbowRight",
                          "HandRight", "ElbowLeft", "HandLeft"), pts, strict=True):
        p[J[name]] = xyz
    assert_frame_matches_batch(p[None], None, cfg)


def test_frame_maps_only_the_requested_arms():
    p = skeleton((0, 0, -1), (0.5, 0, -1))  # right arm cannot be mapped, left can
    both = map_frame(p)
    left = map_frame(p, arms=["left"])
    assert left.ok and left.reason == "" and left.right is None and list(left.arms) == ["left"]
    np.testing.assert_array_equal(left.left.angles, both.left.angles)
    right = map_frame(p, arms=("right",))
    assert not right.ok and right.reason == both.reason and right.left is None
    mir = map_frame(p, config=MapperConfig(mirror=True), arms=("left",))
    assert not mir.ok and "teacher's right" in mir.reason
    for bad in ((), ("up",), "right"):
        with pytest.raises(ValueError, match="arms"):
            map_frame(p, arms=bad)


def test_benchmark_frame_path_vs_batch_path():
    """Prints the per-frame cost (run with -s to see it); no timed assertion."""
    p = skeleton((1, -0.3, -0.3), (0.5, 0.5, 0.2))
    states = np.full(N_JOINTS, TRACKED, np.uint8)
    cfg = MapperConfig()

    def per_frame_us(fn, n):
        fn()
        return min(timeit.repeat(fn, number=n, repeat=3)) / n * 1e6

    before = per_frame_us(lambda: map_batch(p[None], states[None], cfg), 100)
    both = per_frame_us(lambda: map_frame(p, states, cfg), 1000)
    one = per_frame_us(lambda: map_frame(p, states, cfg, arms=("right",)), 1000)
    print(f"\nper frame: batch path (old map_frame) {before:.0f} us, map_frame both arms "
          f"{both:.1f} us, one arm {one:.1f} us")
    assert map_frame(p, states, cfg).ok


@settings(max_examples=200, deadline=None)
@given(pts=st.lists(st.tuples(*[st.one_of(st.floats(-3, 3), st.just(0.0),
                                          st.just(float("nan")))] * 3),
                    min_size=6, max_size=6),
       seed=st.integers(0, 1000))
def test_property_never_nan(pts, seed):
    """Arbitrary (often degenerate) positions of the six joints used: either a finite,
    in-limit result or ok=False with a reason; never NaN."""
    p = skeleton((1, 0, 0), (1, 0, 0))
    for name, xyz in zip(("Head", "SpineMid", "ShoulderRight", "ShoulderLeft", "ElbowRight",
                          "HandRight"), pts, strict=True):
        p[J[name]] = xyz
    if seed % 3 == 0:
        p[J["ElbowRight"]] = p[J["ShoulderRight"]] + 1e-9  # near-coincident
    res = map_frame(p)
    for arm in (res.right, res.left):
        if arm.ok:
            assert np.isfinite(arm.angles).all() and np.isfinite(arm.raw).all()
            assert np.all(arm.angles >= LOWER) and np.all(arm.angles <= UPPER)
        else:
            assert arm.angles is None and arm.reason


def test_config_validation():
    with pytest.raises(ValueError, match="w_s0"):
        MapperConfig(w_s0=0.0)
    with pytest.raises(ValueError, match="w_e1"):
        MapperConfig(w_e1=float("nan"))
    with pytest.raises(ValueError, match="w1"):
        MapperConfig(wrist=(0.0, 2.5, 0.0))
    with pytest.raises(ValueError, match="wrist"):
        MapperConfig(wrist=(0.0, 0.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="min_segment"):
        MapperConfig(min_segment=-1.0)
    with pytest.raises(ValueError, match="min_angle_deg"):
        MapperConfig(min_angle_deg=90.0)
    with pytest.raises(ValueError, match="mirror"):
        MapperConfig(mirror="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        map_batch(np.zeros((3, 24, 3)))
    with pytest.raises(ValueError):
        map_frame(np.zeros((25, 3)), np.zeros(3))


def test_mapped_joints_of_an_unmapped_frame_carry_no_angles():
    """The wire result of a frame that could not be mapped: no names, no positions, a reason.
    Angles with ok=False (the old zeros), or ok=False without a reason, are refused."""
    names = ["right_s0", "right_s1"]
    failed = MappedJoints(arm="right", names=[], positions=NDArray.of(np.empty(0)), ok=False,
                          reason="upper arm parallel to the body axis")
    assert codec.decode(codec.encode(failed), MappedJoints) == failed
    with pytest.raises(ValueError, match="no joint angles"):
        MappedJoints(arm="right", names=names, positions=NDArray.of(np.zeros(2)), ok=False,
                     reason="why")
    with pytest.raises(ValueError, match="needs a reason"):
        MappedJoints(arm="right", names=[], positions=NDArray.of(np.empty(0)), ok=False)
    with pytest.raises(ValueError, match="needs joint names"):
        MappedJoints(arm="right", names=[], positions=NDArray.of(np.empty(0)))
    with pytest.raises(ValueError, match="NaN"):
        MappedJoints(arm="right", names=names, positions=NDArray.of([0.0, math.nan]))


# --- real recordings -------------------------------------------------------------------------

def _recordings():
    d = shared_data_dir()
    if d is None:
        print("skip reason: kinect-gestures data dir absent (set LFD_SHARED_DIR)")
        pytest.skip("kinect-gestures data dir absent (set LFD_SHARED_DIR)")
    files = sorted(d.glob("*.csv"))
    assert len(files) == 6
    return [read_kinect_csv(f) for f in files]


@pytest.mark.parametrize("smooth", [False, True])
@pytest.mark.parametrize("mirror", [False, True])
def test_real_recordings_map_without_nan_inside_limits(smooth, mirror):
    for rec in _recordings():
        pos, states = rec.positions, rec.states
        if smooth:
            s, have = smooth_recording(rec.t, pos, states)
            pos, states = np.where(have[:, :, None], s, np.nan), None
        res = map_batch(pos, states, MapperConfig(mirror=mirror))
        ok = res.ok
        assert ok.mean() > 0.95, rec.source
        good = res.angles[ok]
        assert np.isfinite(good).all(), rec.source
        assert np.all(good >= LOWER) and np.all(good <= UPPER), rec.source
        assert np.isfinite(res.raw[ok]).all()
        assert np.isnan(res.angles[~ok]).all()
