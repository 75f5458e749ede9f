"""A human arm: forward kinematics from a 3-DOF shoulder, the elbow and the wrist, and the
analytic inverse a person "uses": for a wrist position the elbow lies on a circle, and where
on it (the swivel angle) is the person's habit, moved only as far as the joint limits ask.

Angles are those of :class:`~sim_bridge.human.body.JointLimits`, in the upper body's frame
(forward, left, up of the bowed trunk, :func:`~sim_bridge.human.body.trunk_frame`). The
shoulder's zero is the arm hanging with the forearm pointing forward; a shoulder posture is
the rotation that carries "down" to the upper arm along the shortest way (so there is no
gimbal lock except with the arm straight up), then flexion/abduction name where it points and
rotation turns the arm about itself."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.human.body import HUMAN_LIMITS, JointLimits


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 1e-12:
        raise ValueError("zero-length direction")
    return v / n


def _rotate_down_to(u: np.ndarray, down: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` turned by the shortest rotation that takes ``down`` to the unit vector ``u``."""
    axis = np.cross(down, u)
    s, c = float(np.linalg.norm(axis)), float(down @ u)
    if s < 1e-12:
        if c > 0:
            return v.copy()
        raise ValueError("the upper arm points straight up: shoulder rotation is undefined")
    k = axis / s
    return v * c + np.cross(k, v) * s + k * float(k @ v) * (1 - c)


@dataclass(frozen=True)
class ArmFrame:
    """The axes an arm's angles are measured in (base frame, unit vectors): the trunk's
    ``forward`` and ``up``, and ``inward`` (towards the body's midline from this arm)."""

    forward: np.ndarray
    inward: np.ndarray
    up: np.ndarray

    @classmethod
    def of(cls, forward: np.ndarray, left: np.ndarray, up: np.ndarray, side: str) -> ArmFrame:
        return cls(forward, left if side == "right" else -left, up)


@dataclass(frozen=True)
class ArmAngles:
    """Shoulder flexion, abduction, rotation; elbow flexion; wrist flexion, deviation (rad)."""

    flexion: float
    abduction: float
    rotation: float
    elbow: float
    wrist_flexion: float = 0.0
    wrist_deviation: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)

    def violations(self, limits: JointLimits = HUMAN_LIMITS) -> list[str]:
        return limits.violations(self.as_dict())


@dataclass(frozen=True)
class ArmLengths:
    upper_arm: float
    forearm: float
    hand: float
    hand_tip: float

    @classmethod
    def of(cls, segments: dict[str, float]) -> ArmLengths:
        return cls(segments["upper_arm"], segments["forearm"], segments["hand"],
                   segments["hand_tip"])


