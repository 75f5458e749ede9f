"""Segmentation by object-hand distance on synthetic tracks with known truth, and the
pairing of skeleton frames with detections by stamp that feeds it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.kinect import JOINT_INDEX
from protocol.messages import SegmentEvent
from statemachine.pairing import PairedFrame, PairingConfig, StampPairer, kinect_to_base
from statemachine.segmenter import (
    Segmenter,
    SegmenterConfig,
    SegmentOutput,
    segment_series,
    to_segment_event_fields,
)

DT_NS = 33_333_333  # 30 fps
A = np.array([0.55, -0.20, 0.02])  # block A on the table (centroid)
B = np.array([0.55, 0.20, 0.02])  # block B, the target
ON_B = B + np.array([0.0, 0.0, 0.04])  # A pressed onto B
HOME = np.array([0.30, -0.30, 0.30])  # the teacher's hand at rest
GRIP = np.array([0.0, 0.0, 0.03])  # hand joint sits 3 cm above the block's centroid
TOL = 3  # frames


def _lerp(p: np.ndarray, q: np.ndarray, n: int, smooth: bool = False) -> np.ndarray:
    """n points from p (exclusive) to q (inclusive)."""
    s = np.arange(1, n + 1) / n
    if smooth:  # minimum-jerk profile: slow start and stop, as people move
        s = 10 * s**3 - 15 * s**4 + 6 * s**5
    return p + s[:, None] * (q - p)


@dataclass
class Track:
    hands: list[np.ndarray] = field(default_factory=list)
    objects: list[np.ndarray] = field(default_factory=list)
    grasps: list[int] = field(default_factory=list)  # true first frame within grasp distance
    ends: list[int] = field(default_factory=list)  # true place / let-go frame
    end_reasons: list[str] = field(default_factory=list)

    def add(self, hands: np.ndarray, objects: np.ndarray) -> None:
        self.hands.extend(hands)
        self.objects.extend(objects)

    @property
    def n(self) -> int:
        return len(self.hands)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        stamps = np.arange(self.n, dtype=np.int64) * DT_NS + 1_000_000_000
        return stamps, np.array(self.hands), np.array(self.objects)


def demo(tr: Track, start: np.ndarray, *, let_go_at: np.ndarray | None = None,
         dwell: int = 12, reach: int = 15, carry: int = 40) -> np.ndarray:
    """Append one demonstration: rest, reach, close, carry, put down, retreat.

    The block ends on B (placed), or at ``let_go_at`` (released away from B). The
    truth frames are computed from the noise-free tracks. Returns where the block ends.
    """
    begin = tr.n
    hand0 = tr.hands[-1] if tr.hands else HOME
    obj = start.copy()
    rest = 20
    tr.add(np.repeat(hand0[None], rest, 0), np.repeat(obj[None], rest, 0))
    # reach: the hand closes in on the block
    h = _lerp(hand0, obj + GRIP, reach, smooth=True)
    tr.add(h, np.repeat(obj[None], reach, 0))
    # close the fingers: nothing moves for a moment
    tr.add(np.repeat((obj + GRIP)[None], 8, 0), np.repeat(obj[None], 8, 0))
    dest = ON_B if let_go_at is None else let_go_at
    above = dest + np.array([0.0, 0.0, 0.08])
    o = np.vstack([_lerp(obj, obj + [0, 0, 0.10], 8, smooth=True),
                   _lerp(obj + [0, 0, 0.10], above, carry, smooth=True),
                   _lerp(above, dest, 8)])  # press down, stops at contact
    tr.add(o + GRIP, o)
    contact = tr.n - 1
    # hold it there, then take the hand away; the block stays
    tr.add(np.repeat((dest + GRIP)[None], dwell, 0), np.repeat(dest[None], dwell, 0))
    away = _lerp(dest + GRIP, HOME, 20, smooth=True)
    tr.add(away, np.repeat(dest[None], 20, 0))
    tr.add(np.repeat(HOME[None], 20, 0), np.repeat(dest[None], 20, 0))

    hands, objects = np.array(tr.hands), np.array(tr.objects)
    d = np.linalg.norm(hands - objects, axis=1)
    near = np.flatnonzero(d[begin:] < SegmenterConfig().grasp_distance_m) + begin
    tr.grasps.append(int(near[0]))
    if let_go_at is None:
        tr.ends.append(contact)
        tr.end_reasons.append("placed")
    else:
        tr.ends.append(int(near[-1]))  # last frame the hand was at the block
        tr.end_reasons.append("released")
    return dest


def noisy(tr: Track, seed: int, hand_sigma: float = 0.01, obj_sigma: float = 0.0015,
          drop: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kinect-like noise (hand ~1 cm, colour-tracked block ~1.5 mm) and dropouts."""
    rng = np.random.default_rng(seed)
    stamps, hands, objects = tr.arrays()
    hands = hands + rng.normal(0, hand_sigma, hands.shape)
    objects = objects + rng.normal(0, obj_sigma, objects.shape)
    if drop:
        hands[rng.random(len(hands)) < drop] = np.nan
        objects[rng.random(len(objects)) < drop] = np.nan
    return stamps, hands, objects


