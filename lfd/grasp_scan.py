"""Grasp learning in the simulator (thesis §3.3): line scan, kinesthetic teaching, picking.
This module is the scan and what it stands on; teaching and picking are
:mod:`lfd.grasp_actions`.

A thin shell around the pure cores (:mod:`services.perception.recogniser`,
:mod:`services.perception.grasps`) and the motion planners (:mod:`services.executor.motions`,
:mod:`services.executor.ik`), driving :class:`sim_bridge.sim.Simulator` with ``scene_grasp``
directly (no bus).

- **Line scan.** The arm holds the gripper pointing down with the wrist camera 38 cm above
  the bench and moves it along a 28 cm line; at a few positions it stops and takes a frame
  (and an image of the empty bench from the same pose: the bricks are moved out of sight for
  one render, standing in for a picture taken before they were put down). Every frame is
  evaluated on its own: boxes by background difference, each box centre and long axis
  back-projected through the camera's published intrinsics and pose onto a plane at the
  bricks' mid-height over the known bench, recognised; sightings of one brick in several
  frames are merged, its pose taken from the frame that saw it nearest the optical axis
  (least perspective).
- **Kinesthetic teaching.** The teacher's guiding is emulated: the arm is moved by IK to the
  grasp the teacher means (given relative to the brick's true pose), the gripper closes, and
  the hand pose *read back from the simulator* relative to the *recognised* brick is what is
  taught, so the library holds what the robot really did in its own perception's frame.
- **Pick.** Best grasp first: over the target at scan height, straight down until the
  fingertips are just above the bench, close, lift 10 cm; success when the brick rose with
  the hand (ground truth) and the fingers stopped on it (opening). On failure the gripper
  opens, the brick is looked at again (the failed attempt may have pushed it) and the next
  best grasp is tried; every outcome is recorded in the library.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import mujoco  # noqa: E402

from protocol import (
    baxter,  # noqa: E402
    cameras,  # noqa: E402
    kinematics,  # noqa: E402
)
from services.executor import ik, motions  # noqa: E402
from services.perception import recogniser as rec  # noqa: E402
from services.perception.grasps import (  # noqa: E402
    PlanarPose,
    fold_pi,
)
from sim_bridge.scene import Layout  # noqa: E402
from sim_bridge.sensors import CameraInfo, SensorNoise  # noqa: E402
from sim_bridge.sim import (  # noqa: E402
    GRIPPER_OPEN,
    MAX_ACCEL,
    STREAM_GAP_S,
    Simulator,
)

BRICKS = ("brick_red", "brick_yellow", "brick_red_blue")
# Grasp trials: three bands across the bench in front of the right arm, assigned to the
# bricks in a seeded order, any orientation (a half turn covers them all: the bricks look
# the same turned by pi). x and y stay where the right arm reaches every grasp pointing down.
GRASP_X = (0.58, 0.70)
GRASP_BANDS = ((-0.38, -0.26), (-0.19, -0.07), (0.0, 0.12))
LAYOUT_SEPARATION = 0.12  # m between brick centres
_HIDDEN = np.array([0.0, 0.0, -3.0])  # base frame: under the floor, out of every camera's view
STREAM_DT = 0.02  # s between streamed joint waypoints (50 Hz; the sim treats >= 20 Hz as a stream)


@dataclass(frozen=True)
class ScanConfig:
    """Line scan, grasp and pick settings; every field is checked in ``__post_init__``."""

    arm: str = "right"  # the arm whose wrist camera scans and whose gripper picks
    width: int = 640  # wrist image width (the thesis' effective 640 x 400)
    height: int = 400  # wrist image height
    camera_height: float = 0.38  # m of the wrist camera over the bench while scanning (thesis)
    line_centre: tuple[float, float] = (0.64, -0.13)  # m, base frame: middle of the scan line
    line_length: float = 0.28  # m the camera travels back and forth (thesis)
    line_angle: float = math.pi / 2  # rad: the line's direction in the base xy plane (along y)
    frames: int = 5  # frames taken along the line
    hand_yaw: float = math.pi  # rad: hand yaw while scanning (the arm's neutral down posture)
    plane_height: float = 0.008  # m over the bench where box centres are back-projected (brick mid-height)
    merge_radius: float = 0.03  # m: sightings in different frames closer than this are one brick
    tip_clearance: float = 0.004  # m between the fingertips and the bench when grasping
    lift: float = 0.10  # m the hand rises after closing (thesis: lift and check)
    speed: float = 0.2  # m/s peak hand speed on straight lines
    joint_speed: float = 0.5  # fraction of the joint speed and acceleration limits on joint moves
    grip_s: float = 0.4  # s over which the fingers close or open (a ramp of the opening)
    min_opening: float = 0.001  # m per finger after closing; less means the fingers met nothing
    min_rise: float = 0.07  # m the brick must have risen with the hand to count as picked
    max_slip: float = 0.05  # m: the lifted brick must stay this near the hand in x, y

    def __post_init__(self) -> None:
        if self.arm not in baxter.ARMS:
            raise ValueError(f"ScanConfig.arm must be one of {baxter.ARMS}, got {self.arm!r}")
        for name in ("width", "height", "frames"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"ScanConfig.{name} must be an integer >= 1, got {v!r}")
        positive = ("camera_height", "merge_radius", "tip_clearance", "lift", "speed",
                    "joint_speed", "grip_s", "min_opening", "min_rise", "max_slip")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"ScanConfig.{name} must be a finite number > 0, got {v!r}")
        for name in ("line_length", "plane_height", "line_angle", "hand_yaw"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"ScanConfig.{name} must be finite, got {v!r}")
        if self.line_length < 0:
            raise ValueError(f"ScanConfig.line_length must be >= 0, got {self.line_length}")
        if self.joint_speed > 1:
            raise ValueError(f"ScanConfig.joint_speed must be <= 1, got {self.joint_speed}")
        if len(self.line_centre) != 2 or not all(math.isfinite(v) for v in self.line_centre):
            raise ValueError(f"ScanConfig.line_centre must be 2 finite numbers, got {self.line_centre!r}")

    @property
    def camera(self) -> str:
        return f"{self.arm}_hand_camera"


# --------------------------------------------------------------------------- scene facts


def grasp_layout(seed: int) -> Layout:
    """The seeded layout of a grasp trial: bricks in :data:`GRASP_BANDS` in a seeded order."""
    order = np.random.default_rng([seed, 1]).permutation(len(BRICKS))
    half = (-math.pi / 2, math.pi / 2)
    return Layout({b: (GRASP_X, GRASP_BANDS[i], half) for b, i in zip(BRICKS, order, strict=True)},
                  LAYOUT_SEPARATION)


def bench_height(sim: Simulator) -> float:
    """Base-frame z of the workbench top (the ``table_top`` box)."""
    m, d = sim.model, sim.data
    gid = m.geom("table_top").id
    top_world = d.geom_xpos[gid] + d.geom_xmat[gid].reshape(3, 3) @ np.array([0, 0, m.geom_size[gid][2]])
    return float(sim.world_to_base(top_world)[0][2])


def fingertip_depth(sim: Simulator, arm: str) -> float:
    """How far below the hand frame (along its z) the finger pads end, from the model."""
    m, d = sim.model, sim.data
    hand = sim.hand_pose(arm).matrix()
    gid = m.geom(f"{arm}_gripper_l_pad").id
    centre, _ = sim.world_to_base(d.geom_xpos[gid])
    local = np.linalg.solve(hand, np.append(centre, 1.0))[:3]
    return float(local[2] + m.geom_size[gid][2])


def footprint(sim: Simulator, body: str) -> tuple[float, float]:
    """Extent (m) of a brick's collision boxes along its body x and y."""
    m = sim.model
    bid = m.body(body).id
    ext = np.zeros(2)
    for g in range(m.ngeom):
        if (m.geom_bodyid[g] == bid and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
                and m.geom_contype[g] and m.geom_group[g] < 3):
            ext = np.maximum(ext, np.abs(m.geom_pos[g][:2]) + m.geom_size[g][:2])
    return float(2 * ext[0]), float(2 * ext[1])


