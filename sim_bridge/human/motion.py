"""Human motion in the person's space: the hand's path and timing for one demonstration
(reach, grasp pause, lift, carry over an arc, set down, release pause, withdraw), each
movement a minimum-jerk profile (Flash & Hogan 1985: bell-shaped speed) lasting as Fitts' law
says, with signal-dependent motor noise (Harris & Wolpert 1998), and the trunk's bow and the
stance a person takes for the hand positions. Pure geometry and time; no robot."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sim_bridge.human.body import Person, Stance, shoulder_of
from sim_bridge.teach_scene import Wall

Phase = Literal["idle", "approach", "grasp", "carry", "hold", "release", "withdraw", "rest"]
GRASPING_PHASES: tuple[Phase, ...] = ("grasp", "carry", "hold")

# Fitts' law T = a + b log2(2D/W) (Fitts 1954). Reported intercepts for arm movements lie in
# about 0-0.4 s and slopes in 0.07-0.3 s/bit (MacKenzie 1992's review of Fitts' law studies);
# these give a 0.3 m reach to a 3 cm block ~0.85 s, as in reach-to-grasp studies.
FITTS_A = 0.2  # s
FITTS_B = 0.15  # s per bit


def fitts_duration(distance: float, width: float, speed: float = 1.0) -> float:
    """Movement time (s) over ``distance`` to a target ``width`` wide (m), divided by the
    person's ``speed`` factor. The index of difficulty is never negative."""
    if not (distance >= 0 and width > 0 and speed > 0):
        raise ValueError(f"need distance >= 0, width > 0, speed > 0; got {distance}, {width}, "
                         f"{speed}")
    index = max(0.0, math.log2(2.0 * distance / width)) if distance > 0 else 0.0
    return (FITTS_A + FITTS_B * index) / speed


def min_jerk(x: np.ndarray | float) -> np.ndarray:
    """Minimum-jerk position profile 10x^3 - 15x^4 + 6x^5 on [0, 1] (clipped outside)."""
    x = np.clip(x, 0.0, 1.0)
    return x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)


def min_jerk_rate(x: np.ndarray | float) -> np.ndarray:
    """d(min_jerk)/dx: 30 x^2 (1 - x)^2, zero at both ends, one peak (1.875) at x = 0.5."""
    x = np.clip(x, 0.0, 1.0)
    return 30.0 * x * x * (1.0 - x) ** 2


@dataclass(frozen=True)
class Segment:
    """The hand from ``start`` to ``end`` (base frame) over ``duration`` s from ``t0``
    (demonstration time), along a straight line lifted by ``arc`` m at mid-way (a parabola);
    ``start == end`` is a pause."""

    phase: Phase
    t0: float
    duration: float
    start: np.ndarray
    end: np.ndarray
    arc: float = 0.0

    @property
    def t1(self) -> float:
        return self.t0 + self.duration

    def point(self, u: np.ndarray | float) -> np.ndarray:
        """The path at parameter ``u`` in [0, 1] (not arc length)."""
        u = np.asarray(u, dtype=float)[..., None]
        up = np.array([0.0, 0.0, 1.0])
        return self.start + (self.end - self.start) * u + up * (self.arc * 4 * u * (1 - u))

    def _arc_table(self) -> tuple[np.ndarray, np.ndarray]:
        u = np.linspace(0.0, 1.0, 65)
        c = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.point(u), axis=0),
                                                           axis=1))])
        return u, c

    def at(self, t: float) -> tuple[np.ndarray, float]:
        """Hand position and speed (m/s) at demonstration time ``t``: minimum jerk in arc
        length, so the speed is exactly bell-shaped also along the arc."""
        x = (t - self.t0) / self.duration if self.duration > 0 else 1.0
        u_grid, c = self._arc_table()
        length = float(c[-1])
        if length == 0.0:
            return self.start.copy(), 0.0
        u = float(np.interp(float(min_jerk(x)) * length, c, u_grid))
        pos = self.point(u)
        if not 0.0 < x < 1.0:
            return pos, 0.0
        return pos, length * float(min_jerk_rate(x)) / self.duration

    @property
    def length(self) -> float:
        """Path length (m)."""
        return float(self._arc_table()[1][-1])