def check(outs: list[SegmentOutput], tr: Track, tol: int = TOL) -> None:
    """Exactly one start and one end per demonstration, each near the truth."""
    kinds = [o.kind for o in outs]
    assert kinds == ["start", "end"] * len(tr.grasps), [(o.kind, o.index, o.reason) for o in outs]
    for k, (s, e) in enumerate(zip(outs[::2], outs[1::2], strict=True)):
        assert abs(s.index - tr.grasps[k]) <= tol, (k, s.index, tr.grasps[k])
        assert abs(e.index - tr.ends[k]) <= tol, (k, e.index, tr.ends[k], e.reason)
        assert e.reason == tr.end_reasons[k]
        assert s.reason == "grasp"
        assert e.start_stamp_ns == s.stamp_ns
        assert s.detected_index >= s.index and e.detected_index >= e.index


def three_demos() -> Track:
    tr = Track()
    for _ in range(3):
        demo(tr, A)
    return tr


# --------------------------------------------------------------------------- clean tracks


def test_clean_three_demos_exact() -> None:
    tr = three_demos()
    stamps, hands, objects = tr.arrays()
    outs = segment_series(stamps, hands, objects, B)
    check(outs, tr, tol=1)
    s = outs[0]
    assert s.stamp_ns == stamps[s.index]  # the stamp is the frame's own stamp
    assert outs[1].stamp_ns == stamps[outs[1].index]


def test_start_is_stamped_at_the_grasp_not_at_the_move() -> None:
    tr = Track()
    demo(tr, A)
    stamps, hands, objects = tr.arrays()
    start = segment_series(stamps, hands, objects, B)[0]
    moved = int(np.flatnonzero(np.linalg.norm(objects - A, axis=1) > 0.02)[0])
    assert start.index == tr.grasps[0]
    assert start.detected_index == moved  # known only once the block moved


def test_let_go_away_from_target_is_released() -> None:
    tr = Track()
    demo(tr, A, let_go_at=np.array([0.40, 0.0, 0.02]))  # put down 20+ cm from B
    stamps, hands, objects = tr.arrays()
    outs = segment_series(stamps, hands, objects, B)
    check(outs, tr)
    assert outs[1].reason == "released"


def test_quick_let_go_on_target_still_counts_as_placed() -> None:
    tr = Track()
    demo(tr, A, dwell=0)  # hand leaves the moment the block touches B
    stamps, hands, objects = tr.arrays()
    outs = segment_series(stamps, hands, objects, B)
    check(outs, tr)


def test_outputs_carry_the_thresholds_used() -> None:
    cfg = SegmenterConfig(grasp_distance_m=0.07, still_frames=8)
    tr = Track()
    demo(tr, A)
    outs = segment_series(*tr.arrays(), B, cfg)
    assert len(outs) == 2
    for o in outs:
        assert o.thresholds == cfg.thresholds()
        assert o.thresholds["grasp_distance_m"] == 0.07 and o.thresholds["still_frames"] == 8.0