def true_pose(sim: Simulator, body: str) -> PlanarPose:
    """A brick's ground-truth pose in the convention perception reports: centre, angle of the
    long side folded modulo pi."""
    pose = sim.object_poses()[body]
    r = cameras.quat_to_matrix(pose.quaternion)
    yaw = math.atan2(r[1, 0], r[0, 0])
    along_x, along_y = footprint(sim, body)
    if along_y > along_x:
        yaw += math.pi / 2
    return PlanarPose(float(pose.position[0]), float(pose.position[1]), fold_pi(yaw))


def hand_planar(sim: Simulator, arm: str) -> PlanarPose:
    """The hand's measured x, y and yaw (the gripper pointing down)."""
    hand = sim.hand_pose(arm)
    yaw = kinematics.hand_yaw(cameras.quat_to_matrix(hand.quaternion))
    return PlanarPose(float(hand.position[0]), float(hand.position[1]), yaw)


# --------------------------------------------------------------------------- arm motion


class MotionError(RuntimeError):
    """A move the planner refused (unreachable, too fast)."""


def follow(sim: Simulator, arm: str, plan: motions.Plan, settle_s: float = 2.0) -> None:
    """Stream a plan's waypoints to the sim at their times, then wait until the arm has
    arrived (within 0.5 mrad) or ``settle_s`` has passed."""
    if not plan.ok:
        raise MotionError(plan.reason)
    t0 = sim.time
    n_steps = np.round(np.diff(plan.times) / sim.timestep).astype(int)
    for k, q in enumerate(plan.q):
        sim.set_joint_targets(arm, q, stamp=t0 + float(plan.times[k]))
        if k < len(n_steps):
            sim.step(max(int(n_steps[k]), 1))
    goal = plan.q[-1]
    # Past the stream's end (and its loss timeout) the sim may have kept a stopping point
    # short of the goal (a stream it could not follow stops where it can): send the goal
    # once more, as a single command.
    sim.step(int(round(1.2 * STREAM_GAP_S / sim.timestep)))
    if np.abs(sim.joint_goal(arm) - goal).max() > 1e-9:
        sim.set_joint_targets(arm, goal)
    for _ in range(int(settle_s / 0.02)):
        if np.abs(sim.arm_positions(arm) - goal).max() < 5e-4:
            break
        sim.step(20)


