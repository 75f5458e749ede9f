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


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle between vectors along the last axis, in [0, pi]; atan2 stays accurate near 0 and
    pi where arccos of the normalised dot product loses digits."""
    return np.arctan2(_norm(np.cross(u, v)), np.einsum("...i,...i->...", u, v))


def _right_formula(head: np.ndarray, torso: np.ndarray, s: np.ndarray, s_other: np.ndarray,
                   e: np.ndarray, h: np.ndarray, cfg: MapperConfig
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 4.1-4.10 for a right arm on (T, 3) points: angles (T, 4), reason (T,), detail (T,)."""
    # Missing joints are NaN and degenerate ones divide by ~0: every such frame is flagged
    # below, so the floating-point warnings carry no information.
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        v_het = torso - head
        v_se = e - s
        v_eha = h - e
        v_ss = s_other - s
        n1 = np.cross(v_se, v_het)
        n2 = np.cross(v_se, v_eha)
        t = head.shape[0]
        reason = np.zeros(t, dtype=np.int8)
        detail = np.full(t, np.nan)
        lengths = np.stack([_norm(v_het), _norm(v_se), _norm(v_eha), _norm(v_ss)], axis=-1)
        shortest = lengths.min(axis=-1)
        sin_min = math.sin(math.radians(cfg.min_angle_deg))
        sin1 = _norm(n1) / (lengths[:, 1] * lengths[:, 0])
        sin2 = _norm(n2) / (lengths[:, 1] * lengths[:, 2])
        # Checked in order of severity; the first failing check names the reason.
        pts = np.concatenate([head, torso, s, s_other, e, h], axis=-1)
        missing = ~np.isfinite(pts).all(axis=-1)
        huge = ~missing & (np.abs(pts).max(axis=-1) > _MAX_COORD)
        missing_or_huge = missing | huge
        short = ~missing_or_huge & (shortest < cfg.min_segment)
        along = ~missing_or_huge & ~short & (sin1 < sin_min)
        straight = ~missing_or_huge & ~short & ~along & (sin2 < sin_min)
        reason[straight] = Reason.ARM_STRAIGHT
        detail[straight] = np.degrees(np.arcsin(np.clip(sin2[straight], 0.0, 1.0)))
        reason[along] = Reason.UPPER_ARM_ALONG_BODY
        detail[along] = np.degrees(np.arcsin(np.clip(sin1[along], 0.0, 1.0)))
        reason[short] = Reason.SHORT_SEGMENT
        detail[short] = shortest[short]
        reason[huge] = Reason.OUT_OF_RANGE
        reason[missing] = Reason.MISSING_JOINT

        theta0 = _angle(n1, v_ss)
        theta1 = _angle(v_het, v_se)
        theta2 = _angle(n1, n2)
        theta3 = _angle(v_se, v_eha)
        if cfg.signed_s0:
            # Positive when the arm is on the outer side of straight ahead (about "up" = -V_het).
            sign = np.einsum("ti,ti->t", np.cross(n1, v_ss), -v_het)
            theta0 = np.where(sign < 0.0, -theta0, theta0)
        if cfg.signed_e0:
            # Positive when the forearm swings towards the body's midline (Baxter's +E0 for the
            # right arm).
            sign = np.einsum("ti,ti->t", np.cross(n1, n2), v_se)
            theta2 = np.where(sign < 0.0, -theta2, theta2)
        out = np.stack([cfg.w_s0 * (math.pi / 4 - theta0), cfg.w_s1 * (math.pi / 2 - theta1),
                        cfg.w_e0 * theta2, cfg.w_e1 * theta3], axis=-1)
    # Belt and braces: whatever slipped through the checks must not become a NaN command.
    leak = (reason == Reason.OK) & ~np.isfinite(out).all(axis=-1)
    reason[leak] = Reason.OUT_OF_RANGE
    return out, reason, detail