def test_segment_event_fields_build_a_valid_message() -> None:
    tr = Track()
    demo(tr, A)
    start, end = segment_series(*tr.arrays(), B)
    msg = SegmentEvent(demo_id="d1", **to_segment_event_fields(end))  # type: ignore[arg-type]
    assert msg.event == "end" and msg.reason == "placed"
    assert msg.start_stamp_ns == start.stamp_ns and msg.end_stamp_ns == end.stamp_ns
    assert msg.thresholds["release_distance_m"] == 0.15
    first = SegmentEvent(demo_id="d1", **to_segment_event_fields(start))  # type: ignore[arg-type]
    assert first.end_stamp_ns == 0


# --------------------------------------------------------------------------- noise and dropouts


@pytest.mark.parametrize("seed", range(10))
def test_noise_gives_no_extra_events(seed: int) -> None:
    tr = three_demos()
    outs = segment_series(*noisy(tr, seed), B)
    check(outs, tr)


@pytest.mark.parametrize("seed", range(10))
def test_dropped_detections_give_no_extra_events(seed: int) -> None:
    tr = three_demos()
    stamps, hands, objects = noisy(tr, 100 + seed, drop=0.10)
    # and a burst exactly as long as tolerated, in the middle of the first carry
    # (its neighbours present, or random drops would lengthen it)
    mid = (tr.grasps[0] + tr.ends[0]) // 2
    k = SegmenterConfig().max_missing_frames
    _, clean_h, clean_o = noisy(tr, 100 + seed)
    for i in (mid - 1, mid + k):
        hands[i], objects[i] = clean_h[i], clean_o[i]
    objects[mid:mid + k] = np.nan
    outs = segment_series(stamps, hands, objects, B)
    check(outs, tr)


@settings(max_examples=25, deadline=None, database=None)
@given(seed=st.integers(0, 2**31 - 1), reach=st.integers(8, 25), carry=st.integers(25, 60),
       dwell=st.integers(0, 20), hand_sigma=st.floats(0.0, 0.012))
def test_property_one_start_one_end_per_demo(seed: int, reach: int, carry: int, dwell: int,
                                             hand_sigma: float) -> None:
    tr = Track()
    for _ in range(2):
        demo(tr, A, reach=reach, carry=carry, dwell=dwell)
    stamps, hands, objects = noisy(tr, seed, hand_sigma=hand_sigma, drop=0.05)
    # Dropouts anywhere except right at the true grasp/place frames: a moment
    # nobody observed cannot be found (test_start_after_missing_frames covers it).
    _, clean_h, clean_o = noisy(tr, seed, hand_sigma=hand_sigma)
    for f in tr.grasps + tr.ends:
        hands[f - 1:f + 2], objects[f - 1:f + 2] = clean_h[f - 1:f + 2], clean_o[f - 1:f + 2]
    check(segment_series(stamps, hands, objects, B), tr)


def test_start_after_missing_frames_is_the_first_seen_near_frame() -> None:
    tr = Track()
    demo(tr, A)
    stamps, hands, objects = tr.arrays()
    g = tr.grasps[0]
    hands[g:g + 4] = np.nan  # the arrival at the block was not seen
    start = segment_series(stamps, hands, objects, B)[0]
    assert start.index == g + 4


def _hidden_grasp(hidden: int, hand_leaves: bool = False, cfg: SegmenterConfig | None = None
                  ) -> tuple[Track, list[SegmentOutput]]:
    """One demonstration whose block goes unseen for ``hidden`` frames once the hand has been
    at it for the N-run (the hand closing on it hides it), optionally while the hand is seen
    far away instead."""
    tr = Track()
    demo(tr, A)
    stamps, hands, objects = tr.arrays()
    first = tr.grasps[0] + SegmenterConfig().grasp_frames
    objects[first:first + hidden] = np.nan
    if hand_leaves:
        hands[first + 2:first + hidden] = HOME
    assert np.linalg.norm(objects[first + hidden] - A) > SegmenterConfig().moved_distance_m, (
        "the block must be next seen lifted")
    return tr, segment_series(stamps, hands, objects, B, cfg)


