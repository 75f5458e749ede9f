"""Skeleton-joint mapping: Kinect v2 joints to Baxter S0, S1, E0, E1 (thesis §4.3, eq. 4.1-4.10).

With head h_e (Kinect ``Head``), torso t (``SpineMid``), this arm's shoulder s, the other
shoulder s', elbow e and hand h_a (``HandRight``/``HandLeft``), and V_ab = b - a:

    n1 = V_se x V_het                    (4.1)   theta0 = angle(n1, V_ss')      (4.2)
    S0 = w_s0 (pi/4 - theta0)            (4.3)   theta1 = angle(V_het, V_se)    (4.4)
    S1 = w_s1 (pi/2 - theta1)            (4.5)   n2 = V_se x V_eha              (4.6)
    theta2 = angle(n1, n2)               (4.7)   E0 = w_e0 theta2               (4.8)
    theta3 = angle(V_se, V_eha)          (4.9)   E1 = w_e1 theta3               (4.10)

Sign conventions (checked against Baxter's forward kinematics in the unit tests): the Kinect
camera frame is right-handed, so the equations apply to its coordinates directly. For the
right arm, S0 = +pi/4 points the arm straight ahead and -pi/4 straight out to the side, S1 > 0
lowers the arm, E1 > 0 bends the elbow, E0 = 0 keeps the forearm in the plane of upper arm and
body axis on the side away from the head. The left arm uses the thesis' listing B.4:
S0 = w_s0 (3pi/4 - theta0) and E0 = -w_e0 theta2. That is exactly the right-arm formula applied
to the mirror image of the body followed by S0 -> -S0, E0 -> -E0, which is how Baxter's
joint space mirrors between its arms (q_left = (-s0, s1, -e0, e1, -w0, w1, -w2)); the code
computes it that way. Mirror mode (the teacher faces the robot as a mirror) drives the
robot's left arm from the teacher's right arm and vice versa, with the same mirroring. Unlike
listing B.4, each scale factor is applied once.

The thesis angles are unsigned (arccos in [0, pi]), which folds S0 for a reach across the
body and E0 for a forearm swung outwards; ``signed_s0`` / ``signed_e0`` give them a sign
(see :class:`MapperConfig`).

Pure: arrays in, arrays out; no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from protocol.baxter import ARMS, LOWER, UPPER, arm_joint_names, clamp_to_limits
from protocol.kinect import INFERRED, JOINT_INDEX, N_JOINTS, TRACKED

HEAD = JOINT_INDEX["Head"]
TORSO = JOINT_INDEX["SpineMid"]
# Human arm joints (shoulder, elbow, hand) by the side of the teacher's body.
HUMAN_ARM: dict[str, tuple[int, int, int]] = {
    "right": (JOINT_INDEX["ShoulderRight"], JOINT_INDEX["ElbowRight"], JOINT_INDEX["HandRight"]),
    "left": (JOINT_INDEX["ShoulderLeft"], JOINT_INDEX["ElbowLeft"], JOINT_INDEX["HandLeft"]),
}
MAPPED_JOINTS = ("s0", "s1", "e0", "e1")

# W1 (with W0 = W2 = 0) chosen so that the gripper points down, as well as one fixed angle
# can, for typical teaching poses: the hand 0.2-0.45 m in front of and 0.3-0.5 m below the
# shoulder, over a table, with the elbow hanging down and out. Those map to S1 at its 1.047
# limit, E1 about 1.2 and E0 about 1.9, and Baxter's forward kinematics then puts the gripper
# axis a median 27 deg off vertical at W1 = -1.35 (29 deg at -pi/2, 72 deg at 0). See
# docs/smoothing.md, "Mapping".
DEFAULT_W1 = -1.35


class Reason(IntEnum):
    """Why an arm could not be mapped in a frame (0: it could)."""

    OK = 0
    MISSING_JOINT = 1
    SHORT_SEGMENT = 2
    UPPER_ARM_ALONG_BODY = 3
    ARM_STRAIGHT = 4
    OUT_OF_RANGE = 5


REASON_TEXT: dict[Reason, str] = {
    Reason.OK: "",
    Reason.MISSING_JOINT: "a needed joint is missing (not tracked or not finite)",
    Reason.SHORT_SEGMENT: "a body segment is too short to give a direction",
    Reason.UPPER_ARM_ALONG_BODY: "upper arm parallel to the body axis (arm straight down or "
                                 "up): n1 = V_se x V_het is undefined, so S0 and E0 are",
    Reason.ARM_STRAIGHT: "elbow straight: n2 = V_se x V_eha is undefined, so E0 is",
    Reason.OUT_OF_RANGE: "joint coordinates implausibly large (over 1 km from the sensor)",
}
_MAX_COORD = 1e3  # m; beyond this the cross products could overflow


def _finite(x: float) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


@dataclass(frozen=True)
class MapperConfig:
    """Mapping parameters; every field is checked in ``__post_init__``."""

    # Scale factors of eq. 4.3, 4.5, 4.8, 4.10 ("set around 1" in the thesis); must be > 0
    # because a negative one would reverse the joint.
    w_s0: float = 1.0
    w_s1: float = 1.0
    w_e0: float = 1.0
    w_e1: float = 1.0
    # Fixed wrist joints (W0, W1, W2) of the robot's right arm, rad; the left arm gets the
    # mirror image (-W0, W1, -W2) so both grippers do the same. W1 keeps the gripper
    # perpendicular to the table (see DEFAULT_W1). Must lie inside Baxter's limits.
    wrist: tuple[float, float, float] = (0.0, DEFAULT_W1, 0.0)
    # Teacher's right arm drives the robot's left arm (and left drives right), as in a mirror.
    mirror: bool = False
    # Clamp the results to Baxter's joint limits (the unclamped values are kept as ``raw``).
    clamp: bool = True
    # Accept joints the Kinect reports as inferred (state 1); tracked (2) is always accepted.
    accept_inferred: bool = True
    # Segments shorter than this (m) give no reliable direction (real ones are 0.2-0.5 m).
    min_segment: float = 0.03
    # Two segments closer than this to parallel (deg) make a cross product undefined.
    min_angle_deg: float = 2.0
    # Give theta0 a sign (left/right of straight ahead) so that a reach across the body is not
    # folded back onto the outer side. Off by default: the thesis uses the unsigned angle.
    signed_s0: bool = False
    # Give theta2 a sign (forearm swung inwards vs outwards). Off by default: the thesis uses
    # the unsigned angle, and a signed E0 jumps between +pi and -pi when the forearm points
    # up in front, a common teaching pose.
    signed_e0: bool = False

    def __post_init__(self) -> None:
        for name in ("w_s0", "w_s1", "w_e0", "w_e1"):
            v = getattr(self, name)
            if not _finite(v) or not 0.0 < v <= 10.0:
                raise ValueError(f"{name} must be a finite scale in (0, 10], got {v!r}")
        if len(self.wrist) != 3 or not all(_finite(v) for v in self.wrist):
            raise ValueError(f"wrist must be three finite angles (W0, W1, W2), got {self.wrist!r}")
        for v, lo, hi, name in zip(self.wrist, LOWER[4:], UPPER[4:], ("w0", "w1", "w2"),
                                   strict=True):
            if not lo <= v <= hi:
                raise ValueError(f"wrist {name} = {v} outside Baxter's limits [{lo}, {hi}]")
        if not _finite(self.min_segment) or not 0.0 < self.min_segment < 0.2:
            raise ValueError(f"min_segment must be in (0, 0.2) m, got {self.min_segment!r}")
        if not _finite(self.min_angle_deg) or not 0.0 < self.min_angle_deg < 45.0:
            raise ValueError(f"min_angle_deg must be in (0, 45), got {self.min_angle_deg!r}")
        for name in ("mirror", "clamp", "accept_inferred", "signed_s0", "signed_e0"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class BatchMapResult:
    """Mapped angles for T frames and both robot arms (index 0: right, 1: left).

    ``angles`` (T, 2, 7) are clamped when the config says so, ``raw`` (T, 2, 7) never are;
    both hold NaN exactly where ``ok`` (T, 2) is False: an explicit "no value" that the
    safety layer rejects, where a 0 would pass as a valid command. ``reason`` (T, 2) holds
    :class:`Reason` codes, ``detail`` (T, 2) the measured quantity behind a geometric
    failure (segment length in m or angle in deg; NaN otherwise).
    """

    angles: np.ndarray
    raw: np.ndarray
    ok: np.ndarray
    reason: np.ndarray
    detail: np.ndarray
    arms: tuple[str, ...] = ARMS


# --- the equations, once, over either backend ------------------------------------------------
#
# A vector is three components (x, y, z), and a component is either a float (one frame, used by
# map_frame: plain Python maths, ~20x faster than numpy on (1, 3) arrays) or a (T,) array (T
# frames, used by map_batch). The vector algebra below is plain arithmetic, which both kinds of
# component support; the few operations that differ (square root, atan2, choosing the first
# failing check, ...) come from a backend, _FloatOps or _ArrayOps. So eq. 4.1-4.10 and the
# degeneracy checks exist once, in _right_formula; tests/unit/test_skeleton_map.py still checks
# that the two backends agree (random, constructed and degenerate poses), since math and numpy
# may round differently in the last digit and choose the reason in different ways.

Vec = tuple  # (x, y, z); components are all floats or all (T,) arrays


def _sub(a: Vec, b: Vec) -> Vec:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a: Vec, b: Vec):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


class _FloatOps:
    """Backend for one frame: components are Python floats."""

    sqrt = staticmethod(math.sqrt)
    atan2 = staticmethod(math.atan2)
    asin = staticmethod(math.asin)

    @staticmethod
    def div(a: float, b: float) -> float:
        # numpy gives inf or NaN for x / 0; either way the frame has already failed the
        # segment-length check, so any non-number will do.
        return a / b if b else math.nan

    @staticmethod
    def clip01(x: float) -> float:
        return min(max(x, 0.0), 1.0)  # NaN stays NaN

    @staticmethod
    def where(cond: bool, a: float, b: float) -> float:
        return a if cond else b

    @staticmethod
    def shortest(*lengths: float) -> float:
        return min(lengths)

    @staticmethod
    def bad_points(pts: list[Vec]) -> tuple[bool, bool]:
        coords = [c for pt in pts for c in pt]
        if not all(map(math.isfinite, coords)):
            return True, False
        return False, max(map(abs, coords)) > _MAX_COORD

    @staticmethod
    def not_finite(values: Vec) -> bool:
        return not all(map(math.isfinite, values))

    @staticmethod
    def first(checks: tuple[tuple[bool, int, float], ...]) -> tuple[int, float]:
        for failed, code, detail in checks:
            if failed:
                return code, detail
        return Reason.OK, math.nan


class _ArrayOps:
    """Backend for T frames: components are (T,) arrays (call inside np.errstate)."""

    sqrt = staticmethod(np.sqrt)
    atan2 = staticmethod(np.arctan2)
    asin = staticmethod(np.arcsin)

    @staticmethod
    def div(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return a / b

    @staticmethod
    def clip01(x: np.ndarray) -> np.ndarray:
        return np.clip(x, 0.0, 1.0)

    @staticmethod
    def where(cond: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.where(cond, a, b)

    @staticmethod
    def shortest(*lengths: np.ndarray) -> np.ndarray:
        return np.min(lengths, axis=0)

    @staticmethod
    def bad_points(pts: list[Vec]) -> tuple[np.ndarray, np.ndarray]:
        coords = np.array(pts)  # (6, 3, T)
        missing = ~np.isfinite(coords).all(axis=(0, 1))
        return missing, np.abs(coords).max(axis=(0, 1)) > _MAX_COORD

    @staticmethod
    def not_finite(values: Vec) -> np.ndarray:
        return ~np.isfinite(np.array(values)).all(axis=0)

    @staticmethod
    def first(checks: tuple[tuple[np.ndarray, int, np.ndarray | float], ...]
              ) -> tuple[np.ndarray, np.ndarray]:
        failed = [c for c, _, _ in checks]
        reason = np.select(failed, [code for _, code, _ in checks], Reason.OK).astype(np.int8)
        detail = np.select(failed, [d for _, _, d in checks], math.nan).astype(np.float64)
        return reason, detail


Ops = type[_FloatOps] | type[_ArrayOps]


def _angle(ops: Ops, u: Vec, v: Vec):
    """Angle between u and v in [0, pi]; atan2 stays accurate near 0 and pi where arccos of the
    normalised dot product loses digits."""
    c = _cross(u, v)
    return ops.atan2(ops.sqrt(_dot(c, c)), _dot(u, v))


def _right_formula(ops: Ops, pts: list[Vec], cfg: MapperConfig) -> tuple[Vec, object, object]:
    """Eq. 4.1-4.10 for a right arm on the points (head, torso, shoulder, other shoulder, elbow,
    hand): (S0, S1, E0, E1), the :class:`Reason` code and its detail, per frame."""
    head, torso, s, s_other, e, h = pts
    v_het = _sub(torso, head)
    v_se = _sub(e, s)
    v_eha = _sub(h, e)
    v_ss = _sub(s_other, s)
    n1 = _cross(v_se, v_het)  # 4.1
    n2 = _cross(v_se, v_eha)  # 4.6
    theta0 = _angle(ops, n1, v_ss)  # 4.2
    theta1 = _angle(ops, v_het, v_se)  # 4.4
    theta2 = _angle(ops, n1, n2)  # 4.7
    theta3 = _angle(ops, v_se, v_eha)  # 4.9
    if cfg.signed_s0:
        # Positive when the arm is on the outer side of straight ahead (about "up" = -V_het,
        # so negative when (n1 x V_ss) . V_het > 0).
        theta0 = ops.where(_dot(_cross(n1, v_ss), v_het) > 0.0, -theta0, theta0)
    if cfg.signed_e0:
        # Positive when the forearm swings towards the body's midline (Baxter's +E0 for the
        # right arm).
        theta2 = ops.where(_dot(_cross(n1, n2), v_se) < 0.0, -theta2, theta2)
    q4 = (cfg.w_s0 * (math.pi / 4 - theta0), cfg.w_s1 * (math.pi / 2 - theta1),  # 4.3, 4.5
          cfg.w_e0 * theta2, cfg.w_e1 * theta3)  # 4.8, 4.10

    # Missing joints are NaN and degenerate ones divide by ~0: every such frame fails one of
    # these checks, so whatever those values came out as is never used.
    l_het, l_se, l_eha, l_ss = (ops.sqrt(_dot(v, v)) for v in (v_het, v_se, v_eha, v_ss))
    shortest = ops.shortest(l_het, l_se, l_eha, l_ss)
    sin1 = ops.div(ops.sqrt(_dot(n1, n1)), l_se * l_het)
    sin2 = ops.div(ops.sqrt(_dot(n2, n2)), l_se * l_eha)
    sin_min = math.sin(math.radians(cfg.min_angle_deg))
    missing, huge = ops.bad_points(pts)
    reason, detail = ops.first((  # in order of severity: the first failing check names it
        (missing, Reason.MISSING_JOINT, math.nan),
        (huge, Reason.OUT_OF_RANGE, math.nan),
        (shortest < cfg.min_segment, Reason.SHORT_SEGMENT, shortest),
        (sin1 < sin_min, Reason.UPPER_ARM_ALONG_BODY, _DEG * ops.asin(ops.clip01(sin1))),
        (sin2 < sin_min, Reason.ARM_STRAIGHT, _DEG * ops.asin(ops.clip01(sin2))),
        # Belt and braces: whatever slipped through the checks must not become a NaN command.
        (ops.not_finite(q4), Reason.OUT_OF_RANGE, math.nan),
    ))
    return q4, reason, detail


_DEG = 180.0 / math.pi
_OTHER = {"right": "left", "left": "right"}


def _teacher_side(robot: str, mirror: bool) -> str:
    """The teacher's arm that drives the robot's ``robot`` arm."""
    return _OTHER[robot] if mirror else robot


def _map_arm(ops: Ops, joints: Sequence[Vec], robot: str, cfg: MapperConfig
             ) -> tuple[Vec, object, object]:
    """Robot arm ``robot``'s 7 joints (W0-W2 fixed), reason code and detail; ``joints[j]`` is
    joint j's (x, y, z)."""
    human = _teacher_side(robot, cfg.mirror)
    s_i, e_i, h_i = HUMAN_ARM[human]
    pts = [joints[j] for j in (HEAD, TORSO, s_i, HUMAN_ARM[_OTHER[human]][0], e_i, h_i)]
    if human == "left":
        # The left arm is the right-arm formula on the mirror image of the body (any
        # reflection would do; angles are rotation-invariant).
        pts = [(-x, y, z) for x, y, z in pts]
    (s0, s1, e0, e1), reason, detail = _right_formula(ops, pts, cfg)
    w0, w1, w2 = cfg.wrist
    # The robot's left arm gets Baxter's right <-> left joint mirror.
    q = (s0, s1, e0, e1, w0, w1, w2) if robot == "right" else (-s0, s1, -e0, e1, -w0, w1, -w2)
    return q, reason, detail


