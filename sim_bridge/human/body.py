"""The person's body: segment lengths measured on real Kinect v2 recordings, human joint
limits from the biomechanics literature, a seeded population of people (sizes and habits) and
the trunk of a person standing, bowing and bending the knees (see docs/human_teacher.md).

Run ``python -m sim_bridge.human.body`` to print the measured table."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from protocol.baxter import ARMS
from protocol.kinect import JOINT_INDEX, N_JOINTS, TRACKED
from protocol.kinect_csv import KinectRecording, read_kinect_csv, shared_data_dir

J = JOINT_INDEX

# Segment name -> the joint pairs whose distance it is (both sides pooled where there are two).
SEGMENTS: dict[str, tuple[tuple[str, str], ...]] = {
    "shoulder_width": (("ShoulderLeft", "ShoulderRight"),),
    "upper_arm": (("ShoulderLeft", "ElbowLeft"), ("ShoulderRight", "ElbowRight")),
    "forearm": (("ElbowLeft", "WristLeft"), ("ElbowRight", "WristRight")),
    "hand": (("WristLeft", "HandLeft"), ("WristRight", "HandRight")),
    "hand_tip": (("HandLeft", "HandTipLeft"), ("HandRight", "HandTipRight")),
    "torso": (("SpineBase", "SpineShoulder"),),
    "lower_spine": (("SpineBase", "SpineMid"),),
    "neck": (("SpineShoulder", "Neck"),),
    "head": (("Neck", "Head"),),
    "hip_width": (("HipLeft", "HipRight"),),
    "thigh": (("HipLeft", "KneeLeft"), ("HipRight", "KneeRight")),
    "shank": (("KneeLeft", "AnkleLeft"), ("KneeRight", "AnkleRight")),
    "foot": (("AnkleLeft", "FootLeft"), ("AnkleRight", "FootRight")),
}


@dataclass(frozen=True)
class SegmentStats:
    """One segment's length over tracked frames (m): median and quartiles, pooled over the
    recordings, and per recording (name -> (median, IQR))."""

    name: str
    median: float
    q25: float
    q75: float
    frames: int
    per_recording: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def iqr(self) -> float:
        return self.q75 - self.q25

    @property
    def relative_sd(self) -> float:
        """Spread as a fraction of the median: IQR / 1.349 (the IQR of a normal) / median."""
        return self.iqr / 1.349 / self.median


def _lengths(rec: KinectRecording, pairs: Iterable[tuple[str, str]]) -> np.ndarray:
    """Distances of the joint pairs over the frames where both joints are TRACKED."""
    out = []
    for a, b in pairs:
        ok = (rec.states[:, J[a]] == TRACKED) & (rec.states[:, J[b]] == TRACKED)
        d = rec.positions[ok, J[a]] - rec.positions[ok, J[b]]
        out.append(np.sqrt((d * d).sum(axis=1)))
    return np.concatenate(out) if out else np.zeros(0)


def measure_segments(recordings: Iterable[KinectRecording]) -> dict[str, SegmentStats]:
    """Segment lengths (:data:`SEGMENTS`) measured on ``recordings``, TRACKED joints only."""
    recs = list(recordings)
    if not recs:
        raise ValueError("measure_segments needs at least one recording")
    table = {}
    for name, pairs in SEGMENTS.items():
        per, pooled = {}, []
        for rec in recs:
            d = _lengths(rec, pairs)
            if d.size:
                q25, q50, q75 = np.percentile(d, [25, 50, 75])
                per[rec.source] = (float(q50), float(q75 - q25))
                pooled.append(d)
        if not pooled:
            raise ValueError(f"no recording has both joints of {name} tracked")
        d = np.concatenate(pooled)
        q25, q50, q75 = np.percentile(d, [25, 50, 75])
        table[name] = SegmentStats(name, float(q50), float(q25), float(q75), int(d.size), per)
    return table


def load_recordings() -> list[KinectRecording] | None:
    """The six kinect-gestures recordings, or None when the shared data is absent."""
    base = shared_data_dir()
    return None if base is None else [read_kinect_csv(p) for p in sorted(base.glob("*.csv"))]


# Median and IQR (m) of measure_segments() on the six kinect-gestures recordings (kept here so
# the teacher works without the data; tests/unit/test_human_teacher.py re-measures and
# compares). The Kinect's joints sit inside the body, so its "upper arm" is shorter than an
# anthropometric one: the teacher builds Kinect skeletons, so it uses the Kinect's lengths.
MEASURED: dict[str, tuple[float, float]] = {
    "shoulder_width": (0.346, 0.011), "upper_arm": (0.238, 0.032), "forearm": (0.220, 0.005),
    "hand": (0.058, 0.027), "hand_tip": (0.079, 0.021), "torso": (0.527, 0.012),
    "lower_spine": (0.303, 0.007), "neck": (0.073, 0.002), "head": (0.138, 0.006),
    "hip_width": (0.155, 0.005), "thigh": (0.324, 0.029), "shank": (0.350, 0.023),
    "foot": (0.099, 0.019),
}
SHOULDER_DROP = 0.04  # m, shoulders below SpineShoulder along the spine (measured 0.01-0.06)
ANKLE_HEIGHT = 0.08  # m, ankle joint above the floor (Kinect AnkleX)
# Stature varies with a coefficient of variation of about 4 % in an adult population (e.g.
# NCD-RisC 2016; ANSUR II); segment proportions vary less. Sizes: scale x proportion.
STATURE_CV = 0.04
PROPORTION_CV_MAX = 0.03  # a proportion never varies more than this (the IQR also holds noise)


# --------------------------------------------------------------------------- joint limits
@dataclass(frozen=True)
class JointLimits:
    """Human arm joint ranges (rad), signs for either arm as seen from that arm's side.

    Shoulder: flexion (+, forward) / extension (-); abduction (+, out to the side) / adduction
    (-, across the body, with the arm in front); internal (+, forearm towards the belly) /
    external (-) rotation, zero with the arm hanging and the forearm pointing forward.
    Elbow flexion 0 (straight) to 145 deg. Wrist flexion (+, palm side) / extension and ulnar
    (+) / radial deviation. AAOS 1965 (Greene & Heckman 1994) and Soucie et al. 2011 report
    flexion 180 / extension 60, abduction 180, internal 70 / external 90, elbow 0-145/150,
    wrist flexion 80 / extension 70, ulnar 30 / radial 20 deg; horizontal adduction across the
    body is limited by the chest (about 40-50 deg past the midline)."""

    flexion: tuple[float, float] = (math.radians(-60), math.radians(180))
    abduction: tuple[float, float] = (math.radians(-45), math.radians(180))
    rotation: tuple[float, float] = (math.radians(-90), math.radians(70))
    elbow: tuple[float, float] = (0.0, math.radians(145))
    wrist_flexion: tuple[float, float] = (math.radians(-70), math.radians(80))
    wrist_deviation: tuple[float, float] = (math.radians(-20), math.radians(30))

    def violations(self, angles: Mapping[str, float], tol: float = 1e-9) -> list[str]:
        """Names of the joints in ``angles`` (field name -> rad) outside their range."""
        return [k for k, v in angles.items()
                if not getattr(self, k)[0] - tol <= v <= getattr(self, k)[1] + tol]


HUMAN_LIMITS = JointLimits()

# The pace of a person showing a robot how (median, low, high): a factor on the Fitts
# durations' speed, so 0.65 makes every movement about 1.5x as long as everyday reaching.
# My choice, measured against the robot: at everyday pace the mapped joints of a carry
# exceed Baxter's 2 rad/s in about half the demonstrations (docs/human_teacher.md).
TEACHING_PACE = (0.65, 0.55, 0.75)


# --------------------------------------------------------------------------- the population
@dataclass(frozen=True)
class Person:
    """One teacher: segment lengths (m, :data:`SEGMENTS` names) and habits.

    ``arm`` is the demonstrating (task) arm. ``swivel`` is the preferred elbow swivel (rad,
    out from the lowest elbow position for that hand position); ``stance_offset`` (back, side
    in m) moves where the person stands from the nominal place; ``bow`` (rad) is the trunk
    pitch they keep anyway; ``speed`` divides every movement time; ``knee_bend`` (m) is how
    far the hips drop while bowing; ``pauses`` (grasp, release) are the seconds they hold
    still; ``motor_noise`` (s) scales the signal-dependent noise (m per m/s of hand speed);
    ``reaction`` (s) is their delay in seeing the robot; ``pace`` (<= 1) is how much slower
    than their everyday reaching they move when they show a robot how (it multiplies
    ``speed``: people teaching a robot move slowly and deliberately)."""

    segments: dict[str, float]
    arm: str = "right"
    swivel: float = math.radians(30)
    stance_offset: tuple[float, float] = (0.0, 0.0)
    bow: float = math.radians(8)
    speed: float = 1.0
    knee_bend: float = 0.04
    pauses: tuple[float, float] = (0.45, 0.45)
    motor_noise: float = 0.012
    reaction: float = 0.2
    seed: int | None = None
    pace: float = TEACHING_PACE[0]

    def __post_init__(self) -> None:
        if self.arm not in ARMS:
            raise ValueError(f"arm must be one of {ARMS}, got {self.arm!r}")
        missing = set(SEGMENTS) - set(self.segments)
        if missing:
            raise ValueError(f"segments lacks {sorted(missing)}")
        bad = {k: v for k, v in self.segments.items() if not (math.isfinite(v) and v > 0)}
        if bad:
            raise ValueError(f"segment lengths must be positive, got {bad}")
        if not 0.3 <= self.speed <= 3.0:
            raise ValueError(f"speed must be a human factor in [0.3, 3], got {self.speed}")
        if not 0.2 <= self.pace <= 1.0:
            raise ValueError(f"pace must be a teaching slow-down in [0.2, 1], got {self.pace}")

    @classmethod
    def nominal(cls, arm: str = "right") -> Person:
        """The measured median person with median habits."""
        return cls({k: v[0] for k, v in MEASURED.items()}, arm)

    @classmethod
    def sample(cls, rng: np.random.Generator, arm: str = "right") -> Person:
        """A person drawn from the population: an overall size (stature CV), per-segment
        proportions (the measured spread, at most :data:`PROPORTION_CV_MAX`), and habits."""
        scale = float(np.clip(rng.normal(1.0, STATURE_CV), 0.88, 1.12))
        segments = {}
        for name, (median, iqr) in MEASURED.items():
            cv = min(iqr / 1.349 / median, PROPORTION_CV_MAX)
            segments[name] = median * scale * float(np.clip(rng.normal(1.0, cv), 1 - 2 * cv,
                                                            1 + 2 * cv))
        u = rng.random(8)
        return cls(
            segments, arm,
            swivel=math.radians(20 + 20 * u[0]),  # natural elbow-down posture, 20-40 deg out
            stance_offset=(float(-0.05 + 0.10 * u[1]), float(-0.06 + 0.12 * u[2])),
            bow=math.radians(3 + 10 * u[3]),
            speed=float(0.8 + 0.45 * u[4]),
            knee_bend=float(0.02 + 0.05 * u[5]),
            pauses=(float(0.3 + 0.3 * u[6]), float(0.3 + 0.3 * u[7])),
            motor_noise=float(rng.uniform(0.008, 0.016)),
            reaction=float(rng.uniform(0.15, 0.25)),
            seed=int(rng.integers(2**31)),
            pace=float(rng.uniform(*TEACHING_PACE[1:])))  # drawn last: the rest as before

    def with_habits(self, **changes: object) -> Person:
        """This person with some habits changed (how the person adapts)."""
        return replace(self, **changes)

    @property
    def arm_length(self) -> float:
        """Shoulder to the Kinect's hand joint, arm straight (m)."""
        s = self.segments
        return s["upper_arm"] + s["forearm"] + s["hand"]

    @property
    def hip_height(self) -> float:
        """SpineBase above the floor standing straight (m; the Kinect's hips sit at its level)."""
        return ANKLE_HEIGHT * self.segments["shank"] / MEASURED["shank"][0] \
            + self.segments["shank"] + self.segments["thigh"]