def test_a_block_hidden_by_the_hand_at_it_keeps_the_grasp() -> None:
    tr, outs = _hidden_grasp(20)
    check(outs, tr)
    assert outs[0].index == tr.grasps[0]
    # Without the allowance the run is cleared and the start comes when the block is seen.
    tr, strict = _hidden_grasp(20, cfg=SegmenterConfig(max_hidden_frames=0))
    assert strict[0].kind == "start" and strict[0].index >= tr.grasps[0] + 25


@pytest.mark.parametrize("why", ["hidden longer than allowed", "the hand left"])
def test_a_block_hidden_too_long_or_with_the_hand_gone_clears_the_run(why: str) -> None:
    if why == "the hand left":
        tr, outs = _hidden_grasp(20, hand_leaves=True)
    else:
        tr, outs = _hidden_grasp(20, cfg=SegmenterConfig(max_hidden_frames=10))
    starts = [o for o in outs if o.kind == "start"]
    assert not starts or starts[0].index > tr.grasps[0] + TOL, why


def test_pausing_above_the_target_is_not_a_place() -> None:
    tr = Track()
    demo(tr, A, carry=60)  # slow carry: the block hovers above B before the press
    stamps, hands, objects = tr.arrays()
    check(segment_series(stamps, hands, objects, B), tr)
    # with no height limit the hover would end the demo early
    loose = SegmenterConfig(place_height_m=1.0)
    end = segment_series(stamps, hands, objects, B, loose)[1]
    assert end.index < tr.ends[0] - TOL


def test_a_skeleton_glitch_is_not_a_let_go() -> None:
    tr = Track()
    demo(tr, A)
    stamps, hands, objects = tr.arrays()
    mid = (tr.grasps[0] + tr.ends[0]) // 2
    hands[mid] += [0.0, 0.0, 0.5]  # one wild frame, 50 cm off
    hands[mid + 1] += [0.0, 0.0, 0.5]  # and another
    outs = segment_series(stamps, hands, objects, B)
    check(outs, tr)


@pytest.mark.parametrize("lost", ["hand", "object"])
def test_long_loss_of_tracking_aborts_and_the_next_demo_still_works(lost: str) -> None:
    tr = Track()
    demo(tr, A)
    demo(tr, A)
    stamps, hands, objects = tr.arrays()
    mid = (tr.grasps[0] + tr.ends[0]) // 2
    cfg = SegmenterConfig()
    if lost == "hand":
        hands[mid:mid + cfg.max_missing_frames + 1] = np.nan  # one frame longer than tolerated
    else:  # the hand is seen: the block is in it, hidden, for one frame longer than tolerated
        objects[mid:mid + cfg.max_hidden_frames + 1] = np.nan
    outs = segment_series(stamps, hands, objects, B)
    assert [o.kind for o in outs] == ["start", "abort", "start", "end"]
    abort = outs[1]
    assert abort.reason == "lost_tracking"
    assert abort.index == mid - 1  # the last frame with both detections
    assert abs(outs[2].index - tr.grasps[1]) <= TOL


def test_a_block_hidden_in_the_hand_during_the_carry_is_not_lost() -> None:
    tr = Track()
    demo(tr, A)
    stamps, hands, objects = tr.arrays()
    mid = (tr.grasps[0] + tr.ends[0]) // 2
    objects[mid - 10:mid + 10] = np.nan  # 20 frames, four times max_missing_frames
    check(segment_series(stamps, hands, objects, B), tr)
    strict = SegmenterConfig(max_hidden_frames=0)
    assert [o.kind for o in segment_series(stamps, hands, objects, B, strict)][:2] == [
        "start", "abort"]


def test_hand_hovering_without_moving_the_object_starts_nothing() -> None:
    n = 200
    hands = np.repeat((A + [0.0, 0.0, 0.04])[None], n, 0)
    objects = np.repeat(A[None], n, 0)
    outs = segment_series(np.arange(n) * DT_NS, hands, objects, B)
    assert outs == []