def _accepted_states(cfg: MapperConfig) -> tuple[int, ...]:
    return (TRACKED, INFERRED) if cfg.accept_inferred else (TRACKED,)


def map_batch(positions: np.ndarray, states: np.ndarray | None = None,
              config: MapperConfig | None = None) -> BatchMapResult:
    """Map T skeleton frames (T, 25, 3) (tracking states (T, 25) or None) to both robot arms."""
    cfg = config or MapperConfig()
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (N_JOINTS, 3):
        raise ValueError(f"positions must have shape (T, {N_JOINTS}, 3), got {p.shape}")
    t = p.shape[0]
    if states is not None:
        st = np.asarray(states)
        if st.shape != (t, N_JOINTS):
            raise ValueError(f"states must have shape ({t}, {N_JOINTS}), got {st.shape}")
        accepted = np.isin(st, _accepted_states(cfg))
        # Unaccepted joints become NaN so the finiteness check reports them as missing.
        p = np.where(accepted[:, :, None], p, np.nan)

    joints = p.transpose(1, 2, 0)  # joints[j] = (x, y, z) of joint j, each (T,)
    raw = np.full((t, 2, 7), np.nan)
    reason = np.zeros((t, 2), dtype=np.int8)
    detail = np.full((t, 2), np.nan)
    for k, robot in enumerate(ARMS):
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            q, reason[:, k], detail[:, k] = _map_arm(_ArrayOps, joints, robot, cfg)
        q = np.stack(np.broadcast_arrays(*q), axis=-1)
        raw[:, k] = np.where((reason[:, k] == Reason.OK)[:, None], q, np.nan)
    ok = reason == Reason.OK
    angles = clamp_to_limits(raw) if cfg.clamp else raw.copy()
    return BatchMapResult(angles, raw, ok, reason, detail)


