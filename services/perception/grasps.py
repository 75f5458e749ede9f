"""A library of taught grasps (thesis §3.3.1 "Pose estimation"; pure: no robot, no bus).

Per object class several grasp poses taught by the demonstrator, each stored relative to the
object: (dx, dy) in metres in the object's frame and dtheta, the gripper's yaw relative to
the object's angle. The object's frame is the centre of its bounding box with x along its
long side; that angle is only known modulo pi (a box looks the same turned half a turn), so
it is folded into (-pi/2, pi/2], and so is dtheta (a parallel gripper is the same turned
half a turn). For an object that is symmetric under the half turn, (dx, dy) and (-dx, -dy)
are then the same grasp at either end, which is what folding assumes.

Ranking: each grasp counts its successes and failures; grasps are tried by the Laplace
estimate of their success rate, (s + 1) / (s + f + 2), then in the order they were taught.
A failure therefore moves an untried or failing grasp behind the next one, and a grasp that
has worked many times stays first after an odd failure.

Every change is checked before anything is changed (a bad call leaves the library as it
was); ``save`` writes a temp file and renames it over the old one, so a failed save leaves
the old file.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

from services.runtime.files import atomic_write

LIBRARY_FORMAT = "lfd-grasp-library"
LIBRARY_VERSION = 1
MAX_OFFSET = 0.2  # m: a taught hand further than this from the object is a mistake, not a grasp


def fold_pi(angle: float) -> float:
    """An angle modulo pi, in (-pi/2, pi/2]."""
    a = math.atan2(math.sin(2.0 * angle), math.cos(2.0 * angle)) / 2.0
    return a + math.pi if a <= -math.pi / 2 else a


def _finite(name: str, *values: float) -> None:
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{name} must be finite numbers, got {values!r}")


@dataclass(frozen=True)
class PlanarPose:
    """A pose in the bench plane of the base frame: x, y (m) and an angle theta (rad) about z."""

    x: float
    y: float
    theta: float

    def __post_init__(self) -> None:
        for name in ("x", "y", "theta"):
            v = getattr(self, name)
            try:
                f = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"PlanarPose.{name} must be a number, got {v!r}") from None
            if not math.isfinite(f):
                raise ValueError(f"PlanarPose.{name} must be finite, got {v!r}")
            object.__setattr__(self, name, f)


@dataclass
class Grasp:
    """One taught grasp of a class, relative to the object."""

    id: int  # unique within the class, in teaching order (also the tie-break)
    dx: float  # m along the object's long axis
    dy: float  # m across it
    dtheta: float  # rad, gripper yaw minus the object's angle, in (-pi/2, pi/2]
    successes: int = 0
    failures: int = 0
    note: str = ""  # who/what taught it, for people

    def score(self) -> float:
        """Laplace estimate of the success rate."""
        return (self.successes + 1) / (self.successes + self.failures + 2)


@dataclass(frozen=True)
class GraspTarget:
    """Where the hand goes for one grasp: x, y (m) and yaw (rad, modulo pi) in the base frame."""

    label: str
    grasp_id: int
    rank: int  # 0 = best
    x: float
    y: float
    yaw: float


def relative_pose(hand: PlanarPose, obj: PlanarPose) -> tuple[float, float, float]:
    """The hand in the object's frame: (dx, dy, dtheta), the angles folded modulo pi."""
    theta = fold_pi(obj.theta)
    c, s = math.cos(theta), math.sin(theta)
    ex, ey = hand.x - obj.x, hand.y - obj.y
    return c * ex + s * ey, -s * ex + c * ey, fold_pi(hand.theta - theta)


def absolute_pose(rel: tuple[float, float, float], obj: PlanarPose) -> PlanarPose:
    """Inverse of :func:`relative_pose`: the hand in the base frame (yaw folded modulo pi)."""
    dx, dy, dtheta = rel
    theta = fold_pi(obj.theta)
    c, s = math.cos(theta), math.sin(theta)
    return PlanarPose(obj.x + c * dx - s * dy, obj.y + s * dx + c * dy, fold_pi(theta + dtheta))