def test_object_moving_without_the_hand_starts_nothing() -> None:
    n = 120
    hands = np.repeat(HOME[None], n, 0)
    objects = np.vstack([np.repeat(A[None], 40, 0), _lerp(A, B, 40), np.repeat(B[None], 40, 0)])
    assert segment_series(np.arange(n) * DT_NS, hands, objects, B) == []


def test_hand_staying_on_the_placed_block_does_not_start_again() -> None:
    tr = Track()
    demo(tr, A, dwell=90)  # hand rests on the block for 3 s after placing
    stamps, hands, objects = tr.arrays()
    # and wiggles the block a little while resting there
    objects[tr.ends[0] + 40:tr.ends[0] + 60] += [0.03, 0.0, 0.0]
    outs = segment_series(stamps, hands, objects, B)
    assert [o.kind for o in outs] == ["start", "end"]


def test_consecutive_run_is_required() -> None:
    # The thesis' counter never resets: five scattered close frames would start a demo.
    cfg = SegmenterConfig()
    seg = Segmenter(cfg)
    outs = []
    for i in range(60):
        near = i % 3 == 0
        hand = A + ([0, 0, 0.03] if near else [0, 0, 0.3])
        obj = A + [0.0, 0.0, 0.0 if i < 30 else 0.05]
        outs += seg.update(i * DT_NS, hand, obj, B)
    assert outs == []


# --------------------------------------------------------------------------- streaming API


def test_streaming_equals_batch_and_none_means_missing() -> None:
    tr = three_demos()
    stamps, hands, objects = noisy(tr, 7, drop=0.08)
    seg = Segmenter()
    stream = []
    for t, h, o in zip(stamps, hands, objects, strict=True):
        hh = None if np.isnan(h).any() else h
        oo = None if np.isnan(o).any() else o
        stream += seg.update(int(t), hh, oo, B)
    assert stream == segment_series(stamps, hands, objects, B)


def test_target_is_remembered_when_missing() -> None:
    tr = Track()
    demo(tr, A)
    stamps, hands, objects = tr.arrays()
    targets = np.repeat(B[None], tr.n, 0)
    targets[tr.grasps[0]:] = np.nan  # B hidden by the arm for the whole carry
    check(segment_series(stamps, hands, objects, targets), tr)


def test_without_a_target_only_a_let_go_ends_the_demo() -> None:
    tr = Track()
    demo(tr, A)
    outs = segment_series(*tr.arrays(), None)
    assert [o.kind for o in outs] == ["start", "end"]
    assert outs[1].reason == "released"


def test_time_going_backwards_is_dropped() -> None:
    seg = Segmenter()
    seg.update(1000, HOME, A, B)
    assert seg.update(500, HOME, A, B) == []
    assert seg.frames_out_of_order == 1


def test_reset_forgets_a_demo_in_progress() -> None:
    tr = Track()
    demo(tr, A)
    stamps, hands, objects = tr.arrays()
    seg = Segmenter()
    cut = (tr.grasps[0] + tr.ends[0]) // 2
    outs = []
    for i in range(cut):
        outs += seg.update(int(stamps[i]), hands[i], objects[i], B)
    assert [o.kind for o in outs] == ["start"] and seg.recording
    seg.reset()
    assert not seg.recording and seg.phase == "idle"


def test_bad_shapes_are_rejected() -> None:
    seg = Segmenter()
    with pytest.raises(ValueError, match="hand_pos"):
        seg.update(0, [0.0, 0.0], A, B)
    with pytest.raises(ValueError, match="objects"):
        segment_series(np.arange(3), np.zeros((3, 3)), np.zeros((2, 3)), B)


