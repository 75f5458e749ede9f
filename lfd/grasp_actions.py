"""Grasp learning in the simulator (thesis §3.3), after the scan: emulated kinesthetic
teaching, picking with the taught library (best grasp first, the next best after a
failure), and the annotated picture of a scan. The line scan itself is
:mod:`lfd.grasp_scan`; see its docstring for the whole method."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import cv2  # noqa: E402

from lfd.grasp_scan import (  # noqa: E402
    Frame,
    MotionError,
    ScanConfig,
    ScannedObject,
    Sighting,
    bench_height,
    fingertip_depth,
    goto,
    grip,
    hand_planar,
    line_to,
    look,
    scan_hand_z,
    true_pose,
)
from services.perception import recogniser as rec  # noqa: E402
from services.perception.grasps import (  # noqa: E402
    GraspLibrary,
    GraspTarget,
    PlanarPose,
    absolute_pose,
)
from sim_bridge.sim import (  # noqa: E402
    Simulator,
)

# --------------------------------------------------------------------------- teaching


# What the teacher does for each brick, in the brick's true frame (x along its long side):
# (dx, dy, dtheta). The plates (63.5 x 12.7 mm) are gripped across their width at the
# middle and 15 mm either side of it. The red-blue brick is gripped from its edge as the
# thesis' demonstrator did: across its 63.5 mm side, 25 mm from the middle towards either
# end (the pads, 16 mm wide, then stay on the brick).
TEACHER_GRASPS: dict[str, tuple[tuple[float, float, float], ...]] = {
    "brick_red": ((0.0, 0.0, 0.0), (0.015, 0.0, 0.0), (-0.015, 0.0, 0.0)),
    "brick_yellow": ((0.0, 0.0, 0.0), (0.015, 0.0, 0.0), (-0.015, 0.0, 0.0)),
    "brick_red_blue": ((0.025, 0.0, 0.0), (-0.025, 0.0, 0.0)),
}


def grasp_height(sim: Simulator, cfg: ScanConfig, bench_z: float) -> float:
    """Hand z that leaves the fingertips ``tip_clearance`` over the bench."""
    return bench_z + cfg.tip_clearance + fingertip_depth(sim, cfg.arm)


def _descend_and_close(sim: Simulator, cfg: ScanConfig, target: PlanarPose, bench_z: float) -> None:
    high = scan_hand_z(sim, cfg, bench_z)
    goto(sim, cfg.arm, np.array([target.x, target.y, high]), target.theta, cfg.joint_speed)
    line_to(sim, cfg.arm, np.array([target.x, target.y, grasp_height(sim, cfg, bench_z)]), cfg.speed)
    grip(sim, cfg.arm, "close", cfg.grip_s)


def _release_and_rise(sim: Simulator, cfg: ScanConfig, bench_z: float) -> None:
    grip(sim, cfg.arm, "open", cfg.grip_s)
    p = sim.hand_pose(cfg.arm).position
    line_to(sim, cfg.arm, np.array([p[0], p[1], scan_hand_z(sim, cfg, bench_z)]), cfg.speed)


def relocate(sim: Simulator, cfg: ScanConfig, near: PlanarPose, recogniser: rec.Recogniser | None,
             bench_z: float) -> Sighting | None:
    """Look straight down at ``near`` again and return the sighting closest to it."""
    _, seen = look(sim, cfg, (near.x, near.y), 0, recogniser, bench_z)
    if not seen:
        return None
    best = min(seen, key=lambda s: math.hypot(s.pose.x - near.x, s.pose.y - near.y))
    if math.hypot(best.pose.x - near.x, best.pose.y - near.y) > 0.08:
        return None
    return best


@dataclass(frozen=True)
class Taught:
    label: str
    grasp_id: int
    intended: tuple[float, float, float]  # what the teacher meant, in the brick's true frame
    taught: tuple[float, float, float]  # what was stored, relative to the recognised brick
    opening: float  # m per finger once closed


def teach_class(sim: Simulator, cfg: ScanConfig, library: GraspLibrary, label: str, body: str,
                seen: PlanarPose, intended: Sequence[tuple[float, float, float]],
                recogniser: rec.Recogniser | None = None,
                progress: Callable[[str], None] | None = None) -> list[Taught]:
    """Teach ``label`` the grasps ``intended`` (in the true frame of ``body``), kinesthetically:
    the arm is guided to each, closes, and the measured hand pose relative to where the
    brick was recognised (``seen``, re-looked before each grasp) is stored."""
    z = bench_height(sim)
    out = []
    for k, rel in enumerate(intended):
        if k > 0:  # the last grasp may have nudged the brick: look again
            again = relocate(sim, cfg, seen, recogniser, z)
            if again is None:
                raise RuntimeError(f"lost sight of {label} while teaching")
            seen = again.pose
        # The teacher guides the hand relative to the brick as it really lies.
        target = absolute_pose(rel, true_pose(sim, body))
        _descend_and_close(sim, cfg, target, z)
        grasp = library.teach(label, hand_planar(sim, cfg.arm), seen,
                              note=f"kinesthetic (sim): meant {tuple(round(v, 4) for v in rel)}")
        opening = sim.gripper_opening(cfg.arm)
        _release_and_rise(sim, cfg, z)
        out.append(Taught(label, grasp.id, tuple(rel), (grasp.dx, grasp.dy, grasp.dtheta), opening))
        if progress:
            progress(f"taught {label} grasp {grasp.id}: dx {grasp.dx * 1e3:+.1f} mm, "
                     f"dy {grasp.dy * 1e3:+.1f} mm, dtheta {math.degrees(grasp.dtheta):+.1f} deg")
    return out


# --------------------------------------------------------------------------- picking


@dataclass(frozen=True)
class Attempt:
    grasp_id: int
    rank: int
    success: bool
    reason: str
    rise: float  # m the brick rose (ground truth; 0 when not judged by it)
    opening: float  # m per finger after closing


@dataclass
class PickResult:
    label: str
    body: str | None
    attempts: list[Attempt]

    @property
    def success(self) -> bool:
        return any(a.success for a in self.attempts)

    @property
    def first_try(self) -> bool:
        return bool(self.attempts) and self.attempts[0].success


def try_grasp(sim: Simulator, cfg: ScanConfig, target: GraspTarget, body: str | None,
              bench_z: float) -> Attempt:
    """One grasp: descend, close, lift; judged by the finger opening and, given the brick's
    ``body``, by ground truth (it rose with the hand). The hand is left lifted."""
    before = sim.object_poses()[body].position.copy() if body else None
    try:
        _descend_and_close(sim, cfg, PlanarPose(target.x, target.y, target.yaw), bench_z)
        opening = sim.gripper_opening(cfg.arm)
        p = sim.hand_pose(cfg.arm).position
        line_to(sim, cfg.arm, p + [0.0, 0.0, cfg.lift], cfg.speed)
    except MotionError as err:
        grip(sim, cfg.arm, "open", cfg.grip_s)
        return Attempt(target.grasp_id, target.rank, False, f"motion refused: {err}", 0.0, 0.0)
    opening = min(opening, sim.gripper_opening(cfg.arm))
    rise, slip = 0.0, 0.0  # not measured without ground truth
    if body:
        now = sim.object_poses()[body].position
        hand = sim.hand_pose(cfg.arm).position
        rise = float(now[2] - before[2])
        slip = float(np.linalg.norm(now[:2] - hand[:2]))
    if opening < cfg.min_opening:
        reason = f"fingers closed on nothing (opening {opening * 1e3:.1f} mm)"
    elif body and rise < cfg.min_rise:
        reason = f"brick rose {rise * 1e3:.0f} mm, not with the hand"
    elif slip > cfg.max_slip:
        reason = f"brick {slip * 1e3:.0f} mm from the hand"
    else:
        reason = ""
    return Attempt(target.grasp_id, target.rank, not reason, reason, rise, opening)


def pick(sim: Simulator, cfg: ScanConfig, library: GraspLibrary, obj: ScannedObject,
         recogniser: rec.Recogniser | None = None, body: str | None = None,
         put_back: bool = True, progress: Callable[[str], None] | None = None) -> PickResult:
    """Pick a scanned brick with its class's grasps, best first, the next after a failure;
    every outcome is recorded in ``library``. ``body`` (ground truth) judges success. With
    ``put_back`` a picked brick is set down where it was and let go."""
    if obj.label is None:
        raise ValueError("the object has no class: scan with a recogniser")
    z = bench_height(sim)
    label = obj.label
    seen = obj.pose
    attempts: list[Attempt] = []
    n = len(library.ranked(label))
    for rank in range(n):
        # Ranks shift as outcomes are recorded; the next untried grasp in the current order.
        order = [g.id for g in library.ranked(label)]
        tried = {a.grasp_id for a in attempts}
        gid = next(g for g in order if g not in tried)
        target = library.plan(label, seen, order.index(gid))
        a = try_grasp(sim, cfg, target, body, z)
        a = Attempt(a.grasp_id, rank, a.success, a.reason, a.rise, a.opening)
        attempts.append(a)
        library.record(label, a.grasp_id, a.success)
        if progress:
            progress(f"  {label} grasp {a.grasp_id} (try {rank + 1}): "
                     f"{'ok' if a.success else 'failed: ' + a.reason}")
        if a.success:
            if put_back:
                p = sim.hand_pose(cfg.arm).position
                line_to(sim, cfg.arm, p - [0.0, 0.0, cfg.lift], cfg.speed)
                _release_and_rise(sim, cfg, z)
            break
        grip(sim, cfg.arm, "open", cfg.grip_s)
        again = relocate(sim, cfg, seen, recogniser, z)
        if again is None:
            break
        seen = again.pose
    return PickResult(label, body, attempts)


# --------------------------------------------------------------------------- pictures


def annotate(frames: Sequence[Frame], objects: Sequence[ScannedObject], columns: int = 3,
             scale: float = 0.75) -> np.ndarray:
    """The scan's frames in a grid (BGR, for cv2.imwrite), every box drawn with its class:
    green in the frame a brick's pose was taken from, orange in the others."""
    tiles = []
    for i, f in enumerate(frames):
        img = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR)
        for o in objects:
            for s in o.sightings:
                if s.frame != i:
                    continue
                pts = s.box.corners().round().astype(np.int32)
                colour = (0, 255, 0) if s is o.sightings[0] else (0, 165, 255)
                cv2.polylines(img, [pts], True, colour, 2)
                u, v = (int(round(x)) for x in pts.min(axis=0))
                cv2.putText(img, o.label or "?", (u, max(v - 6, 12)), cv2.FONT_HERSHEY_SIMPLEX,
                            0.5, (20, 20, 20), 1, cv2.LINE_AA)
        cv2.putText(img, f"frame {i + 1}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (20, 20, 20), 1,
                    cv2.LINE_AA)
        tiles.append(img)
    if not tiles:
        raise ValueError("no frames to draw")
    cols = min(columns, len(tiles))
    blank = np.zeros_like(tiles[0])
    tiles += [blank] * (-len(tiles) % cols)
    grid = np.vstack([np.hstack(tiles[r:r + cols]) for r in range(0, len(tiles), cols)])
    return cv2.resize(grid, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