def move_duration(q0: np.ndarray, q1: np.ndarray, fraction: float) -> float:
    """Shortest minimum-jerk duration keeping every joint within ``fraction`` of both the
    speed limits and the sim's acceleration bounds (peak acceleration of a minimum-jerk move:
    5.77 distance / duration^2)."""
    dq = np.abs(np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float))
    accel = float(np.max(np.sqrt(5.774 * dq / (fraction * MAX_ACCEL))))
    return max(motions.min_jerk_duration(q0, q1, fraction), accel)


def goto(sim: Simulator, arm: str, position: np.ndarray, yaw: float, speed: float = 0.5,
         seed: np.ndarray | None = None) -> None:
    """Joint-space (minimum-jerk) move to the hand at ``position`` pointing down at ``yaw``
    (or yaw + pi, whichever is nearer the current yaw); ``speed`` is the fraction of the
    joint speed and acceleration limits used."""
    q0 = sim.arm_positions(arm)
    yaw = ik.symmetric_yaw(yaw, hand_planar(sim, arm).theta)
    r = ik.solve_down(arm, np.asarray(position, dtype=float), yaw,
                      q0 if seed is None else seed, q_rest=ik.neutral_down(arm))
    if not r.ok:
        raise MotionError(f"cannot reach {np.round(position, 3).tolist()} at yaw "
                          f"{math.degrees(yaw):.0f} deg: {r.reason}")
    times, q = motions.min_jerk(q0, r.q, move_duration(q0, r.q, speed), STREAM_DT)
    follow(sim, arm, motions.Plan(True, "", times, q))


def line_to(sim: Simulator, arm: str, position: np.ndarray, speed: float) -> None:
    """Straight hand line from where it is to ``position``, keeping the gripper's yaw."""
    start = sim.hand_pose(arm).position
    yaw = hand_planar(sim, arm).theta
    plan = motions.cartesian_line(arm, sim.arm_positions(arm), start,
                                  np.asarray(position, dtype=float), yaw, speed, STREAM_DT)
    follow(sim, arm, plan)