@pytest.mark.parametrize("kwargs", [
    {"grasp_distance_m": 0.0},
    {"grasp_distance_m": float("nan")},
    {"grasp_frames": 0},
    {"still_frames": 2.5},
    {"max_missing_frames": -1},
    {"max_hidden_frames": -1},
    {"release_distance_m": 0.05},  # not larger than the grasp distance
])
def test_config_is_validated(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        SegmenterConfig(**kwargs)


# --------------------------------------------------------------------------- stamp pairing

MS = 1_000_000
CAM_POS = (0.12, 0.0, 1.05)
CAM_QUAT = (0.29883605, -0.64085647, 0.64085647, -0.29883605)  # the head camera's (w, x, y, z)
FAR = np.array([0.45, -0.30, 0.20])  # a red decoy where Baxter's arm would be


def see(p: StampPairer, stamp_ms: float, blocks: list[np.ndarray],
        targets: tuple[np.ndarray, ...] = (B,)) -> list[PairedFrame]:
    return p.add_detection(int(stamp_ms * MS), blocks, list(targets), CAM_POS, CAM_QUAT)


def frame(p: StampPairer, stamp_ms: float, hand: np.ndarray | None = HOME) -> list[PairedFrame]:
    return p.add_frame(int(stamp_ms * MS), hand, in_base=True)


def test_a_frame_waits_for_the_next_detection_and_gets_the_block_interpolated() -> None:
    p = StampPairer()
    assert see(p, 0, [A]) == []
    [f0] = frame(p, 0)  # a detection at its stamp is in: paired at once
    assert f0.stamp_ns == 0 and np.allclose(f0.obj, A) and np.allclose(f0.target, B)
    assert frame(p, 40) == [] and p.waiting == 1  # the detection after it is not in yet
    [f1] = see(p, 80, [A + [0.08, 0.0, 0.0]])
    assert f1.stamp_ns == 40 * MS and np.allclose(f1.obj, A + [0.04, 0.0, 0.0])
    assert np.allclose(f1.hand, HOME) and p.waiting == 0


def test_frames_whose_clock_goes_back_start_over_and_still_wait_for_their_detection() -> None:
    """A source whose stamps jump back (a restarted one, a teacher moving from the wall
    clock to the sim clock) must not have its new frames released unpaired because an old
    stamp is far ahead; detections, on their own clock, are kept."""
    p = StampPairer()
    see(p, 0, [A])
    assert frame(p, 10_000_000) == [] and p.waiting == 1  # a wall-clock stamp, far ahead
    assert frame(p, 40) == [] and p.waiting == 1  # back on the detections' clock: it waits
    [f] = see(p, 80, [A + [0.08, 0.0, 0.0]])
    assert f.stamp_ns == 40 * MS and np.allclose(f.obj, A + [0.04, 0.0, 0.0])


def test_without_a_later_detection_a_frame_goes_after_max_wait_with_the_nearest() -> None:
    p = StampPairer(PairingConfig(max_wait_s=0.1))
    see(p, 0, [A])
    out = [f for t in (30, 60, 90, 130) for f in frame(p, t)]
    assert [f.stamp_ns // MS for f in out] == [30]  # released once a frame 0.1 s newer came
    assert np.allclose(out[0].obj, A)


def test_a_detection_too_far_from_the_frame_gives_no_block_and_no_target() -> None:
    p = StampPairer(PairingConfig(max_object_age_s=0.2, max_wait_s=0.0))
    see(p, 0, [A])
    [f] = frame(p, 500)
    assert f.obj is None and f.target is None and np.allclose(f.hand, HOME)
    # A Kinect-frame hand needs a camera pose; none seen, none known.
    q = StampPairer(PairingConfig(max_wait_s=0.0))
    [g] = q.add_frame(0, np.array([0.1, 0.2, 1.5]), in_base=False)
    assert (g.hand, g.obj, g.target) == (None, None, None)


def test_a_kinect_hand_is_moved_to_the_base_frame_with_the_camera_pose() -> None:
    p = StampPairer()
    hand_k = np.array([0.1, -0.2, 1.6])
    see(p, 0, [A])
    [f] = p.add_frame(0, hand_k, in_base=False)
    assert np.allclose(f.hand, kinect_to_base(hand_k, CAM_POS, CAM_QUAT)[0])


def test_the_block_is_picked_near_the_last_pick_else_near_the_hand_else_the_first() -> None:
    p = StampPairer()
    assert np.allclose(p.pick_block([FAR, A], None), FAR)  # nothing known: the largest
    p.reset()
    assert frame(p, 0, A + GRIP) == []
    [f] = see(p, 0, [FAR, A])
    assert np.allclose(f.obj, A)  # the one at the hand, not the bigger decoy
    carried = A + [0.1, 0.0, 0.1]  # 14 cm from the last pick: within the gate
    assert frame(p, 1, FAR) == []  # a hand glitch onto the decoy
    [g] = see(p, 1, [FAR, carried])
    assert np.allclose(g.obj, carried) and np.allclose(g.hand, FAR)  # the gate wins


def test_the_target_is_measured_only_while_the_block_is_clear_of_it() -> None:
    p = StampPairer(PairingConfig(max_wait_s=0.0))
    see(p, 0, [A])
    shifted = B + [0.0, 0.0, 0.03]  # the block sitting on B hides its top
    see(p, 33, [ON_B], (shifted,))
    [f] = frame(p, 33)
    assert np.allclose(f.target, B)
    see(p, 66, [A], (shifted,))  # block taken off again: re-measured
    [g] = frame(p, 66)
    assert np.allclose(g.target, shifted)


def test_a_reordered_detection_is_dropped_and_reset_forgets() -> None:
    p = StampPairer()
    see(p, 100, [A])
    see(p, 50, [FAR])  # older than the one before: a reordered message
    [f] = frame(p, 100)
    assert np.allclose(f.obj, A)
    frame(p, 133)
    p.reset()
    assert p.waiting == 0 and frame(p, 0) == []  # nothing seen any more: it waits


@pytest.mark.parametrize("kwargs", [
    {"max_wait_s": -0.1}, {"max_object_age_s": float("nan")}, {"track_gate_m": 0.0},
    {"target_clear_m": -1.0},
])
def test_pairing_config_is_validated(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        PairingConfig(**kwargs)


def _teacher_session(cfg: PairingConfig) -> tuple[list[SegmentOutput], list, float]:
    """Exact skeletons at 30 Hz and detections at 15 Hz that arrive one frame late (plus a
    decoy), paired and segmented as the sequencer does; (outputs, truth, frame period)."""
    from sim_bridge.robot_inverse_teacher import (
        HEAD_CAMERA_ORIENTATION,
        HEAD_CAMERA_POSITION,
        TEACHER_TARGET,
        Teacher,
        TeacherConfig,
    )

    teacher = Teacher(config=TeacherConfig(noise=False, seed=2), demos=2)
    pairer = StampPairer(cfg)
    seg = Segmenter(SegmenterConfig(grasp_distance_m=0.10))
    outs: list[SegmentOutput] = []
    late = None
    for i, f in enumerate(teacher.frames()):
        stamp = int(round(f.t * 1e9))
        paired = pairer.add_frame(stamp, f.positions[JOINT_INDEX["HandRight"]], in_base=False)
        if late is not None:
            paired += pairer.add_detection(*late, [TEACHER_TARGET], HEAD_CAMERA_POSITION,
                                           HEAD_CAMERA_ORIENTATION)
            late = None
        if i % 2 == 0:
            late = (stamp, [FAR, np.asarray(f.block_base)])
        for pf in paired:
            outs += seg.update(pf.stamp_ns, pf.hand, pf.obj, pf.target)
    return outs, teacher.truth, 1.0 / 30.0


def test_stamp_pairing_cuts_the_teachers_demos_within_a_frame_or_two() -> None:
    outs, truth, dt = _teacher_session(PairingConfig())
    assert [o.kind for o in outs] == ["start", "end"] * 2, [(o.kind, o.reason) for o in outs]
    for k, tr in enumerate(truth):
        start, end = outs[2 * k], outs[2 * k + 1]
        assert abs(start.stamp_ns * 1e-9 - tr.contact) <= 1.01 * dt
        assert abs(end.stamp_ns * 1e-9 - tr.placed) <= 2.0 * dt, (end.stamp_ns * 1e-9, tr.placed)
        assert end.reason == "placed"
