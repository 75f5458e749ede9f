"""The synthetic teacher: a person who demonstrates "carry block A onto block B" through the
skeleton-joint mapping, seen by a Kinect (pure: no Zenoh, no asyncio, no MuJoCo).

What it does, per demonstration:

1. **Plans the robot's hand path** in the base frame: rest -> above A -> down to A, "grasp"
   (the hand stays at A), carry along an arc to above B, set down, release, withdraw to rest.
   Seeded variability between demonstrations: speed, arc height, a lateral bow of the arc,
   hover height, small offsets of the grasp and place points, hold durations.
2. **Solves Baxter's S0, S1, E0, E1** along it (damped Gauss-Newton on the
   :mod:`services.executor.ik` chain and Jacobian) with W0, W1, W2 fixed at the mapper's
   values, because those are what the robot will get; the gripper is kept as close to
   pointing down as that fixed wrist allows (a small secondary cost).
3. **Inverts the mapping** (:mod:`services.mapper.skeleton_map`, thesis eq. 4.1-4.10)
   analytically: with d the body axis (Head -> SpineMid) and L the shoulder line, the upper arm
   u makes the angle pi/2 - S1 with d, at azimuth pi/4 - S0 from straight ahead towards the
   arm's own side (so that n1 = u x d makes that angle with L); the forearm makes the angle E1
   with u at the roll E0 - pi/2 about u measured from n1 (so that angle(n1, u x forearm) =
   E0, on the branch the signed mapper calls positive). The left arm is the mirror image. The
   noise-free skeleton maps back exactly (unit-tested against ``map_batch``).
4. **Stands the person** across the table facing the robot (about 1.9 m from the head
   camera), with human proportions, bowing at the hips (~50 deg) and bending the knees just
   enough that at the grasp pose the hand is on a block resting on the table, standing so that
   at the place pose the block is over the teacher's target (``teacher_target`` in
   ``scene_teach.xml``, which the bridge cannot move). The person's own red block starts by the
   hand at the grasp pose and moves with it while grasped (held beside the fist, so the head
   camera sees it past the hand); the mapping does not preserve heights, so the wrist makes up
   the 2-3 cm to the stacked height over the carry. The person carries *their* block on
   *their* side of the table while the robot mirrors the arm angles; perception and the
   segmenter see the person's hand and block.
5. **Looks like a Kinect**: 25 joints in the Kinect camera frame (x to the sensor's left,
   y up, z out of the sensor; the head camera's optical frame with x and y negated) at 30 Hz
   with a little stamp jitter and about 1.6 % dropped frames (a 67 ms gap); white noise per
   joint at the levels measured on ../shared/data/kinect-gestures (see :data:`NOISE_RESIDUAL_MM`);
   joints reported "inferred" in short episodes (hands 11 %, wrists 5 % of frames) with more
   noise and an offset while inferred.
6. **Closes the loop** (thesis §5.2.1, the teacher watches the robot): :meth:`Teacher.feedback`
   takes the robot's measured hand position and compares it with the intended hand path. A
   robot that *lags* is met by moving ahead of the plan by most of the estimated lag (the
   person's own time runs ``lead`` ahead of the plan's); a robot that *lands off* is met by an
   integral correction of the arm angles in joint space (through the damped pseudo-inverse of
   the position Jacobian, bounded), learned while the plan stands still. See ``feedback``.
7. **Reports ground truth**: per frame the true body, hand and block in the base and Kinect
   frames (for ``PuppetState``); per demonstration the times of contact (hand within
   ``contact_distance`` of the block), grasp, lift, placed (block set down on the target) and
   release (:class:`DemoTruth`).

Times are teacher seconds from the start of the run; the node adds the clock's origin.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.interpolate import CubicSpline

from protocol.baxter import ARMS, LOWER, UPPER
from protocol.cameras import quat_to_matrix
from protocol.kinect import (
    INFERRED,
    JOINT_INDEX,
    KINECT_JOINTS,
    N_JOINTS,
    NOT_TRACKED,
    PUPPET_JOINTS,
    TRACKED,
)
from services.executor import ik
from services.mapper.skeleton_map import MapperConfig, map_batch

J = JOINT_INDEX

# --------------------------------------------------------------------------- measured levels

# RMS residual (mm, per axis) after a 9-frame quadratic Savitzky-Golay fit, as measured on the
# six real recordings (DESIGN §7): head and spine ~0.2, shoulders 0.4-1.2, elbows, wrists and
# hands 2-6 (part of that is real motion, so the arm values sit in the lower half).
NOISE_RESIDUAL_MM: dict[str, float] = {
    "SpineBase": 0.2, "SpineMid": 0.2, "Neck": 0.2, "Head": 0.2, "SpineShoulder": 0.2,
    "ShoulderLeft": 0.8, "ShoulderRight": 0.8,
    "ElbowLeft": 3.5, "ElbowRight": 3.5, "WristLeft": 4.0, "WristRight": 4.0,
    "HandLeft": 4.0, "HandRight": 4.0,
    "HipLeft": 0.2, "HipRight": 0.2, "KneeLeft": 0.5, "KneeRight": 0.5,
    "AnkleLeft": 1.5, "AnkleRight": 1.5, "FootLeft": 3.0, "FootRight": 3.0,
    "HandTipLeft": 5.0, "HandTipRight": 5.0, "ThumbLeft": 8.0, "ThumbRight": 8.0,
}
# White noise of std s leaves a residual of s * sqrt(1 - 59/231) after a 9-point quadratic
# Savitzky-Golay fit (59/231 is that filter's centre weight): divide to get s.
SG_RESIDUAL_FACTOR = math.sqrt(1.0 - 59.0 / 231.0)
# Fraction of frames a joint is reported inferred (state 1) on the real recordings: hands
# ~11 %, wrists up to 7 %; the rest rarely or never.
INFERRED_RATE: dict[str, float] = {
    "HandLeft": 0.11, "HandRight": 0.11, "HandTipLeft": 0.11, "HandTipRight": 0.11,
    "ThumbLeft": 0.11, "ThumbRight": 0.11, "WristLeft": 0.05, "WristRight": 0.05,
    "ElbowLeft": 0.01, "ElbowRight": 0.01, "ShoulderLeft": 0.01, "ShoulderRight": 0.01,
    "Head": 0.005,
}
INFERRED_EPISODE_FRAMES = 4.0  # mean length of an inferred episode (frames)
INFERRED_NOISE_GAIN = 2.0  # inferred joints are noisier ...
INFERRED_OFFSET_GAIN = 1.0  # ... and off by a per-episode offset (std per axis, x the noise)
DROP_RATE = 0.016  # 1.6 % of the real frames are followed by a 67 ms gap
STAMP_JITTER_S = 0.0003  # the real stamps alternate 33/34 ms

# --------------------------------------------------------------------------- scene facts

# scene_teach.xml's head camera (optical frame: x right, y down, z forward) in the base frame,
# as Simulator.camera_info("head_camera") reports it; the Kinect frame is this with x and y
# negated.
HEAD_CAMERA_POSITION = (0.12, 0.0, 1.05)
HEAD_CAMERA_ORIENTATION = (0.29883605, -0.64085647, 0.64085647, -0.29883605)
# scene_teach.xml's teacher_target (blue) block centre, base frame; the table top is at
# z = -0.18 and the floor at z = -0.93.
TEACHER_TARGET = (1.38, 0.15, -0.1675)
TABLE_Z = -0.18
FLOOR_Z = -0.93
BLOCK_HALF_HEIGHT = 0.0125  # MEGA-style brick body (studs not counted)
KINECT_FROM_OPTICAL = np.diag([-1.0, -1.0, 1.0])
HAND_TABLE_DT = 0.01  # s, intended robot hand tabulated for the feedback
LAG_CANDIDATES = np.arange(0.0, 0.43, 0.03)  # s, robot lags the teacher tests
LAG_AVERAGE_S = 2.0  # the lag costs are averaged over about this long
LAG_MIN_SPEED = 0.05  # m/s: only a moving intended hand tells the lag

Phase = Literal["idle", "settle", "approach", "descend", "grasp", "carry", "hold", "release",
                "withdraw", "rest"]
GRASPING_PHASES = ("grasp", "carry", "hold")
# The hand stays put on the block here (on the table, on the target): no corrections.
FROZEN_PHASES = ("grasp", "hold", "release")

_ARM_JOINTS = {
    side: tuple(J[f"{n}{side.capitalize()}"] for n in ("Shoulder", "Elbow", "Wrist", "Hand",
                                                        "HandTip", "Thumb"))
    for side in ARMS
}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / math.sqrt(float(v @ v))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~20 us on these; this ~2)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def _time_law(tau: np.ndarray, k: float) -> np.ndarray:
    """Fraction of the path covered at normalised time ``tau``: a min-jerk profile blended with
    ``tau**3`` (weight ``k``), so the speed ends at ``3 k`` times the mean speed instead of 0.
    k = 0 is min-jerk (rest to rest); k > 0 ends moving: a block set down on a table stops on
    contact, not by slowing to zero in the air."""
    tau = np.clip(tau, 0.0, 1.0)
    return (1.0 - k) * _min_jerk(tau) + k * tau**3


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class Task:
    """Carry block A (centre, base frame) onto block B with the robot's ``arm``."""

    arm: str = "right"
    block_a: tuple[float, float, float] = (0.65, -0.20, -0.1675)
    block_b: tuple[float, float, float] = (0.65, -0.37, -0.1675)

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {self.arm!r}")
        for name in ("block_a", "block_b"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{name} must be three finite numbers, got {v!r}")

    @classmethod
    def default(cls, arm: str = "right") -> Task:
        """The default task for ``arm`` (the left arm's is the mirror image in y)."""
        t = cls()
        if arm == "right":
            return t
        a, b = t.block_a, t.block_b
        return cls(arm, (a[0], -a[1], a[2]), (b[0], -b[1], b[2]))


@dataclass(frozen=True)
class TeacherConfig:
    """How the teacher moves, looks to a Kinect and reacts to the robot."""

    seed: int = 0  # every random choice (variability, noise, drops) follows from it
    rate_hz: float = 30.0  # Kinect frame rate
    noise: bool = True  # False: exact skeletons, no inferred joints, no drops, no jitter
    noise_scale: float = 1.0  # multiplies the measured noise levels
    drop_rate: float = DROP_RATE  # fraction of frames dropped (never two in a row)
    lost_rate: float = 0.0  # fraction of frames a hand is lost (state 0, NaN); 0 on the real data
    closed_loop: bool = True  # correct the arm from the robot's measured hand
    ki: float = 1.0  # integral gain (1/s) of the offset correction (joint space, via J+)
    error_filter_s: float = 0.4  # the person reacts to the hand error low-passed this much
    offset_settle_s: float = 0.5  # plan still this long: the remaining error is an offset
    lead_gain: float = 0.8  # moves ahead of the plan by this fraction of the robot's lag
    max_lead_s: float = 0.3  # ... at most this far ahead
    lead_rate: float = 0.1  # s of lead gained or lost per s (keeps the person's time monotone)
    max_correction: float = 0.08  # rad per joint: bound on the correction
    max_feedback_error: float = 0.10  # m: larger errors mean "not following", ignored
    integral_leak_s: float = 20.0  # the offset correction fades with this time constant
    lead_in_s: float = 4.0  # before the first demonstration: from start_posture to rest
    start_posture: tuple[float, float, float, float] = (0.0, -0.55, 0.0, 0.75)  # S0-E1 the
    #   robot starts in (the simulator's home); the lead-in holds it, then moves to rest
    lead_in_hold_s: float = 1.0  # hold start_posture this long (the executor turns the wrist)
    lead_in_move_s: float = 2.5  # then move to rest over a lifted path in this time
    pause_s: float = 2.0  # rest between demonstrations
    speed_range: tuple[float, float] = (0.85, 1.2)  # speed factor per demonstration
    arc_height_range: tuple[float, float] = (0.08, 0.16)  # m, carry arc apex (robot side)
    bow_max: float = 0.03  # m, lateral bow of the carry arc
    hover_range: tuple[float, float] = (0.15, 0.19)  # m, approach point above the grasp: high
    #   enough that the hand meets the block during the descent, not while it slows to hover
    offset_sigma: float = 0.004  # m, grasp/place point offsets (x, y), clipped at 2 sigma
    duration_jitter: float = 0.15  # +- fraction on each phase duration
    grasp_height: float = 0.15  # m, robot hand frame above A's centre when "grasping"; with
    #   the mapper's fixed W1 the fingers then clear the table by ~8 cm (scene_teach has no
    #   block there, and Kinect noise makes the followed hand dip by up to 5 cm)
    stack_height: float = 0.025  # m, A's centre above B's when set on it
    setdown_speed: float = 0.2  # m/s, the person's block touches down at this speed
    contact_distance: float = 0.10  # m, hand-block distance that counts as "at the block" (the
    #   truth of the segmenter's start; use the same value as its grasp_distance_m)
    rest_clearance: float = 0.17  # m, the hand at rest stays this far from both blocks (more
    #   than the segmenter's release distance, 0.15, so it re-arms between demonstrations)
    rest_offset: tuple[float, float, float] = (-0.05, 0.0, 0.25)  # rest: from mid(A, B), m
    person_height: float = 1.75  # m; body segments scale with it
    knee_bend: float = 0.08  # m the hips drop (bent knees) while bowing over the table
    facing_yaw: float = math.pi  # rad, the person's forward direction in the base xy plane
    block_offset: tuple[float, float, float] = (0.01, 0.035, -0.025)  # m, held block from the
    #   hand joint: forward, inward (towards the midline), up, in the person's horizontal frame;
    #   beside the fist rather than under it, so the head camera sees the block past the hand
    teacher_target: tuple[float, float, float] = TEACHER_TARGET  # blue block centre, base
    table_z: float = TABLE_Z  # teacher-side table top, base frame
    floor_z: float = FLOOR_Z  # floor, base frame
    camera_position: tuple[float, float, float] = HEAD_CAMERA_POSITION  # optical frame, base
    camera_orientation: tuple[float, float, float, float] = HEAD_CAMERA_ORIENTATION  # w,x,y,z
    mapper: MapperConfig = field(default_factory=MapperConfig)  # the mapping to invert

    def __post_init__(self) -> None:
        positive = ("rate_hz", "max_correction", "max_feedback_error", "error_filter_s",
                    "grasp_height", "setdown_speed", "contact_distance", "person_height")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not self.integral_leak_s > 0:
            raise ValueError("integral_leak_s must be positive")
        if not (0.0 <= self.lead_rate < 1.0 and 0.0 <= self.max_lead_s <= 1.0):
            raise ValueError("lead_rate must be in [0, 1) and max_lead_s in [0, 1] s")
        for name in ("noise_scale", "ki", "offset_settle_s", "lead_gain", "lead_in_s", "pause_s", "bow_max",
                     "offset_sigma", "duration_jitter", "stack_height", "knee_bend"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v!r}")
        for name in ("drop_rate", "lost_rate"):
            if not 0.0 <= getattr(self, name) < 0.5:
                raise ValueError(f"{name} must be in [0, 0.5)")
        for name in ("speed_range", "arc_height_range", "hover_range"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo <= hi:
                raise ValueError(f"{name} must be (lo, hi) with 0 < lo <= hi")
        if self.lead_in_s < self.lead_in_hold_s + self.lead_in_move_s:
            raise ValueError("lead_in_s must cover lead_in_hold_s + lead_in_move_s")
        if self.duration_jitter >= 0.5:
            raise ValueError("duration_jitter must be < 0.5")
        if not 1.2 <= self.person_height <= 2.2:
            raise ValueError("person_height must be a human height, 1.2-2.2 m")


# --------------------------------------------------------------------------- kinematics


def _plan_bounds(cfg: MapperConfig) -> tuple[np.ndarray, np.ndarray]:
    """Arm-angle box the planner stays in: inside Baxter's limits (so noise is not clamped
    away on one side) and where the (unsigned) mapping is invertible and non-degenerate."""
    m = 0.05
    lo = LOWER[:4] + m
    hi = UPPER[:4] - m
    # S1 = pi/2 - angle(body axis, upper arm) cannot go below -pi/2.
    lo[1] = max(lo[1], -math.pi / 2 + m)
    hi[1] = min(hi[1], math.pi / 2 - m)
    if not cfg.signed_s0:  # theta0 >= 0: S0 <= pi/4
        hi[0] = min(hi[0], math.pi / 4 - m)
    if not cfg.signed_e0:  # theta2 >= 0: E0 >= 0
        lo[2] = max(lo[2], m)
    lo[3] = max(lo[3], m)  # a straight elbow has no n2
    return lo, hi


@dataclass(frozen=True)
class ArmSolution:
    q: np.ndarray  # (4,) S0, S1, E0, E1
    position_error: float  # m
    down_angle: float  # rad, gripper axis from straight down


def solve_arm(arm: str, target: np.ndarray, seed: np.ndarray, wrist: np.ndarray,
              lo: np.ndarray, hi: np.ndarray, *, w_down: float = 0.02, w_reg: float = 0.02,
              iterations: int = 40) -> ArmSolution:
    """S0, S1, E0, E1 putting the hand (wrist fixed at ``wrist``) at ``target``, near ``seed``,
    the gripper as close to down as the fixed wrist allows. Damped Gauss-Newton on the IK
    module's chain and Jacobian with a joint-limit active set (a joint at its bound that the
    step pushes out is frozen for that step)."""
    q = np.clip(np.asarray(seed, dtype=float), lo, hi)
    anchor = q.copy()
    ez = np.array([0.0, 0.0, 1.0])
    for _ in range(iterations):
        poses = ik.fk_all(arm, np.concatenate([q, wrist]))
        p, z = poses[7, :3, 3], poses[7, :3, 2]
        jac = ik.jacobian(poses)[:, :4]
        jz = np.cross(jac[3:].T, z).T  # d(hand z axis)/dq: omega_i x z
        r = np.concatenate([p - target, w_down * (z + ez), w_reg * (q - anchor)])
        a = np.vstack([jac[:3], w_down * jz, w_reg * np.eye(4)])
        free = np.ones(4, dtype=bool)
        dq = np.zeros(4)
        for _ in range(3):
            dq = np.zeros(4)
            dq[free] = -np.linalg.lstsq(a[:, free], r, rcond=None)[0]
            out = free & (((q <= lo + 1e-12) & (dq < 0)) | ((q >= hi - 1e-12) & (dq > 0)))
            if not out.any():
                break
            free &= ~out
        step = float(np.abs(dq).max())
        if step > 0.3:
            dq *= 0.3 / step
        q = np.clip(q + dq, lo, hi)
        if step < 1e-9:
            break
    hand = ik.fk_hand(arm, np.concatenate([q, wrist]))
    return ArmSolution(q, float(np.linalg.norm(hand[:3, 3] - target)), ik.down_angle(hand[:3, :3]))


# --------------------------------------------------------------------------- the body

# Upright body in its own frame (forward F, left L, up U; metres for a 1.75 m person), origin
# on the floor below the pelvis. Kinect v2 joint placement (SpineBase at the pelvis, SpineMid
# at the middle of the back, SpineShoulder between the shoulders).
_UPRIGHT: dict[str, tuple[float, float, float]] = {
    "SpineBase": (0.0, 0.0, 0.98), "SpineMid": (0.0, 0.0, 1.21), "SpineShoulder": (0.0, 0.0, 1.44),
    "Neck": (0.0, 0.0, 1.52), "Head": (0.01, 0.0, 1.64),
    "ShoulderLeft": (0.0, 0.19, 1.42), "ShoulderRight": (0.0, -0.19, 1.42),
    "HipLeft": (0.0, 0.09, 0.93), "HipRight": (0.0, -0.09, 0.93),
    "KneeLeft": (0.03, 0.10, 0.50), "KneeRight": (0.03, -0.10, 0.50),
    "AnkleLeft": (0.0, 0.10, 0.08), "AnkleRight": (0.0, -0.10, 0.08),
    "FootLeft": (0.12, 0.11, 0.03), "FootRight": (0.12, -0.11, 0.03),
}
_HIP_HEIGHT = 0.95  # the bow turns the upper body about the hip axis at this height
UPPER_ARM = 0.30  # shoulder to elbow
FOREARM = 0.25  # elbow to wrist
HAND = 0.08  # wrist to the Kinect's hand joint (mid hand)
HAND_TIP = 0.08  # hand joint to the finger tips
THUMB = 0.05
_UPPER_BODY = ("SpineMid", "SpineShoulder", "Neck", "Head", "ShoulderLeft", "ShoulderRight")
# The idle arm hangs relaxed with the elbow bent, as robot-angle equivalents of the mapping
# (S0, S1, E0, E1): clearly non-degenerate so the mapper maps it too.
_IDLE_ARM = np.array([0.2, 1.2, 1.2, 1.1])


@dataclass(frozen=True)
class Body:
    """A person standing at ``stance`` (base xy), facing ``yaw``, bowing ``lean`` rad at the
    hips with the hips ``knee_bend`` m lower, ``scale`` times a 1.75 m person."""

    stance: tuple[float, float]
    yaw: float
    lean: float
    knee_bend: float
    scale: float
    floor_z: float

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forward, left, up of the standing person in the base frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0])

    def trunk(self) -> np.ndarray:
        """(25, 3) base-frame positions of every joint except the arms (arms NaN)."""
        f, left, up = self.axes
        origin = np.array([self.stance[0], self.stance[1], self.floor_z])
        hip = np.array([0.0, 0.0, _HIP_HEIGHT * self.scale - self.knee_bend])
        cl, sl = math.cos(self.lean), math.sin(self.lean)
        out = np.full((N_JOINTS, 3), np.nan)
        for name, (x, y, z) in _UPRIGHT.items():
            p = np.array([x, y, z]) * self.scale
            if name in ("SpineBase", "HipLeft", "HipRight"):
                p[2] -= self.knee_bend
            elif name.startswith("Knee"):
                p[0] += self.knee_bend * 0.8  # bent knees go forward
                p[2] -= self.knee_bend * 0.5
            elif name in _UPPER_BODY:
                p = p - np.array([0.0, 0.0, self.knee_bend])
                rel = p - hip
                # Bow: up turns towards forward about the hip's left axis.
                rel = np.array([cl * rel[0] + sl * rel[2], rel[1], -sl * rel[0] + cl * rel[2]])
                p = hip + rel
            out[J[name]] = origin + p[0] * f + p[1] * left + p[2] * up
        return out

    def arm_points(self, trunk: np.ndarray, side: str, q4: np.ndarray) -> np.ndarray:
        """(6, 3) shoulder, elbow, wrist, hand, hand tip, thumb of the human ``side`` arm whose
        mapping (as that side's robot arm, unmirrored) gives ``q4`` = S0, S1, E0, E1."""
        s_i = J["ShoulderRight" if side == "right" else "ShoulderLeft"]
        o_i = J["ShoulderLeft" if side == "right" else "ShoulderRight"]
        s, other = trunk[s_i], trunk[o_i]
        d = _unit(trunk[J["SpineMid"]] - trunk[J["Head"]])
        lat = _unit(other - s)  # from this shoulder across the body
        if side == "left":
            # The mapper maps a left arm as the right arm of the mirrored body, S0 and E0
            # negated. So: build that right arm in the mirror image (where "across the body"
            # points the other way) with the negated angles, then reflect it back.
            q4 = q4 * np.array([-1.0, 1.0, -1.0, 1.0])
            lat = -lat
        fwd = _cross(d, lat)  # forward, in the (mirrored) body
        s0, s1, e0, e1 = (float(v) for v in q4)
        th1 = math.pi / 2 - s1
        phi = math.pi / 4 - s0  # > 0: towards this arm's own side, away from the other shoulder
        u = math.cos(th1) * d + math.sin(th1) * (math.cos(phi) * fwd - math.sin(phi) * lat)
        n1 = _unit(_cross(u, d))
        e2 = _cross(u, n1)
        psi = e0 - math.pi / 2
        w = math.cos(e1) * u + math.sin(e1) * (math.cos(psi) * n1 + math.sin(psi) * e2)
        if side == "left":
            # Back from the mirror image: reflect across the body's sagittal plane.
            u = u - 2.0 * (u @ lat) * lat
            w = w - 2.0 * (w @ lat) * lat
            n1 = n1 - 2.0 * (n1 @ lat) * lat
        k = self.scale
        elbow = s + UPPER_ARM * k * u
        wrist = elbow + FOREARM * k * w
        hand = wrist + HAND * k * w
        tip = hand + HAND_TIP * k * _unit(w + 0.4 * d)  # fingers curl a little down
        thumb = hand + THUMB * k * _unit(_cross(w, n1) + 0.5 * w)
        return np.stack([s, elbow, wrist, hand, tip, thumb])

    def skeleton(self, side: str, q4: np.ndarray, trunk: np.ndarray | None = None) -> np.ndarray:
        """(25, 3) base-frame skeleton with the ``side`` arm at ``q4`` and the other idle
        (a ``trunk`` that already holds the idle arm is used as it is)."""
        pts = self.trunk() if trunk is None else trunk.copy()
        other = "left" if side == "right" else "right"
        if np.isnan(pts[_ARM_JOINTS[other][1]]).any():
            pts[list(_ARM_JOINTS[other])] = self.arm_points(pts, other, _IDLE_ARM)
        pts[list(_ARM_JOINTS[side])] = self.arm_points(pts, side, q4)
        return pts