@dataclass(frozen=True)
class Tolerances:
    """Target widths (m) for Fitts' law per movement: how precisely the person aims."""

    reach: float = 0.03  # the block
    lift: float = 0.06
    carry: float = 0.03  # over the target block
    set_down: float = 0.015  # a brick onto a brick
    withdraw: float = 0.10


@dataclass(frozen=True)
class DemoPlan:
    """One demonstration in the person's space: segments (times from ``t_start``), the
    block's start and placed centres, the event times (demonstration time), and the layout's
    target centre and wall (None: none) it was planned for."""

    index: int
    t_start: float
    segments: list[Segment]
    block_start: np.ndarray
    block_placed: np.ndarray
    stance: Stance
    noise: MotorNoise
    events: dict[str, float] = field(default_factory=dict)
    target: np.ndarray | None = None
    wall: Wall | None = None

    @property
    def duration(self) -> float:
        return self.segments[-1].t1

    def segment_at(self, t: float) -> Segment:
        """The segment under way at demonstration time ``t`` (the last one after the end)."""
        for seg in self.segments:
            if t < seg.t1:
                return seg
        return self.segments[-1]

    def hand(self, t: float) -> tuple[np.ndarray, float, Phase]:
        """Hand (with motor noise), speed and phase at demonstration time ``t``."""
        seg = self.segment_at(t)
        pos, speed = seg.at(t)
        return pos + self.noise.offset(t, speed), speed, seg.phase


class MotorNoise:
    """Signal-dependent noise (Harris & Wolpert 1998): an offset proportional to the hand's
    speed times a smooth unit Gaussian process (exponentially correlated over ``tau`` s), so
    the hand is exact wherever it is still (at the block, on the target) and strays most at
    peak speed. ``gain`` is metres per m/s."""

    def __init__(self, rng: np.random.Generator, duration: float, gain: float,
                 tau: float = 0.15, dt: float = 0.01) -> None:
        n = int(math.ceil(duration / dt)) + 2
        a = math.exp(-dt / tau)
        white = rng.normal(0.0, 1.0, (n, 3)) * math.sqrt(1 - a * a)
        g = np.empty((n, 3))
        g[0] = rng.normal(0.0, 1.0, 3)
        for i in range(1, n):
            g[i] = a * g[i - 1] + white[i]
        self.dt, self.gain, self.g = dt, gain, g

    def offset(self, t: float, speed: float) -> np.ndarray:
        if self.gain == 0 or speed == 0:
            return np.zeros(3)
        x = min(max(t / self.dt, 0.0), len(self.g) - 1.001)
        i = int(x)
        g = self.g[i] + (self.g[i + 1] - self.g[i]) * (x - i)
        return self.gain * speed * g


@dataclass(frozen=True)
class Reach:
    """How the person keeps their hand within comfortable reach."""

    comfort: float = 0.88  # of the straight arm: people avoid reaching out fully
    max_bow: float = math.radians(55)

    def bow_for(self, person: Person, stance: Stance, side: str, wrist: np.ndarray) -> float:
        """The least trunk pitch (at least the person's habit) that brings ``wrist`` within
        comfortable reach of the ``side`` shoulder (``max_bow`` if none does)."""
        limit = self.comfort * (person.segments["upper_arm"] + person.segments["forearm"])

        def far(bow: float) -> float:
            s = Stance(stance.xy, stance.yaw, bow, stance.knee_bend, stance.floor_z)
            return float(np.linalg.norm(wrist - shoulder_of(person, s, side))) - limit

        lo = person.bow
        if far(lo) <= 0:
            return lo
        hi = self.max_bow
        if far(hi) > 0:
            return hi
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if far(mid) > 0 else (lo, mid)
        return hi