_MIRROR_X = np.array([-1.0, 1.0, 1.0])  # any reflection would do; angles are rotation-invariant
_MIRROR_Q = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])  # Baxter right <-> left joints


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
        accepted = (st == TRACKED) | ((st == INFERRED) if cfg.accept_inferred else False)
        # Unaccepted joints become NaN so the finiteness check reports them as missing.
        p = np.where(accepted[:, :, None], p, np.nan)

    wrist_right = np.asarray(cfg.wrist, dtype=np.float64)
    raw = np.full((t, 2, 7), np.nan)
    ok = np.zeros((t, 2), dtype=bool)
    reason = np.zeros((t, 2), dtype=np.int8)
    detail = np.full((t, 2), np.nan)
    for side in ("right", "left"):
        s_i, e_i, h_i = HUMAN_ARM[side]
        other = HUMAN_ARM["left" if side == "right" else "right"][0]
        pts = p if side == "right" else p * _MIRROR_X  # left arm: mirror the body first
        q4, why, det = _right_formula(pts[:, HEAD], pts[:, TORSO], pts[:, s_i], pts[:, other],
                                      pts[:, e_i], pts[:, h_i], cfg)
        q = np.concatenate([q4, np.broadcast_to(wrist_right, (t, 3))], axis=-1)
        # Same-side robot arm unless mirroring; the robot's left arm gets the joint mirror.
        robot = side if not cfg.mirror else ("left" if side == "right" else "right")
        if robot == "left":
            q = q * _MIRROR_Q
        k = ARMS.index(robot)
        good = why == Reason.OK
        raw[:, k] = np.where(good[:, None], q, np.nan)
        ok[:, k] = good
        reason[:, k] = why
        detail[:, k] = det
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
    """Both robot arms for one frame; ``ok`` only when both mapped, ``reason`` says why not."""

    ok: bool
    reason: str
    right: ArmResult
    left: ArmResult
    arms: dict[str, ArmResult] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "arms", {"right": self.right, "left": self.left})


def describe(code: int, detail: float, cfg: MapperConfig) -> str:
    """Human-readable reason for a failure code and its measured quantity."""
    r = Reason(int(code))
    text = REASON_TEXT[r]
    if r == Reason.SHORT_SEGMENT:
        text += f" ({detail * 100:.1f} cm < {cfg.min_segment * 100:.1f} cm)"
    elif r in (Reason.UPPER_ARM_ALONG_BODY, Reason.ARM_STRAIGHT):
        text += f" undefined ({detail:.2f} deg from parallel < {cfg.min_angle_deg} deg)"
    return text


def map_frame(positions: np.ndarray, states: np.ndarray | None = None,
              config: MapperConfig | None = None) -> MapResult:
    """Map one skeleton frame (25, 3) (states (25,) or None). Never returns NaN angles: an arm
    that cannot be mapped has ``ok=False``, ``angles=None`` and a reason."""
    cfg = config or MapperConfig()
    p = np.asarray(positions, dtype=np.float64)
    if p.shape != (N_JOINTS, 3):
        raise ValueError(f"positions must have shape ({N_JOINTS}, 3), got {p.shape}")
    st = None if states is None else np.asarray(states).reshape(1, N_JOINTS)
    res = map_batch(p[None], st, cfg)
    arms = []
    for k, arm in enumerate(ARMS):
        if res.ok[0, k]:
            arms.append(ArmResult(arm, True, "", res.angles[0, k].copy(), res.raw[0, k].copy()))
        else:
            human = arm if not cfg.mirror else ("left" if arm == "right" else "right")
            why = describe(res.reason[0, k], res.detail[0, k], cfg)
            arms.append(ArmResult(arm, False, f"robot {arm} arm (teacher's {human}): {why}"))
    right, left = arms
    reasons = "; ".join(a.reason for a in arms if not a.ok)
    return MapResult(right.ok and left.ok, reasons, right, left)