# --------------------------------------------------------------------------- plans


@dataclass
class Segment:
    """One phase of a demonstration: arm angles along a path, timed by a time law."""

    phase: Phase
    t0: float
    t1: float
    q0: np.ndarray  # angles at the start (holds: throughout)
    spline: CubicSpline | None = None  # q(sigma), sigma in [0, 1]; None for a hold
    ell: np.ndarray | None = None  # person's hand path length at the sigma grid (normalised)
    sigma: np.ndarray | None = None
    end_k: float = 0.0  # time-law blend (see _time_law)

    def q_at(self, t: float) -> np.ndarray:
        if self.spline is None:
            return self.q0
        tau = (t - self.t0) / (self.t1 - self.t0)
        frac = float(_time_law(np.array(tau), self.end_k))
        s = float(np.interp(frac, self.ell, self.sigma))
        return self.spline(s)


@dataclass
class DemoPlan:
    """A planned demonstration (times from its own start)."""

    index: int
    duration: float
    segments: list[Segment]
    block_start: np.ndarray  # person's block centre before the grasp, base frame
    grasp_point: np.ndarray  # robot hand at the grasp, base frame
    place_point: np.ndarray  # robot hand at the place, base frame
    events: dict[str, float]  # nominal phase times: grasp, lift, placed, release
    variation: dict[str, float]  # the seeded choices
    place_flex: np.ndarray | None = None  # block shift by the wrist over the carry (base)
    hand_table: np.ndarray | None = None  # (N, 3) robot hand every HAND_TABLE_DT s (base)

    def segment_at(self, t: float) -> Segment:
        for seg in self.segments:
            if t < seg.t1:
                return seg
        return self.segments[-1]

    def q_at(self, t: float) -> np.ndarray:
        return self.segment_at(t).q_at(min(max(t, 0.0), self.duration))

    def phase_at(self, t: float) -> Phase:
        return self.segment_at(t).phase