def grip(sim: Simulator, arm: str, command: str, ramp_s: float, settle_s: float = 0.2) -> None:
    """"open" or "close" as a ramp of the opening over ``ramp_s`` (as the executor does:
    fingers slammed shut bite into a brick and pop it out in the simulator), then wait
    ``settle_s``."""
    if command not in ("open", "close"):
        raise ValueError(f"grip command must be 'open' or 'close', got {command!r}")
    start = sim.gripper_opening(arm)
    end = GRIPPER_OPEN if command == "open" else 0.0
    n = max(int(round(ramp_s / 0.01)), 1)
    for k in range(1, n + 1):
        sim.set_gripper(arm, start + (end - start) * k / n)
        sim.step(10)
    sim.set_gripper(arm, command)
    sim.step(int(round(settle_s / sim.timestep)))


# --------------------------------------------------------------------------- frames


@dataclass
class Frame:
    """One wrist-camera frame, the empty bench from the same pose, and the camera."""

    rgb: np.ndarray
    background: np.ndarray
    info: CameraInfo


def camera_offset(sim: Simulator, cfg: ScanConfig) -> np.ndarray:
    """The wrist camera's position in the hand frame (read from the sim)."""
    hand = sim.hand_pose(cfg.arm).matrix()
    cam = sim.camera_info(cfg.camera, cfg.width, cfg.height).position
    return np.linalg.solve(hand, np.append(cam, 1.0))[:3]


def hand_for_camera(sim: Simulator, cfg: ScanConfig, xy: Sequence[float], bench_z: float) -> np.ndarray:
    """Hand position that puts the wrist camera over ``xy`` at the scan height (gripper down
    at ``cfg.hand_yaw``)."""
    off = kinematics.down_rotation(cfg.hand_yaw) @ camera_offset(sim, cfg)
    return np.array([xy[0], xy[1], bench_z + cfg.camera_height]) - off


def scan_hand_z(sim: Simulator, cfg: ScanConfig, bench_z: float) -> float:
    """Hand z with the wrist camera at the scan height (the gripper pointing down): where
    every approach starts (thesis: 38 cm over the workbench)."""
    return bench_z + cfg.camera_height + float(camera_offset(sim, cfg)[2])


def capture(sim: Simulator, cfg: ScanConfig) -> Frame:
    """A frame and, with every brick moved out of sight for one render, the empty bench."""
    info = sim.camera_info(cfg.camera, cfg.width, cfg.height)
    rgb, _ = sim.render(cfg.camera, cfg.width, cfg.height)
    poses = {n: p for n, p in sim.object_poses().items() if n in sim.free_objects}
    for i, name in enumerate(poses):
        sim.set_object_pose(name, _HIDDEN + [0.2 * i, 0.0, 0.0])
    try:
        background, _ = sim.render(cfg.camera, cfg.width, cfg.height)
    finally:
        for name, p in poses.items():
            sim.set_object_pose(name, p.position, p.quaternion)
    return Frame(rgb, background, info)


def pixel_to_bench(info: CameraInfo, uv: np.ndarray, z: float) -> np.ndarray:
    """Base-frame points (N, 3) where the rays through pixels ``uv`` (N, 2) meet the plane z."""
    uv = np.atleast_2d(np.asarray(uv, dtype=float))
    far = cameras.backproject(uv[:, 0], uv[:, 1], np.ones(len(uv)), info.intrinsics,
                              info.position, info.quaternion)
    ray = far - info.position
    if np.any(np.abs(ray[:, 2]) < 1e-9):
        raise ValueError("a pixel ray runs parallel to the bench")
    t = (z - info.position[2]) / ray[:, 2]
    return info.position + t[:, None] * ray


# --------------------------------------------------------------------------- sightings