@dataclass(frozen=True)
class Hurdle:
    """A wall the carry must pass over, in the hand's coordinates: the hand keeps at least
    ``min_z`` (base z) while it is over ``wall``'s footprint grown by ``grow`` (what the hand
    holds reaches that far beyond it)."""

    wall: Wall
    min_z: float
    grow: float = 0.0


# How far over a wall's top a person carries a block (m, bottom of the block): "a few cm",
# more than the ~1 cm their hand strays at speed (MotorNoise).
WALL_CLEARANCE = (0.03, 0.06)
HURDLE_ARC = 0.3  # of the usual carry's arc, over a wall


def hurdle_lift(grasp: np.ndarray, place: np.ndarray, arc: float, hurdle: Hurdle) -> float:
    """The least lift (m) of the carry ``grasp`` + lift -> ``place`` + lift, bowed by ``arc``
    (the carry segment of :func:`plan_segments`), that keeps the hand above ``hurdle.min_z``
    over the wall; 0 when the carry's line misses the wall."""
    span = hurdle.wall.crossing(grasp, place, hurdle.grow)
    if span is None:
        return 0.0
    u = np.linspace(span[0], span[1], 33)
    z = grasp[2] + (place[2] - grasp[2]) * u + arc * 4 * u * (1 - u)
    return max(0.0, float(np.max(hurdle.min_z - z)))


def plan_segments(person: Person, rest: np.ndarray, grasp: np.ndarray, place: np.ndarray,
                  rng: np.random.Generator, tol: Tolerances = Tolerances(),
                  speed: float | None = None, hurdle: Hurdle | None = None
                  ) -> tuple[list[Segment], dict[str, float]]:
    """The hand's segments from ``rest`` to the ``grasp`` hand position, the block carried to
    ``place`` (lifted high enough to pass over ``hurdle``'s wall, if one), back to ``rest``;
    and the events (contact excepted, which depends on where the block is): grasp (hand
    closes), lift, placed, release (hand opens), in demonstration time."""
    v = person.speed if speed is None else speed
    v *= float(rng.uniform(0.9, 1.1))  # no two repetitions alike
    up = np.array([0.0, 0.0, 1.0])
    lift_h = float(rng.uniform(0.05, 0.08))
    arc = float(rng.uniform(0.04, 0.09))
    if hurdle is not None:
        # Over a wall people lift straight up until the block clears it and carry it across
        # almost level (a full arc on top would peak a hand's breadth above the wall): the
        # usual lift, or more if the wall asks for it.
        arc *= HURDLE_ARC
        lift_h = max(lift_h, hurdle_lift(grasp, place, arc, hurdle))
    grasp_pause, release_pause = (p * float(rng.uniform(0.85, 1.15)) for p in person.pauses)
    lifted, above = grasp + lift_h * up, place + lift_h * up
    moves: list[tuple[Phase, np.ndarray, np.ndarray, float, float | None]] = [
        ("approach", rest, grasp, float(rng.uniform(0.03, 0.06)), tol.reach),
        ("grasp", grasp, grasp, 0.0, None),
        ("carry", grasp, lifted, 0.0, tol.lift),
        ("carry", lifted, above, arc, tol.carry),
        ("carry", above, place, 0.0, tol.set_down),
        ("hold", place, place, 0.0, None),
        ("release", place, place, 0.0, None),
        ("withdraw", place, rest, float(rng.uniform(0.03, 0.06)), tol.withdraw),
    ]
    pauses = {"grasp": grasp_pause, "hold": release_pause / 2, "release": release_pause / 2}
    segs: list[Segment] = []
    t = 0.0
    events: dict[str, float] = {}
    for phase, a, b, h, width in moves:
        seg = Segment(phase, t, 1.0, a.copy(), b.copy(), h)
        duration = pauses[phase] if width is None else fitts_duration(seg.length, width, v)
        seg = Segment(phase, t, duration, a.copy(), b.copy(), h)
        if phase in ("grasp", "hold", "release") and phase not in events:
            events[phase] = t
        segs.append(seg)
        t += duration
    events["lift"] = segs[2].t0
    events["placed"] = events.pop("hold")
    return segs, events