def _finish(steps: Generator[None, None, Segment]) -> Segment:
    """Run a planning generator to the end; its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


class FeedbackLog:
    """The last ``capacity`` (t, error) pairs in preallocated arrays: a teacher looping for
    hours keeps the same memory (a deque of tuples grew by about 10 MB per 20 minutes)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._data = np.full((capacity, 2), np.nan)  # written now, so its pages count from the start
        self._n = 0  # pairs ever appended

    def append(self, t: float, error: float) -> None:
        self._data[self._n % len(self._data)] = (t, error)
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, len(self._data))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, error) of the pairs kept, oldest first (copies)."""
        cap = len(self._data)
        if self._n <= cap:
            kept = self._data[: self._n]
        else:
            kept = np.roll(self._data, -(self._n % cap), axis=0)
        return kept[:, 0].copy(), kept[:, 1].copy()


@dataclass
class DemoTruth:
    """What really happened in one demonstration (teacher seconds)."""

    index: int
    t_start: float
    t_end: float = math.nan
    grasp: float = math.nan  # the hand closes on the block
    lift: float = math.nan  # the block starts to move
    placed: float = math.nan  # the block is set down on the target
    release: float = math.nan  # the hand opens
    contact: float = math.nan  # first frame with the hand within contact_distance of the block
    block_start: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    block_placed: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


@dataclass(frozen=True)
class TeacherFrame:
    """One Kinect frame and the truth behind it."""

    index: int
    t: float  # teacher seconds
    plan_time: float  # where the person is in the plan: t + the lead over a lagging robot
    dropped: bool  # the Kinect lost this frame: do not publish the skeleton
    positions: np.ndarray  # (25, 3) as the Kinect reports them (noisy; NaN where lost)
    states: np.ndarray  # (25,) uint8 tracking states
    true_kinect: np.ndarray  # (25, 3) noise-free, Kinect frame
    true_base: np.ndarray  # (25, 3) noise-free, base frame
    hand_base: np.ndarray  # the demonstrating hand (Kinect HandRight/HandLeft joint)
    hand_kinect: np.ndarray
    block_base: np.ndarray  # the person's block centre
    block_kinect: np.ndarray
    grasping: bool
    phase: Phase
    demo: int  # index of the demonstration under way, -1 between them
    q_command: np.ndarray  # (7,) the robot angles this skeleton maps to (noise-free)
    q_intended: np.ndarray  # (7,) the planned angles shown (at plan_time, no PI correction)
    robot_hand_intended: np.ndarray  # (3,) robot hand the plan wants at t, base frame

    def puppet_points(self) -> dict[str, np.ndarray]:
        """Base-frame points for Simulator.pose_puppet / PuppetState."""
        return {k: self.true_base[J[v]] for k, v in PUPPET_JOINTS.items()}


# --------------------------------------------------------------------------- the teacher


class Teacher:
    """A person teaching ``task`` ``demos`` times; step it frame by frame (see module doc)."""

    def __init__(self, task: Task | None = None, config: TeacherConfig | None = None,
                 demos: int = 3) -> None:
        self.task = task or Task()
        self.config = cfg = config or TeacherConfig()
        if demos < 0:
            raise ValueError("demos must be >= 0")
        self.demos = demos
        self.arm = self.task.arm
        # The mapper drives the robot's arm from the same-side human arm, or the other one
        # when mirroring.
        self.human_arm = self.arm if not cfg.mapper.mirror else (
            "left" if self.arm == "right" else "right")
        self.hand_joint = J["HandRight" if self.human_arm == "right" else "HandLeft"]
        wr = np.asarray(cfg.mapper.wrist, dtype=float)
        self.wrist = wr if self.arm == "right" else wr * np.array([-1.0, 1.0, -1.0])
        self.lo, self.hi = _plan_bounds(cfg.mapper)
        if self.arm == "left":
            # The mapper gives the robot's left arm the right-arm formula's angles with S0 and
            # E0 negated, so its valid box is the mirror image.
            flip = np.array([-1.0, 1.0, -1.0, 1.0])
            self.lo, self.hi = np.minimum(self.lo * flip, self.hi * flip), np.maximum(
                self.lo * flip, self.hi * flip)
        r_opt = quat_to_matrix(np.asarray(cfg.camera_orientation, dtype=float))
        self.kinect_rotation = r_opt @ KINECT_FROM_OPTICAL  # columns: Kinect axes in base
        self.kinect_origin = np.asarray(cfg.camera_position, dtype=float)

        a = np.asarray(self.task.block_a, dtype=float)
        b = np.asarray(self.task.block_b, dtype=float)
        self.grasp_nominal = a + np.array([0.0, 0.0, cfg.grasp_height])
        self.place_nominal = b + np.array([0.0, 0.0, cfg.stack_height + cfg.grasp_height])
        self.rest_point = (self.grasp_nominal + self.place_nominal) / 2 + np.asarray(cfg.rest_offset)
        seed = np.clip(ik.neutral_down(self.arm)[:4], self.lo, self.hi)
        self.q_rest = self._best_solution(self.rest_point, seed).q
        q_grasp = self._solve(self.grasp_nominal, self.q_rest).q
        q_place = self._solve(self.place_nominal, q_grasp).q
        self._q_place = q_place
        self.body = self._stand(q_grasp, q_place)
        # Trunk and idle arm never move: computed once.
        self.trunk = self.body.skeleton(self.human_arm, q_grasp)
        self._check_rest(q_grasp)
        self.lead_in = self._plan_lead_in()

        self.noise = _KinectNoise(cfg, np.random.default_rng([cfg.seed, 1]))
        # Plans of the demonstrations around the one in progress (older ones are dropped, so
        # a teacher looping for hours stays the same size) and every planned one's duration.
        self._plans: dict[int, DemoPlan] = {}
        self._durations: list[float] = []
        self._making: dict[int, Generator[None, None, DemoPlan]] = {}  # plans half made
        self.starts: list[float] = []
        self.truth: list[DemoTruth] = []
        self._frame = 0
        self._prev_dropped = False
        self._next_t = 0.0
        # Closed loop.
        self._c = np.zeros(4)  # the joint-space offset correction in force
        self._err_f: np.ndarray | None = None  # low-passed hand error
        self._lead = 0.0  # s the person is ahead of the plan's clock
        self._lead_target = 0.0
        self._lag_cost = np.zeros(len(LAG_CANDIDATES))
        self._lag_seen = False
        self.lag_estimate = math.nan  # s, the robot's lag behind the person as last estimated
        self._last_phase: Phase = "idle"
        self._last_demo = -1
        self._fb_t = -math.inf
        # (t, |intended - measured|) per endpoint message, the last 10 min at 100 Hz.
        self.feedback_log = FeedbackLog(60_000)
        # The person's block.
        self._block = np.full(3, np.nan)
        self._block_rel = np.zeros(3)
        self._block_demo = -1
        self._was_grasping = False

    # ------------------------------------------------------------------ geometry helpers
    def _solve(self, target: np.ndarray, seed: np.ndarray) -> ArmSolution:
        return solve_arm(self.arm, target, seed, self.wrist, self.lo, self.hi)

    def _best_solution(self, target: np.ndarray, seed: np.ndarray) -> ArmSolution:
        """A first solution from a few seeds (later ones continue from their predecessor)."""
        rng = np.random.default_rng(0)
        seeds = [seed] + [rng.uniform(self.lo, self.hi) for _ in range(8)]
        sols = [solve_arm(self.arm, target, s, self.wrist, self.lo, self.hi, iterations=80)
                for s in seeds]
        return min(sols, key=lambda s: s.position_error + 0.02 * s.down_angle)

    def to_kinect(self, p_base: np.ndarray) -> np.ndarray:
        """Base-frame points (..., 3) in the Kinect frame."""
        return (np.asarray(p_base) - self.kinect_origin) @ self.kinect_rotation

    def to_base(self, p_kinect: np.ndarray) -> np.ndarray:
        """Kinect-frame points (..., 3) in the base frame."""
        return np.asarray(p_kinect) @ self.kinect_rotation.T + self.kinect_origin

    def skeleton(self, q4: np.ndarray) -> np.ndarray:
        """Noise-free (25, 3) base-frame skeleton whose mapping gives ``q4`` on the robot arm."""
        return self.body.skeleton(self.human_arm, self._human_angles(q4), self.trunk)

    def _human_angles(self, q4: np.ndarray) -> np.ndarray:
        """Angles the human arm must show: mirroring maps the other arm with S0, E0 negated."""
        if self.human_arm == self.arm:
            return q4
        return q4 * np.array([-1.0, 1.0, -1.0, 1.0])

    def hand_of(self, q4: np.ndarray, body: Body | None = None) -> np.ndarray:
        """The person's hand joint (base) for robot arm angles ``q4``."""
        b = body or self.body
        trunk = b.trunk() if body is not None else self.trunk
        return b.arm_points(trunk, self.human_arm, self._human_angles(q4))[3]

    def _block_from_hand(self, hand: np.ndarray, body: Body | None = None) -> np.ndarray:
        f, left, up = (body or self.body).axes
        fwd, inward, rise = self.config.block_offset
        # Inward: towards the body's midline, i.e. to the left of a right hand.
        side = 1.0 if self.human_arm == "right" else -1.0
        return hand + fwd * f + side * inward * left + rise * up

    def _stand(self, q_grasp: np.ndarray, q_place: np.ndarray) -> Body:
        """Where and how the person stands: bowing just enough that at the grasp pose their
        hand holds a block resting on the table (the hand is on the block when the segmenter
        looks for it), standing so that at the place pose the block is above the target. The
        mapping does not preserve heights, so at the place the block is a centimetre or two
        off the stacked height; the wrist takes that up during the carry (see ``step``)."""
        cfg = self.config
        scale = cfg.person_height / 1.75
        want_z = cfg.table_z + BLOCK_HALF_HEIGHT

        def body(lean: float, stance: tuple[float, float] = (0.0, 0.0)) -> Body:
            return Body(stance, cfg.facing_yaw, lean, cfg.knee_bend, scale, cfg.floor_z)

        def block_at(q: np.ndarray, b: Body) -> np.ndarray:
            return self._block_from_hand(self.hand_of(q, b), b)

        # The block height falls monotonically as the person bows further (0-75 deg).
        lo, hi = 0.0, math.radians(75.0)
        if block_at(q_grasp, body(lo))[2] <= want_z:
            lean = lo
        elif block_at(q_grasp, body(hi))[2] >= want_z:
            lean = hi
        else:
            for _ in range(60):
                mid = (lo + hi) / 2
                lo, hi = (mid, hi) if block_at(q_grasp, body(mid))[2] > want_z else (lo, mid)
            lean = (lo + hi) / 2
        offset = np.asarray(cfg.teacher_target) - block_at(q_place, body(lean))
        return body(lean, (float(offset[0]), float(offset[1])))

    def _check_rest(self, q_grasp: np.ndarray) -> None:
        """The rest pose must be clear of both blocks, or the segmenter could never re-arm."""
        hand = self.hand_of(self.q_rest)
        for name, p in (("block start", self._block_from_hand(self.hand_of(q_grasp))),
                        ("target", np.asarray(self.config.teacher_target))):
            if np.linalg.norm(hand - p) < self.config.rest_clearance:
                raise ValueError(f"rest pose puts the person's hand {np.linalg.norm(hand - p):.3f} m "
                                 f"from the {name}; move rest_offset")

    # ------------------------------------------------------------------ planning
    def _moving_segment(self, phase: Phase, t0: float, duration: float, q_start: np.ndarray,
                        path: np.ndarray, end_speed: float = 0.0,
                        q_end: np.ndarray | None = None) -> Generator[None, None, Segment]:
        """A segment along ``path`` (n, 3) robot hand points, timed by the person's hand;
        ``q_end`` forces the final angles (the arm is redundant, so the solution continued
        along the path can end on another posture for the same hand point). A generator
        that pauses after each IK solve (see ``plan_steps``); its return value is the segment."""
        qs = [q_start]
        for p in path[1:]:
            qs.append(self._solve(p, qs[-1]).q)
            yield
        q = np.stack(qs)
        sigma = np.linspace(0.0, 1.0, len(path))
        if q_end is not None:
            q = q + (np.asarray(q_end) - q[-1]) * _min_jerk(sigma)[:, None]
        hands = np.stack([self.hand_of(qi) for qi in q])
        ell = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(hands, axis=0), axis=1))])
        length = float(ell[-1])
        if length < 1e-4:  # the hand hardly moves: time by the path parameter
            ell = sigma.copy()
            k = 0.0
        else:
            ell = ell / length
            ell = np.maximum.accumulate(ell)
            k = min(0.9, end_speed * duration / (3.0 * length))
        return Segment(phase, t0, t0 + duration, q[0], CubicSpline(sigma, q, axis=0), ell,
                       sigma, k)

    def _plan_lead_in(self) -> list[Segment]:
        """Hold the robot's start posture, then lead it to rest along a path lifted clear of
        the table (a straight joint-space move from the simulator's home would sweep the
        gripper through it)."""
        cfg = self.config
        q0 = np.asarray(cfg.start_posture, dtype=float)
        if self.arm == "left":  # given for the right arm; Baxter's left is its mirror image
            q0 = q0 * np.array([-1.0, 1.0, -1.0, 1.0])
        q0 = np.clip(q0, self.lo, self.hi)
        hold = Segment("idle", 0.0, cfg.lead_in_hold_s, q0)
        s = np.linspace(0.0, 1.0, 41)[:, None]
        p0 = self.robot_hand(q0)
        path = p0 + (self.rest_point - p0) * s + 0.10 * np.sin(np.pi * s) * np.array([0, 0, 1.0])
        move = _finish(self._moving_segment("idle", cfg.lead_in_hold_s,
                                            cfg.lead_in_move_s, q0, path, q_end=self.q_rest))
        return [hold, move]

    def plan(self, index: int) -> DemoPlan:
        """Demonstration ``index``, planned now if need be (with those before it not yet
        planned). Deterministic in the seed and the index: a plan dropped by
        ``forget_before`` comes back the same."""
        plan = self._plans.get(index)
        if plan is not None:
            return plan
        for _ in self.plan_steps(index):
            pass
        return self._plans[index]

    def plan_steps(self, index: int) -> Iterator[None]:
        """Plan demonstration ``index`` (and those before it not yet planned) a little at a
        time: one IK solve, a few milliseconds, per step. The node runs the steps between
        frames on its event loop; in a worker thread the planning starved the loop for up to
        half a second (numpy releases and retakes the GIL too often for the loop to get it),
        and the frames stopped. A plan half made by an abandoned iterator is finished by the
        next one that asks for it, not started again."""
        if not 0 <= index < self.demos:
            raise IndexError(f"demonstration {index} out of range (the teacher gives {self.demos})")
        while index not in self._plans:
            k = min(index, len(self._durations))  # the earliest one missing
            steps = self._making.get(k)
            if steps is None:
                steps = self._making[k] = self._plan(k)
            plan = yield from steps
            if k not in self._plans:  # else another caller took these steps over and finished
                del self._making[k]
                self._plans[k] = plan
                if k == len(self._durations):
                    self._durations.append(plan.duration)

    @property
    def planned(self) -> int:
        """How many demonstrations have been planned so far."""
        return len(self._durations)

    def duration(self, index: int) -> float:
        """Length (s) of demonstration ``index`` (planning it if need be)."""
        if index < len(self._durations):
            return self._durations[index]
        return self.plan(index).duration

    def forget_before(self, index: int) -> None:
        """Drop the plans of demonstrations before ``index`` (their durations stay)."""
        for k in list(self._plans):
            if k < index:
                self._plans.pop(k, None)

    def _plan(self, index: int) -> Generator[None, None, DemoPlan]:
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, 0, index])
        speed = rng.uniform(*cfg.speed_range)
        arc = rng.uniform(*cfg.arc_height_range)
        bow = rng.uniform(-cfg.bow_max, cfg.bow_max)
        hover = rng.uniform(*cfg.hover_range)
        lim = 2.0 * cfg.offset_sigma
        g_off = np.clip(rng.normal(0.0, cfg.offset_sigma, 2), -lim, lim)
        p_off = np.clip(rng.normal(0.0, cfg.offset_sigma, 2), -lim, lim)
        jit = rng.uniform(1.0 - cfg.duration_jitter, 1.0 + cfg.duration_jitter, 9)
        nominal = {"settle": 1.0, "approach": 1.4, "descend": 0.9, "grasp": 0.7, "carry": 2.2,
                   "hold": 0.8, "release": 0.4, "withdraw": 1.4, "rest": 0.6}
        dur = {k: v * j / speed for (k, v), j in zip(nominal.items(), jit, strict=True)}
        grasp = self.grasp_nominal + np.array([g_off[0], g_off[1], 0.0])
        place = self.place_nominal + np.array([p_off[0], p_off[1], 0.0])
        above = grasp + np.array([0.0, 0.0, hover])
        n = 41

        def line(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
            s = np.linspace(0.0, 1.0, n)[:, None]
            return p0 + (p1 - p0) * s

        def arch(p0: np.ndarray, p1: np.ndarray, height: float, side: float) -> np.ndarray:
            s = np.linspace(0.0, 1.0, n)[:, None]
            d = p1 - p0
            perp = np.array([-d[1], d[0], 0.0])
            perp = perp / (np.linalg.norm(perp) + 1e-12)
            bump = np.sin(np.pi * s)
            return p0 + d * s + height * bump * np.array([0.0, 0.0, 1.0]) + side * bump * perp

        segs: list[Segment] = []
        t = 0.0
        q = self.q_rest

        def hold(phase: Phase, d: float, q_hold: np.ndarray) -> None:
            nonlocal t
            segs.append(Segment(phase, t, t + d, q_hold))
            t += d

        def move(phase: Phase, d: float, path: np.ndarray, end_speed: float = 0.0,
                 q_end: np.ndarray | None = None) -> Generator[None, None, np.ndarray]:
            nonlocal t
            seg = yield from self._moving_segment(
                phase, t, d, segs[-1].q_at(segs[-1].t1) if segs else q, path, end_speed, q_end)
            segs.append(seg)
            t += d
            return seg.q_at(seg.t1)

        hold("settle", dur["settle"], q)
        yield from move("approach", dur["approach"], arch(self.rest_point, above, 0.02, 0.5 * bow))
        q_g = yield from move("descend", dur["descend"], line(above, grasp))
        t_grasp = t
        hold("grasp", dur["grasp"], q_g)
        t_lift = t
        q_p = yield from move("carry", dur["carry"], arch(grasp, place, arc, bow), cfg.setdown_speed)
        t_placed = t
        hold("hold", dur["hold"], q_p)
        t_release = t
        hold("release", dur["release"], q_p)
        yield from move("withdraw", dur["withdraw"], arch(place, self.rest_point, 0.06, 0.0), q_end=self.q_rest)
        hold("rest", dur["rest"], self.q_rest)
        hand_g = self.hand_of(q_g)
        block_start = self._block_from_hand(hand_g)
        # The block rests on the table; the hand closes on it where it is.
        block_start[2] = self.config.table_z + BLOCK_HALF_HEIGHT
        # Carried rigidly it would end at hand_p + (block_start - hand_g); the target wants it
        # stacked: the wrist makes up the difference during the carry.
        stacked = np.asarray(cfg.teacher_target) + np.array([0.0, 0.0, cfg.stack_height])
        stacked[:2] += self.hand_of(q_p)[:2] - self.hand_of(self._q_place)[:2]
        flex = stacked - (self.hand_of(q_p) + block_start - hand_g)
        plan = DemoPlan(index, t, segs, block_start, grasp, place,
                        {"grasp": t_grasp, "lift": t_lift, "placed": t_placed,
                         "release": t_release},
                        {"speed": speed, "arc_height": arc, "bow": bow, "hover": hover,
                         "grasp_dx": g_off[0], "grasp_dy": g_off[1], "place_dx": p_off[0],
                         "place_dy": p_off[1]}, flex)
        yield
        times = np.arange(0.0, t + HAND_TABLE_DT, HAND_TABLE_DT)
        q_all = np.stack([np.concatenate([plan.q_at(x), self.wrist]) for x in times])
        # A copy: the slice is a view that would keep all (N, 4, 4) hand poses alive.
        plan.hand_table = ik.fk_hand(self.arm, q_all)[:, :3, 3].copy()
        return plan

    def demo_start(self, index: int) -> float:
        """Teacher time at which demonstration ``index`` starts."""
        cfg = self.config
        while len(self.starts) <= index:
            k = len(self.starts)
            self.starts.append(cfg.lead_in_s if k == 0 else
                               self.starts[k - 1] + self.duration(k - 1) + cfg.pause_s)
        return self.starts[index]

    @property
    def end_time(self) -> float:
        """When the last demonstration is over (teacher seconds)."""
        if self.demos == 0:
            return 0.0
        return self.demo_start(self.demos - 1) + self.duration(self.demos - 1)

    def active(self, t: float) -> tuple[int, float]:
        """(demo index, time within it) at teacher time ``t``, or (-1, 0) between demos."""
        if self.demos == 0 or t < self.demo_start(0):
            return -1, 0.0
        # Starts are known up to the first one after t (which needs only the durations of
        # the demonstrations up to t's); then a bisection, not a walk over every demo.
        while len(self.starts) < self.demos and self.starts[-1] <= t:
            self.demo_start(len(self.starts))
        k = bisect.bisect_right(self.starts, t) - 1
        start = self.starts[k]
        if t < start + self.duration(k):
            return k, t - start
        return -1, 0.0

    def intended(self, t: float) -> tuple[np.ndarray, Phase, int]:
        """Planned arm angles (4,), phase and demo index at teacher time ``t``."""
        k, tk = self.active(t)
        if k < 0:
            lead_end = self.lead_in[-1].t1
            if t < lead_end:
                seg = self.lead_in[0] if t < self.lead_in[0].t1 else self.lead_in[1]
                return seg.q_at(max(t, 0.0)), "idle", -1
            return self.q_rest, "idle", -1
        plan = self.plan(k)
        return plan.q_at(tk), plan.phase_at(tk), k

    def robot_hand(self, q4: np.ndarray) -> np.ndarray:
        """Robot hand position (base) for arm angles ``q4`` with the mapper's fixed wrist."""
        return ik.fk_hand(self.arm, np.concatenate([q4, self.wrist]))[:3, 3]

    def intended_hand(self, t: float) -> np.ndarray:
        """Where the plan wants the robot's hand at teacher time ``t`` (base frame)."""
        k, tk = self.active(t)
        if k < 0:
            return self.robot_hand(self.intended(t)[0])
        table = self.plan(k).hand_table
        assert table is not None
        x = tk / HAND_TABLE_DT
        i = min(int(x), len(table) - 2)
        f = min(max(x - i, 0.0), 1.0)
        return table[i] * (1.0 - f) + table[i + 1] * f

    def _update_lag(self, t: float, p: np.ndarray, dt: float) -> None:
        """Which lag best explains where the robot's hand is: averaged squared distance to
        the plan delayed by each candidate (only while the plan moves); the person then moves
        ``lead_gain`` of it ahead (see ``step``)."""
        cfg = self.config
        here, before = self.intended_hand(t), self.intended_hand(t - 0.05)
        if np.linalg.norm(here - before) / 0.05 < LAG_MIN_SPEED:
            return
        tau = t + self._lead_at(t)
        cost = np.array([float(np.sum((self.intended_hand(tau - lag) - p) ** 2))
                         for lag in LAG_CANDIDATES])
        a = min(1.0, dt / LAG_AVERAGE_S) if self._lag_seen else 1.0
        self._lag_cost += a * (cost - self._lag_cost)
        self._lag_seen = True
        self.lag_estimate = float(LAG_CANDIDATES[int(np.argmin(self._lag_cost))])
        self._lead_target = min(cfg.max_lead_s, cfg.lead_gain * self.lag_estimate)

    def _lead_at(self, t: float) -> float:
        """The lead in force around time ``t`` (the newest one: it changes slowly)."""
        return self._lead

    # ------------------------------------------------------------------ closed loop
    def _pinv_step(self, q4: np.ndarray, err: np.ndarray) -> np.ndarray:
        poses = ik.fk_all(self.arm, np.concatenate([q4, self.wrist]))
        jp = ik.jacobian(poses)[:3, :4]
        lam = 1e-3
        return jp.T @ np.linalg.solve(jp @ jp.T + lam * np.eye(3), err)

    def feedback(self, t: float, position: np.ndarray) -> float:
        """The robot's measured hand (base frame) at teacher time ``t``; returns its distance
        (m) from the intended hand at that time. With the loop closed the person reacts as a
        person would, in two ways:

        * **lag**: while the plan moves, the delay that best explains where the robot's hand
          is gets estimated, and the person moves ``lead_gain`` of it ahead (see ``step``);
        * **landing off**: once the plan has been still for ``offset_settle_s`` (the robot
          had time to arrive) the remaining error, low-passed over ``error_filter_s``, is
          integrated through J+ into a bounded joint-space correction of the arm. Not while
          the person holds the block down (``grasp``, ``hold``, ``release``: the hand stays
          put there), and never proportional to a moving error: that is lag, and a
          correction frozen at a stop would then push the robot past the stop.

        Nothing is learned while the robot is led in from its start posture or when it is far
        off (``max_feedback_error``: not following at all), so nothing winds up."""
        cfg = self.config
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return math.nan
        q4, phase, _ = self.intended(t)
        here = self.intended_hand(t)
        err = here - p
        dist = float(np.linalg.norm(err))
        self.feedback_log.append(t, dist)
        if not cfg.closed_loop or dist > cfg.max_feedback_error or t < self.lead_in[-1].t1:
            return dist
        dt = min(max(t - self._fb_t, 0.0), 0.1) if math.isfinite(self._fb_t) else 0.0
        self._fb_t = t
        self._update_lag(t, p, dt)
        still = float(np.linalg.norm(here - self.intended_hand(t - cfg.offset_settle_s))) < 0.005
        if phase in FROZEN_PHASES or not still:
            self._err_f = None  # a new still stretch starts its own average
            return dist
        a = 1.0 - math.exp(-dt / cfg.error_filter_s) if dt > 0 else 1.0
        self._err_f = err if self._err_f is None else self._err_f + a * (err - self._err_f)
        dq = self._pinv_step(q4, self._err_f)
        leak = math.exp(-dt / cfg.integral_leak_s)
        self._c = np.clip(leak * self._c + cfg.ki * dt * dq, -cfg.max_correction,
                          cfg.max_correction)
        return dist

    def correction(self, t: float) -> np.ndarray:
        """The joint-space correction (4,) applied at teacher time ``t`` (the last one the
        feedback computed; zero with the loop open)."""
        return self._c.copy() if self.config.closed_loop else np.zeros(4)

    # ------------------------------------------------------------------ frames
    @property
    def next_time(self) -> float:
        """Teacher time of the next frame."""
        return self._next_t

    @property
    def finished(self) -> bool:
        """All demonstrations are over. Never plans: until the last demonstration is planned
        (which happens before it plays) it cannot be over, and asking for the end time then
        would plan the rest at once (about half a second each, on the caller's loop)."""
        return self.planned >= self.demos and self._next_t + self._lead >= self.end_time

    @property
    def lead(self) -> float:
        """Seconds the person is ahead of the plan's clock to make up for the robot's lag."""
        return self._lead

    def step(self) -> TeacherFrame:
        """The next Kinect frame (also when the Kinect drops it: then ``dropped`` is set and the
        truth still advances)."""
        cfg = self.config
        t = self._next_t
        index = self._frame
        self._frame += 1
        jitter = self.noise.jitter() if cfg.noise else 0.0
        self._next_t = self._frame / cfg.rate_hz + jitter
        dropped = cfg.noise and not self._prev_dropped and self.noise.drop()
        self._prev_dropped = dropped
        if cfg.closed_loop:
            # Gain or give up lead slowly, so that plan time always runs forwards.
            step = cfg.lead_rate / cfg.rate_hz
            self._lead += float(np.clip(self._lead_target - self._lead, -step, step))
        tau = t + self._lead

        q_plan, phase, demo = self.intended(tau)
        if demo >= 1 and demo != self._last_demo:
            self.forget_before(demo - 1)  # kept: this one and the one before (lagging feedback)
        q_cmd = np.clip(q_plan + self.correction(t), self.lo, self.hi)
        true_base = self.skeleton(q_cmd)
        hand = true_base[self.hand_joint]
        grasping = phase in GRASPING_PHASES
        self._update_block(demo, tau, hand, grasping)
        self._update_truth(demo, t, tau, hand, phase)
        true_kinect = self.to_kinect(true_base)
        if cfg.noise:
            positions, states = self.noise.apply(true_kinect)
        else:
            positions, states = true_kinect.copy(), np.full(N_JOINTS, TRACKED, np.uint8)
        return TeacherFrame(
            index=index, t=t, plan_time=tau, dropped=dropped, positions=positions,
            states=states, true_kinect=true_kinect, true_base=true_base, hand_base=hand.copy(),
            hand_kinect=true_kinect[self.hand_joint].copy(), block_base=self._block.copy(),
            block_kinect=self.to_kinect(self._block), grasping=grasping, phase=phase, demo=demo,
            q_command=np.concatenate([q_cmd, self.wrist]),
            q_intended=np.concatenate([q_plan, self.wrist]),
            robot_hand_intended=self.intended_hand(t))

    def _wrist_flex(self, demo: int, t: float, hand: np.ndarray) -> np.ndarray:
        """How far the wrist has moved the held block from the grip taken at the grasp: over
        the carry it turns the block smoothly from there to sitting exactly on the target
        (the nominal place pose's mismatch, planned once per demonstration)."""
        if demo < 0:
            return np.zeros(3)
        plan, start = self.plan(demo), self.demo_start(demo)
        if plan.place_flex is None:
            return np.zeros(3)
        frac = (t - start - plan.events["lift"]) / (plan.events["placed"] - plan.events["lift"])
        return plan.place_flex * float(_min_jerk(np.array(frac)))

    def _update_block(self, demo: int, t: float, hand: np.ndarray, grasping: bool) -> None:
        if demo >= 0 and demo != self._block_demo:
            # A new demonstration: the person has put the block back at its start.
            self._block_demo = demo
            self._block = self.plan(demo).block_start.copy()
        elif self._block_demo < 0:
            self._block = self.plan(0).block_start.copy() if self.demos else (
                self._block_from_hand(self.hand_of(self.q_rest)))
        if grasping and not self._was_grasping:
            self._block_rel = self._block - hand  # the grip as the hand closed
        if grasping:
            self._block = hand + self._block_rel + self._wrist_flex(demo, t, hand)
        self._was_grasping = grasping

    def _update_truth(self, demo: int, t: float, tau: float, hand: np.ndarray,
                      phase: Phase) -> None:
        """Record what happens, in the person's time: phase changes happen at their plan time
        minus the lead in force (exact, not rounded to frames)."""
        last_demo, last_phase = self._last_demo, self._last_phase
        self._last_demo, self._last_phase = demo, phase
        lead = tau - t
        if demo < 0:
            return
        plan, start = self.plan(demo), self.demo_start(demo)
        if demo >= len(self.truth):
            self.truth.append(DemoTruth(demo, start - lead, block_start=plan.block_start.copy()))
        truth = self.truth[demo]
        truth.t_end = start + plan.duration - lead
        if phase != last_phase or demo != last_demo:
            event = {"grasp": "grasp", "carry": "lift", "hold": "placed",
                     "release": "release"}.get(phase)
            if event is not None and math.isnan(getattr(truth, event)):
                setattr(truth, event, start + plan.events[event] - lead)
        near = float(np.linalg.norm(hand - self._block)) < self.config.contact_distance
        if near and math.isnan(truth.contact) and phase in ("approach", "descend", "grasp"):
            truth.contact = t
        if phase in ("hold", "release") and np.isnan(truth.block_placed).all():
            truth.block_placed = self._block.copy()

    def frames(self, until: float | None = None) -> list[TeacherFrame]:
        """Step until the person has finished the last demonstration (or teacher time
        ``until``)."""
        out = []
        while (self._next_t < until) if until is not None else not self.finished:
            out.append(self.step())
        return out


class _KinectNoise:
    """Per-joint white noise, inferred episodes (a Markov chain per joint), lost hands, drops."""

    def __init__(self, cfg: TeacherConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.sigma = np.array([NOISE_RESIDUAL_MM[n] for n in KINECT_JOINTS]) * 1e-3 \
            / SG_RESIDUAL_FACTOR * cfg.noise_scale
        rate = np.array([INFERRED_RATE.get(n, 0.0) for n in KINECT_JOINTS])
        self.p_exit = 1.0 / INFERRED_EPISODE_FRAMES
        # Stationary share r of a two-state chain: p_enter = r p_exit / (1 - r).
        self.p_enter = rate * self.p_exit / (1.0 - rate)
        self.inferred = np.zeros(N_JOINTS, dtype=bool)
        self.offset = np.zeros((N_JOINTS, 3))
        self.hands = np.array([J["HandLeft"], J["HandRight"]])

    def jitter(self) -> float:
        return float(np.clip(self.rng.normal(0.0, STAMP_JITTER_S), -3 * STAMP_JITTER_S,
                             3 * STAMP_JITTER_S))

    def drop(self) -> bool:
        return bool(self.rng.random() < self.cfg.drop_rate)

    def apply(self, true_kinect: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rng = self.rng
        u = rng.random(N_JOINTS)
        start = ~self.inferred & (u < self.p_enter)
        stop = self.inferred & (u < self.p_exit)
        self.inferred = (self.inferred | start) & ~stop
        self.offset[start] = rng.normal(0.0, 1.0, (int(start.sum()), 3)) \
            * (INFERRED_OFFSET_GAIN * self.sigma[start])[:, None]
        gain = np.where(self.inferred, INFERRED_NOISE_GAIN, 1.0)
        noise = rng.normal(0.0, 1.0, (N_JOINTS, 3)) * (self.sigma * gain)[:, None]
        pos = true_kinect + noise + np.where(self.inferred[:, None], self.offset, 0.0)
        states = np.where(self.inferred, INFERRED, TRACKED).astype(np.uint8)
        lost = rng.random(2) < self.cfg.lost_rate
        for j in self.hands[lost]:
            states[j] = NOT_TRACKED
            pos[j] = np.nan
        return pos, states


def round_trip_error(teacher: Teacher, frames: list[TeacherFrame],
                     use_noisy: bool = False) -> np.ndarray:
    """|mapped - commanded| (rad) of S0, S1, E0, E1 for each frame (NaN where not mapped):
    the teacher's inversion checked by running the mapper on what it emits."""
    pos = np.stack([f.positions if use_noisy else f.true_kinect for f in frames])
    st = np.stack([f.states for f in frames]) if use_noisy else None
    res = map_batch(pos, st, teacher.config.mapper)
    k = ARMS.index(teacher.arm)
    mapped = res.angles[:, k, :4]
    want = np.stack([f.q_command[:4] for f in frames])
    return np.abs(mapped - want)