@dataclass(frozen=True)
class Sighting:
    """One box in one frame, located on the bench."""

    frame: int
    box: rec.Box
    pose: PlanarPose  # centre and long-axis angle (folded) in the base frame
    size: tuple[float, float]  # (long, short) m on the back-projection plane
    off_axis: float  # m between the brick and the camera's footprint: perspective grows with it
    prediction: rec.Prediction | None
    crop: rec.ObjectCrop


@dataclass
class ScannedObject:
    """A brick found by a scan: its pose from the least oblique sighting, its class by the
    votes summed over all sightings."""

    sightings: list[Sighting]
    pose: PlanarPose
    size: tuple[float, float]
    label: str | None
    votes: dict[str, int] = field(default_factory=dict)


def sightings_in(frame: Frame, index: int, bench_z: float, cfg: ScanConfig,
                 recogniser: rec.Recogniser | None,
                 rcfg: rec.RecogniserConfig = rec.DEFAULT_CONFIG) -> list[Sighting]:
    """The whole (not clipped) boxes of a frame, on the bench and recognised."""
    if recogniser is not None:
        rcfg = recogniser.config
    found = rec.extract_objects(frame.rgb, frame.background, rcfg)
    boxes, crops = [b for b, _ in found], [c for _, c in found]
    preds = recogniser.predict_many(crops) if recogniser is not None and crops else [None] * len(crops)
    out = []
    z = bench_z + cfg.plane_height
    below = np.array([frame.info.position[0], frame.info.position[1]])
    for box, crop, pred in zip(boxes, crops, preds, strict=True):
        c = np.array(box.centre)
        d = np.array([math.cos(box.angle), math.sin(box.angle)])
        n = np.array([-d[1], d[0]])
        length, width = box.size
        pts = pixel_to_bench(frame.info, np.stack([c, c + d * length / 2, c - d * length / 2,
                                                  c + n * width / 2, c - n * width / 2]), z)
        axis = pts[1] - pts[2]
        pose = PlanarPose(pts[0][0], pts[0][1], fold_pi(math.atan2(axis[1], axis[0])))
        size = (float(np.linalg.norm(axis[:2])), float(np.linalg.norm((pts[3] - pts[4])[:2])))
        out.append(Sighting(index, box, pose, size, float(np.linalg.norm(pts[0][:2] - below)),
                            pred, crop))
    return out


def merge(sightings: Sequence[Sighting], radius: float) -> list[ScannedObject]:
    """Group sightings of one brick (closer than ``radius`` on the bench) into objects."""
    groups: list[list[Sighting]] = []
    for s in sorted(sightings, key=lambda s: s.off_axis):
        xy = np.array([s.pose.x, s.pose.y])
        for g in groups:
            if np.linalg.norm(xy - [g[0].pose.x, g[0].pose.y]) < radius:
                g.append(s)
                break
        else:
            groups.append([s])
    out = []
    for g in groups:
        best = g[0]  # nearest the optical axis: the least perspective
        votes: dict[str, int] = {}
        for s in g:
            if s.prediction is not None:
                for score in s.prediction.ranking:
                    votes[score.label] = votes.get(score.label, 0) + score.votes
        label = None
        if votes:
            # Ties: the class the least oblique sighting ranked first.
            first = {sc.label: i for i, sc in enumerate(best.prediction.ranking)} if best.prediction else {}
            label = min(votes, key=lambda c: (-votes[c], first.get(c, 99)))
        out.append(ScannedObject(g, best.pose, best.size, label, votes))
    return out


@dataclass
class ScanResult:
    frames: list[Frame]
    sightings: list[Sighting]
    objects: list[ScannedObject]


def scan_points(cfg: ScanConfig) -> np.ndarray:
    """(frames, 2) camera positions along the line, one end to the other."""
    d = np.array([math.cos(cfg.line_angle), math.sin(cfg.line_angle)])
    s = np.linspace(-0.5, 0.5, cfg.frames) if cfg.frames > 1 else np.zeros(1)
    return np.asarray(cfg.line_centre) + (s * cfg.line_length)[:, None] * d