@dataclass
class GraspLibrary:
    """Taught grasps per class label."""

    grasps: dict[str, list[Grasp]] = field(default_factory=dict)
    max_offset: float = MAX_OFFSET  # m; teach refuses a hand further from the object

    def classes(self) -> list[str]:
        return sorted(self.grasps)

    def _class(self, label: str) -> list[Grasp]:
        if label not in self.grasps or not self.grasps[label]:
            raise ValueError(f"no grasps taught for class {label!r}; known: {self.classes()}")
        return self.grasps[label]

    def ranked(self, label: str) -> list[Grasp]:
        """The class's grasps, best first (copies: change them through record())."""
        items = self._class(label)
        order = sorted(items, key=lambda g: (-g.score(), g.id))
        return [Grasp(**asdict(g)) for g in order]

    def teach(self, label: str, hand: PlanarPose, obj: PlanarPose, note: str = "") -> Grasp:
        """Add the grasp that puts the hand at ``hand`` on an object seen at ``obj`` (both in
        the base frame); returns the new grasp."""
        if not isinstance(label, str) or not label.strip():
            raise ValueError(f"label must be a non-empty string, got {label!r}")
        if not isinstance(hand, PlanarPose) or not isinstance(obj, PlanarPose):
            raise ValueError("hand and obj must be PlanarPose values")
        dx, dy, dtheta = relative_pose(hand, obj)
        dist = math.hypot(dx, dy)
        if dist > self.max_offset:
            raise ValueError(f"hand {dist:.3f} m from the object, more than max_offset "
                             f"{self.max_offset} m: not a grasp of it")
        items = self.grasps.get(label, [])
        grasp = Grasp(max((g.id for g in items), default=-1) + 1, dx, dy, dtheta, note=str(note))
        self.grasps[label] = [*items, grasp]
        return grasp

    def add(self, label: str, dx: float, dy: float, dtheta: float, note: str = "") -> Grasp:
        """Add a grasp given relative to the object directly."""
        _finite("dx, dy, dtheta", dx, dy, dtheta)
        return self.teach(label, PlanarPose(dx, dy, dtheta), PlanarPose(0.0, 0.0, 0.0), note)

    def plan(self, label: str, obj: PlanarPose, rank: int = 0) -> GraspTarget:
        """The hand target for the class's ``rank``-th best grasp of an object seen at ``obj``."""
        order = self.ranked(label)
        if isinstance(rank, bool) or not isinstance(rank, int) or not 0 <= rank < len(order):
            raise ValueError(f"rank must be an integer in 0..{len(order) - 1} for class "
                             f"{label!r}, got {rank!r}")
        if not isinstance(obj, PlanarPose):
            raise ValueError("obj must be a PlanarPose")
        g = order[rank]
        p = absolute_pose((g.dx, g.dy, g.dtheta), obj)
        return GraspTarget(label, g.id, rank, p.x, p.y, p.theta)

    def record(self, label: str, grasp_id: int, success: bool) -> Grasp:
        """Count one outcome of a grasp; returns it updated."""
        items = self._class(label)
        if not isinstance(success, bool):
            raise ValueError(f"success must be True or False, got {success!r}")
        for g in items:
            if g.id == grasp_id:
                if success:
                    g.successes += 1
                else:
                    g.failures += 1
                return Grasp(**asdict(g))
        raise ValueError(f"class {label!r} has no grasp {grasp_id!r}; ids "
                         f"{[g.id for g in items]}")

    # ----------------------------------------------------------------------- persistence

    def to_json(self) -> dict:
        return {"format": LIBRARY_FORMAT, "version": LIBRARY_VERSION,
                "max_offset": self.max_offset,
                "classes": {c: [asdict(g) for g in self.grasps[c]] for c in self.classes()}}

    def save(self, path: str | Path) -> Path:
        """Write the library as JSON, atomically (the old file stays if anything fails)."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(p, (json.dumps(self.to_json(), indent=1) + "\n").encode())
        return p

    @classmethod
    def from_json(cls, doc: object, where: str = "grasp library") -> GraspLibrary:
        if not isinstance(doc, dict) or doc.get("format") != LIBRARY_FORMAT:
            raise ValueError(f"{where}: not a grasp library (format "
                             f"{doc.get('format') if isinstance(doc, dict) else None!r})")
        if doc.get("version") != LIBRARY_VERSION:
            raise ValueError(f"{where}: version {doc.get('version')!r}, expected {LIBRARY_VERSION}")
        classes = doc.get("classes")
        if not isinstance(classes, dict):
            raise ValueError(f"{where}: 'classes' must be an object of label -> grasps")
        max_offset = doc.get("max_offset", MAX_OFFSET)
        _finite(f"{where}: max_offset", max_offset)
        out: dict[str, list[Grasp]] = {}
        for label, items in classes.items():
            if not isinstance(items, list):
                raise ValueError(f"{where}: class {label!r}: grasps must be a list")
            grasps = []
            for i, g in enumerate(items):
                at = f"{where}: class {label!r} grasp {i}"
                if not isinstance(g, dict):
                    raise ValueError(f"{at}: not an object")
                try:
                    grasp = Grasp(**g)
                except TypeError as err:
                    raise ValueError(f"{at}: {err}") from None
                _finite(f"{at}: dx, dy, dtheta", grasp.dx, grasp.dy, grasp.dtheta)
                for name in ("id", "successes", "failures"):
                    v = getattr(grasp, name)
                    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                        raise ValueError(f"{at}: {name} must be an integer >= 0, got {v!r}")
                grasps.append(grasp)
            if len({g.id for g in grasps}) != len(grasps):
                raise ValueError(f"{where}: class {label!r} has repeated grasp ids")
            out[str(label)] = grasps
        return cls(out, float(max_offset))

    @classmethod
    def load(cls, path: str | Path) -> GraspLibrary:
        p = Path(path)
        try:
            doc = json.loads(p.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{p}: cannot read the grasp library: {err}") from None
        return cls.from_json(doc, str(p))
