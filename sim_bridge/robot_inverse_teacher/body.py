"""The person's body: a Kinect v2 skeleton of human proportions whose arm shows the robot's
arm angles through the skeleton-joint mapping inverted (thesis eq. 4.1-4.10), and where the
person stands and how far they bow so that their hand reaches the blocks on the table.

The inversion is analytic: with d the body axis (Head -> SpineMid) and L the shoulder line,
the upper arm u makes the angle pi/2 - S1 with d, at azimuth pi/4 - S0 from straight ahead
towards the arm's own side (so that n1 = u x d makes that angle with L); the forearm makes the
angle E1 with u at the roll E0 - pi/2 about u measured from n1 (so that angle(n1, u x forearm)
= E0, on the branch the signed mapper calls positive). The left arm is the mirror image. The
noise-free skeleton maps back exactly (unit-tested against ``map_batch``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.baxter import ARMS
from protocol.kinect import JOINT_INDEX, N_JOINTS
from sim_bridge.robot_inverse_teacher.config import TeacherConfig
from sim_bridge.teach_scene import BLOCK_HALF_HEIGHT

J = JOINT_INDEX

_ARM_JOINTS = {
    side: tuple(J[f"{n}{side.capitalize()}"] for n in ("Shoulder", "Elbow", "Wrist", "Hand",
                                                        "HandTip", "Thumb"))
    for side in ARMS
}
# Mirroring maps the other arm with S0 and E0 negated; so does Baxter's left arm.
MIRROR_ANGLES = np.array([-1.0, 1.0, -1.0, 1.0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / math.sqrt(float(v @ v))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~20 us on these; this ~2)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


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



class Person:
    """The demonstrating person: ``body`` with its ``human_arm`` showing the robot ``arm``'s
    angles, holding the block ``block_offset`` from the hand (forward, inward, up)."""

    def __init__(self, body: Body, arm: str, human_arm: str,
                 block_offset: tuple[float, float, float], q_any: np.ndarray) -> None:
        self.body = body
        self.arm = arm
        self.human_arm = human_arm
        self.block_offset = block_offset
        # Trunk and idle arm never move: computed once (with the arm at any posture ``q_any``,
        # replaced frame by frame).
        self.trunk = body.skeleton(human_arm, q_any)

    def human_angles(self, q4: np.ndarray) -> np.ndarray:
        """Angles the human arm must show: mirroring maps the other arm with S0, E0 negated."""
        return human_angles(q4, self.arm, self.human_arm)

    def skeleton(self, q4: np.ndarray) -> np.ndarray:
        """Noise-free (25, 3) base-frame skeleton whose mapping gives ``q4`` on the robot arm."""
        return self.body.skeleton(self.human_arm, self.human_angles(q4), self.trunk)

    def hand_of(self, q4: np.ndarray) -> np.ndarray:
        """The person's hand joint (base) for robot arm angles ``q4``."""
        return self.body.arm_points(self.trunk, self.human_arm, self.human_angles(q4))[3]

    def block_from_hand(self, hand: np.ndarray) -> np.ndarray:
        """Centre of a block held in ``hand`` (beside the fist, so a camera sees it)."""
        return held_block(self.body, self.human_arm, self.block_offset, hand)


def human_angles(q4: np.ndarray, arm: str, human_arm: str) -> np.ndarray:
    """Angles the ``human_arm`` must show for robot ``arm`` angles ``q4`` (same arm: as they are)."""
    if human_arm == arm:
        return q4
    return q4 * MIRROR_ANGLES


def held_block(body: Body, human_arm: str, block_offset: tuple[float, float, float],
               hand: np.ndarray) -> np.ndarray:
    """Centre of the block held ``block_offset`` (forward, inward, up) from ``hand``."""
    f, left, up = body.axes
    fwd, inward, rise = block_offset
    # Inward: towards the body's midline, i.e. to the left of a right hand.
    side = 1.0 if human_arm == "right" else -1.0
    return hand + fwd * f + side * inward * left + rise * up


def stand(cfg: TeacherConfig, arm: str, human_arm: str, q_grasp: np.ndarray,
          q_place: np.ndarray) -> Body:
    """Where and how the person stands: bowing just enough that at the grasp pose their
    hand holds a block resting on the table (the hand is on the block when the segmenter
    looks for it), standing so that at the place pose the block is above the target. The
    mapping does not preserve heights, so at the place the block is a centimetre or two
    off the stacked height; the wrist takes that up during the carry (see ``Teacher.step``)."""
    scale = cfg.person_height / 1.75
    want_z = cfg.table_z + BLOCK_HALF_HEIGHT

    def body(lean: float, stance: tuple[float, float] = (0.0, 0.0)) -> Body:
        return Body(stance, cfg.facing_yaw, lean, cfg.knee_bend, scale, cfg.floor_z)

    def block_at(q: np.ndarray, b: Body) -> np.ndarray:
        hand = b.arm_points(b.trunk(), human_arm, human_angles(q, arm, human_arm))[3]
        return held_block(b, human_arm, cfg.block_offset, hand)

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