def look(sim: Simulator, cfg: ScanConfig, xy: Sequence[float], index: int = 0,
         recogniser: rec.Recogniser | None = None, bench_z: float | None = None,
         ) -> tuple[Frame, list[Sighting]]:
    """Move the wrist camera over ``xy`` at scan height, take a frame, find what is in it."""
    z = bench_height(sim) if bench_z is None else bench_z
    goto(sim, cfg.arm, hand_for_camera(sim, cfg, xy, z), cfg.hand_yaw, cfg.joint_speed)
    frame = capture(sim, cfg)
    return frame, sightings_in(frame, index, z, cfg, recogniser)


def line_scan(sim: Simulator, cfg: ScanConfig, recogniser: rec.Recogniser | None = None,
              progress: Callable[[str], None] | None = None) -> ScanResult:
    """Scan along the line (frames at each stop), back to its middle, merge the sightings."""
    z = bench_height(sim)
    frames: list[Frame] = []
    sightings: list[Sighting] = []
    points = scan_points(cfg)
    for i, xy in enumerate(points):
        if i == 0:
            frame, seen = look(sim, cfg, xy, i, recogniser, z)
        else:
            line_to(sim, cfg.arm, hand_for_camera(sim, cfg, xy, z), cfg.speed)
            frame = capture(sim, cfg)
            seen = sightings_in(frame, i, z, cfg, recogniser)
        frames.append(frame)
        sightings += seen
        if progress:
            progress(f"scan frame {i + 1}/{len(points)}: {len(seen)} objects")
    # Back along the line to its middle, ready for what comes next.
    line_to(sim, cfg.arm, hand_for_camera(sim, cfg, cfg.line_centre, z), cfg.speed)
    return ScanResult(frames, sightings, merge(sightings, cfg.merge_radius))


def match_truth(sim: Simulator, poses: Sequence[PlanarPose], radius: float = 0.04) -> dict[int, str]:
    """Which brick (by ground truth) is at each pose: index -> body name, for the poses
    within ``radius`` of a brick (the "labelled by the human" step, and scoring)."""
    truth = {b: true_pose(sim, b) for b in BRICKS if b in sim.free_objects}
    out = {}
    for i, p in enumerate(poses):
        name, dist = min(((b, math.hypot(p.x - t.x, p.y - t.y)) for b, t in truth.items()),
                         key=lambda bt: bt[1])
        if dist < radius:
            out[i] = name
    return out


@dataclass(frozen=True)
class View:
    """One labelled object crop from a rendered layout (training and held-out data)."""

    seed: int
    frame: int  # which scan position the camera was at
    label: str
    crop: rec.ObjectCrop


def new_sim(seed: int = 0, noise: bool = True) -> Simulator:
    """The grasp scene laid out for ``seed``, with sensor noise (camera RGB among it) on as
    ``lfd eval`` has it, unless ``noise`` is False."""
    sim = Simulator("grasp", seed=seed, layout=grasp_layout(seed))
    if noise:
        sim.set_sensor_noise(SensorNoise(), seed)
    return sim


def render_views(seeds: Sequence[int], cfg: ScanConfig,
                 rcfg: rec.RecogniserConfig = rec.DEFAULT_CONFIG, noise: bool = True,
                 progress: Callable[[str], None] | None = None) -> list[View]:
    """For each seed: the bricks in :func:`grasp_layout`, the wrist camera at one of the scan
    positions (in turn), every whole box cropped and labelled by the ground truth."""
    points = scan_points(cfg)
    out: list[View] = []
    sim = new_sim(noise=noise)
    try:
        z = bench_height(sim)
        for i, seed in enumerate(seeds):
            sim.reset(seed, grasp_layout(seed))
            k = i % len(points)
            goto(sim, cfg.arm, hand_for_camera(sim, cfg, points[k], z), cfg.hand_yaw,
                 cfg.joint_speed, seed=ik.neutral_down(cfg.arm))
            frame = capture(sim, cfg)
            seen = sightings_in(frame, k, z, cfg, None, rcfg)
            names = match_truth(sim, [s.pose for s in seen])
            out += [View(seed, k, names[j], s.crop) for j, s in enumerate(seen) if j in names]
            if progress and (i + 1) % 10 == 0:
                progress(f"rendered {i + 1}/{len(seeds)} layouts, {len(out)} objects")
    finally:
        sim.close()
    return out