# --------------------------------------------------------------------------- the trunk
@dataclass(frozen=True)
class Stance:
    """Where and how the person stands: pelvis at ``xy`` (base), facing ``yaw``, the trunk
    pitched forward ``bow`` rad at the hips, the hips ``knee_bend`` m lower."""

    xy: tuple[float, float]
    yaw: float
    bow: float
    knee_bend: float
    floor_z: float

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forward, left, up of the person in the base frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0])


ARM_CHAIN = {side: tuple(J[f"{n}{side.capitalize()}"] for n in
                         ("Shoulder", "Elbow", "Wrist", "Hand", "HandTip", "Thumb"))
             for side in ARMS}


def trunk(person: Person, stance: Stance) -> np.ndarray:
    """(25, 3) base-frame joints of everything but the arms' elbows and below (those NaN):
    legs, hips, spine, neck, head and both shoulders."""
    s = person.segments
    f, left, up = stance.axes
    base = np.array([stance.xy[0], stance.xy[1], stance.floor_z])
    out = np.full((N_JOINTS, 3), np.nan)

    def put(name: str, fwd: float, lat: float, z: float) -> None:
        out[J[name]] = base + fwd * f + lat * left + z * up

    hip_z = person.hip_height - stance.knee_bend
    ankle_z = person.hip_height - s["shank"] - s["thigh"]
    # Bent knees: the knee goes forward, halfway up, so that the legs keep their lengths.
    leg = (s["thigh"] + s["shank"]) / 2
    knee_fwd = math.sqrt(max(0.0, leg ** 2 - ((hip_z - ankle_z) / 2) ** 2))
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        lat = sign * s["hip_width"] / 2
        put(f"Hip{side}", 0.0, lat, hip_z)
        put(f"Knee{side}", knee_fwd, lat, (hip_z + ankle_z) / 2)
        put(f"Ankle{side}", 0.0, lat, ankle_z)
        put(f"Foot{side}", s["foot"], lat * 1.1, ankle_z - 0.05)
    put("SpineBase", 0.0, 0.0, hip_z)
    # Upper body: straight up the spine, pitched forward by the bow about the hips.
    cb, sb = math.cos(stance.bow), math.sin(stance.bow)
    spine = cb * up + sb * f
    forward = cb * f - sb * up
    pelvis = out[J["SpineBase"]]
    out[J["SpineMid"]] = pelvis + s["lower_spine"] * spine
    ss = pelvis + s["torso"] * spine
    out[J["SpineShoulder"]] = ss
    out[J["Neck"]] = ss + s["neck"] * spine
    out[J["Head"]] = ss + (s["neck"] + s["head"]) * spine + 0.01 * forward
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        out[J[f"Shoulder{side}"]] = ss + sign * s["shoulder_width"] / 2 * left \
            - SHOULDER_DROP * spine
    return out