@dataclass(frozen=True)
class ArmResult:
    """One robot arm in one frame: 7 angles (clamped per config) and the raw ones, or a reason."""

    arm: str
    ok: bool
    reason: str = ""
    angles: np.ndarray | None = None
    raw: np.ndarray | None = None

    def as_dict(self) -> dict[str, float]:
        """``{"right_s0": ..., ..., "right_w2": ...}``; empty when not ok."""
        if self.angles is None:
            return {}
        return dict(zip(arm_joint_names(self.arm), map(float, self.angles), strict=True))


@dataclass(frozen=True)
class MapResult:
    """The requested robot arms for one frame (an arm not requested is None and absent from
    ``arms``); ``ok`` only when every requested arm mapped, ``reason`` says why not."""

    ok: bool
    reason: str
    right: ArmResult | None
    left: ArmResult | None
    arms: dict[str, ArmResult] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "arms", {a: r for a, r in (("right", self.right),
                                                            ("left", self.left)) if r is not None})


def describe(code: int, detail: float, cfg: MapperConfig) -> str:
    """Human-readable reason for a failure code and its measured quantity."""
    r = Reason(int(code))
    text = REASON_TEXT[r]
    if r == Reason.SHORT_SEGMENT:
        text += f" ({detail * 100:.1f} cm < {cfg.min_segment * 100:.1f} cm)"
    elif r in (Reason.UPPER_ARM_ALONG_BODY, Reason.ARM_STRAIGHT):
        text += f" undefined ({detail:.2f} deg from parallel < {cfg.min_angle_deg} deg)"
    return text