def _bases(frame: ArmFrame, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The forearm's zero direction and its internal-rotation direction, both normal to u."""
    down = -frame.up
    a = _rotate_down_to(u, down, frame.forward)
    b = _rotate_down_to(u, down, frame.inward)
    return a, b


def forward_kinematics(shoulder: np.ndarray, frame: ArmFrame, lengths: ArmLengths,
                       q: ArmAngles) -> np.ndarray:
    """(6, 3) shoulder, elbow, wrist, hand, hand tip and thumb (base frame) for angles ``q``."""
    f, inward, up = frame.forward, frame.inward, frame.up
    out = -inward
    # Flexion turns "down" forward, abduction then lifts the arm out to the side.
    ca, sa = math.cos(q.abduction), math.sin(q.abduction)
    u = ca * (math.cos(q.flexion) * -up + math.sin(q.flexion) * f) + sa * out
    a, b = _bases(frame, u)
    # The elbow bends the forearm from u towards the rotated zero direction.
    plane = math.cos(q.rotation) * a + math.sin(q.rotation) * b
    w = math.cos(q.elbow) * u + math.sin(q.elbow) * plane
    elbow = shoulder + lengths.upper_arm * u
    wrist = elbow + lengths.forearm * w
    # The wrist turns the hand about the forearm's frame: flexion towards the palm (the
    # elbow's bending side, "plane" turned on with the forearm), deviation sideways.
    palm = _unit(plane - (plane @ w) * w) if q.elbow > 1e-6 else plane
    side = np.cross(w, palm)
    h = math.cos(q.wrist_deviation) * (math.cos(q.wrist_flexion) * w
                                        + math.sin(q.wrist_flexion) * palm) \
        + math.sin(q.wrist_deviation) * side
    hand = wrist + lengths.hand * h
    tip = hand + lengths.hand_tip * _unit(h + 0.3 * palm)  # the fingers curl a little
    thumb = hand + 0.6 * lengths.hand_tip * _unit(h + side)
    return np.stack([shoulder, elbow, wrist, hand, tip, thumb])


@dataclass(frozen=True)
class ArmSolution:
    """A posture for a hand position: the angles, the joints, the swivel used (rad), how far
    the hand target was out of reach (m, 0 when reached) and what limited the choice."""

    angles: ArmAngles
    points: np.ndarray  # (6, 3) as forward_kinematics
    swivel: float
    shortfall: float
    note: str = ""


def angles_of(frame: ArmFrame, elbow_dir: np.ndarray, fore_dir: np.ndarray,
              hand_dir: np.ndarray) -> ArmAngles:
    """The angles of an arm whose upper arm, forearm and hand point along the unit vectors."""
    f, inward, up = frame.forward, frame.inward, frame.up
    u, w = elbow_dir, fore_dir
    abduction = math.asin(max(-1.0, min(1.0, float(u @ -inward))))
    flexion = math.atan2(float(u @ f), float(u @ -up))
    a, b = _bases(frame, u)
    perp = w - (w @ u) * u
    elbow = math.atan2(float(np.linalg.norm(perp)), float(w @ u))
    rotation = math.atan2(float(perp @ b), float(perp @ a)) if elbow > 1e-6 else 0.0
    plane = math.cos(rotation) * a + math.sin(rotation) * b
    palm = _unit(plane - (plane @ w) * w) if elbow > 1e-6 else plane
    side = np.cross(w, palm)
    wrist_flexion = math.atan2(float(hand_dir @ palm), float(hand_dir @ w))
    wrist_deviation = math.asin(max(-1.0, min(1.0, float(hand_dir @ side))))
    return ArmAngles(flexion, abduction, rotation, elbow, wrist_flexion, wrist_deviation)


def clip_angles(q: ArmAngles, limits: JointLimits = HUMAN_LIMITS) -> ArmAngles:
    d = {k: float(np.clip(v, *getattr(limits, k))) for k, v in q.as_dict().items()}
    return ArmAngles(**d)


def solve_arm(shoulder: np.ndarray, frame: ArmFrame, lengths: ArmLengths, hand: np.ndarray,
              hand_dir: np.ndarray, swivel: float, limits: JointLimits = HUMAN_LIMITS,
              ) -> ArmSolution:
    """The person's posture with the Kinect hand joint at ``hand`` and the hand pointing along
    ``hand_dir``: the wrist goes ``hand`` length behind, the elbow on its circle at the
    ``swivel`` angle (rad, 0 = lowest, + = out to the side), moved to the nearest swivel that
    keeps every joint in ``limits`` if that one does not. A hand beyond reach is approached
    along the shoulder-hand line (``shortfall`` says by how much, ``note`` why)."""
    hand_dir = _unit(np.asarray(hand_dir, dtype=float))
    wrist = np.asarray(hand, dtype=float) - lengths.hand * hand_dir
    l1, l2 = lengths.upper_arm, lengths.forearm
    v = wrist - shoulder
    d = float(np.linalg.norm(v))
    n = _unit(v)
    reach_max = (l1 + l2) * 0.999  # never locked straight: the mapper needs a bent elbow
    reach_min = abs(l1 - l2) * 1.001 + 1e-3
    shortfall, note = 0.0, ""
    if d > reach_max:
        shortfall, note = d - reach_max, f"out of reach by {d - reach_max:.3f} m"
        d = reach_max
    elif d < reach_min:
        note = "too close to the shoulder"
        d = reach_min
    cos_a = (l1 * l1 + d * d - l2 * l2) / (2 * l1 * d)
    centre_dist = l1 * cos_a
    radius = l1 * math.sqrt(max(0.0, 1 - cos_a * cos_a))
    down = -frame.up - float(-frame.up @ n) * n
    if float(np.linalg.norm(down)) < 1e-6:  # wrist straight below: "lowest" is undefined
        down = frame.forward - float(frame.forward @ n) * n
    a0 = _unit(down)
    b0 = np.cross(n, a0)
    if float(b0 @ -frame.inward) < 0:  # + swivel lifts the elbow out to this arm's side
        b0 = -b0
    wrist = shoulder + d * n

    def pose(phi: float) -> tuple[ArmAngles, np.ndarray]:
        elbow = shoulder + centre_dist * n + radius * (math.cos(phi) * a0 + math.sin(phi) * b0)
        q = angles_of(frame, _unit(elbow - shoulder), _unit(wrist - elbow), hand_dir)
        return q, elbow

    def arm_violations(q: ArmAngles) -> list[str]:
        # The elbow moves for the shoulder and the elbow only: a wrist at its limit just stops
        # there (the hand points a little otherwise). Moving the elbow for the wrist makes the
        # nearest allowed swivel flip from one side to the other within a frame, which no
        # arm does.
        return [k for k in q.violations(limits) if not k.startswith("wrist")]

    best = None
    for k in range(0, 37):  # the habit first, then +-5 deg steps out to +-90 deg
        phi = swivel + math.radians(5 * ((k + 1) // 2)) * (1 if k % 2 else -1)
        q, _ = pose(phi)
        if not arm_violations(q):
            best = (phi, q)
            break
    if best is None:
        q, _ = pose(swivel)
        note = (note + "; " if note else "") + "joint limits: clipped " + ",".join(q.violations(limits))
        best = (swivel, clip_angles(q, limits))
    elif best[0] != swivel:
        note = (note + "; " if note else "") + \
            f"swivel moved {math.degrees(best[0] - swivel):+.0f} deg for the joint limits"
    phi, q = best
    wrist = q.violations(limits)
    if wrist:
        note = (note + "; " if note else "") + f"{','.join(wrist)} at the limit"
        q = clip_angles(q, limits)
    points = forward_kinematics(shoulder, frame, lengths, q)
    return ArmSolution(q, points, phi, shortfall, note)