def trunk_frame(stance: Stance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward, left, up of the (bowed) upper body, base frame: the shoulder's reference."""
    f, left, up = stance.axes
    cb, sb = math.cos(stance.bow), math.sin(stance.bow)
    return cb * f - sb * up, left, cb * up + sb * f


def shoulder_of(person: Person, stance: Stance, side: str) -> np.ndarray:
    """The ``side`` shoulder (base frame) for this stance (cheaper than the whole trunk)."""
    s = person.segments
    f, left, up = stance.axes
    fwd, _, spine = trunk_frame(stance)
    pelvis = np.array([stance.xy[0], stance.xy[1], stance.floor_z]) \
        + (person.hip_height - stance.knee_bend) * up
    sign = 1.0 if side == "left" else -1.0
    return pelvis + s["torso"] * spine + sign * s["shoulder_width"] / 2 * left \
        - SHOULDER_DROP * spine


def print_table() -> int:
    """Print the measured segment table (for docs/human_teacher.md)."""
    recs = load_recordings()
    if recs is None:
        print("no shared data (protocol.kinect_csv.shared_data_dir() is None)")
        return 1
    table = measure_segments(recs)
    names = [r.source.rsplit("/", 1)[-1].split("_")[0] for r in recs]
    print("| segment | median (mm) | IQR (mm) | frames | " + " | ".join(names) + " |")
    print("|---|---|---|---|" + "---|" * len(names))
    for st in table.values():
        cells = [f"{st.per_recording[r.source][0] * 1e3:.0f} ({st.per_recording[r.source][1] * 1e3:.0f})"
                 if r.source in st.per_recording else "-" for r in recs]
        print(f"| {st.name} | {st.median * 1e3:.0f} | {st.iqr * 1e3:.0f} | {st.frames} | "
              + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(print_table())