_NO_JOINT = [math.nan] * 3


def map_frame_arms(positions: np.ndarray, states: np.ndarray | None = None,
                   config: MapperConfig | None = None, arms: Sequence[str] = ARMS
                   ) -> Iterator[ArmResult]:
    """One skeleton frame (25, 3) (states (25,) or None) mapped to the robot ``arms`` (default
    both), one :class:`ArmResult` at a time in Baxter's arm order: the frame is checked and
    prepared once, and each arm is mapped only when asked for, so a caller can publish the
    first arm before the second is computed. Never NaN angles: an arm that cannot be mapped
    has ``ok=False``, ``angles=None`` and a reason. Same results as :func:`map_batch` on the
    one frame, computed with plain float maths (the vectorised path costs ~0.5 ms per frame
    in numpy overhead)."""
    cfg = config or MapperConfig()
    p = np.asarray(positions, dtype=np.float64)
    if p.shape != (N_JOINTS, 3):
        raise ValueError(f"positions must have shape ({N_JOINTS}, 3), got {p.shape}")
    if not arms or any(a not in ARMS for a in arms):
        raise ValueError(f"arms must be names from {ARMS}, got {arms!r}")
    joints = p.tolist()
    if states is not None:
        st = np.asarray(states)
        if st.size != N_JOINTS:
            raise ValueError(f"states must have shape ({N_JOINTS},), got {st.shape}")
        good = _accepted_states(cfg)
        joints = [xyz if s in good else _NO_JOINT
                  for xyz, s in zip(joints, st.reshape(N_JOINTS).tolist(), strict=True)]
    return _arm_results(joints, cfg, [arm for arm in ARMS if arm in arms])


def _arm_results(joints: list, cfg: MapperConfig, arms: list[str]) -> Iterator[ArmResult]:
    # A generator of its own, so that map_frame_arms checks its input when called, not when
    # first iterated.
    for arm in arms:
        q, code, detail = _map_arm(_FloatOps, joints, arm, cfg)
        if code == Reason.OK:
            raw = np.array(q)
            yield ArmResult(arm, True, "", clamp_to_limits(raw) if cfg.clamp else raw.copy(), raw)
        else:
            why = describe(code, detail, cfg)
            yield ArmResult(arm, False, f"robot {arm} arm (teacher's "
                                        f"{_teacher_side(arm, cfg.mirror)}): {why}")


def map_frame(positions: np.ndarray, states: np.ndarray | None = None,
              config: MapperConfig | None = None, arms: Sequence[str] = ARMS) -> MapResult:
    """Map one skeleton frame (25, 3) (states (25,) or None) to the robot ``arms`` (default
    both): :func:`map_frame_arms`, all arms at once."""
    out = {a.arm: a for a in map_frame_arms(positions, states, config, arms)}
    reasons = "; ".join(a.reason for a in out.values() if not a.ok)
    return MapResult(all(a.ok for a in out.values()), reasons, out.get("right"), out.get("left"))
