"""The robot behind the bridge: one abstract :class:`RobotInterface` and its MuJoCo implementation.

The interface follows the shape of lerobot's ``Robot`` (connect / disconnect, read the state,
send commands, cameras): the bridge node only talks to a ``RobotInterface``, so a real Baxter
bridge (``baxter_interface`` joint position mode, the ``/robot/limb/*/endpoint_state`` and
``/cameras/*`` topics, the wall clock) would be a second implementation of this class and the
node would not change. :class:`MujocoRobot` wraps :class:`sim_bridge.sim.Simulator`.
``sim_bridge.robot_checks.check_robot`` holds any implementation to the contract below
(names, limits, poses, clock, reaching, speed limits, hold, gripper, cameras) with small,
slow motions; ``tests/unit/test_robot_contract.py`` runs it on this one.

Conventions are those of the wire: poses in the robot base (torso) frame, quaternions
(w, x, y, z), camera poses in the optical frame (x right, y down, z forward), gripper
openings as the gap between the finger pads in metres.

This module imports MuJoCo only when a :class:`MujocoRobot` connects, so the interface and
its data types can be used without it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from protocol import baxter, cameras

# The joint state lists both arms' joints first, then the fingers; noise goes on the arms'.
N_ARM_JOINTS = len(baxter.ARMS) * len(baxter.JOINT_SUFFIXES)

if TYPE_CHECKING:
    from sim_bridge.sim import Simulator

# Finger pads: the gap between them is 8 mm + twice the per-finger opening (0-40 mm), see
# sim_bridge/models/README.md. On the wire an opening is always that gap.
PAD_GAP_CLOSED = 0.008
FINGER_TRAVEL = 0.04
PAD_GAP_OPEN = PAD_GAP_CLOSED + 2 * FINGER_TRAVEL

GripperVerb = Literal["open", "close", "position"]


class NotConnectedError(RuntimeError):
    """A read or command before ``connect`` or after ``disconnect``."""


@dataclass(slots=True)
class JointReading:
    """Joint names with positions (rad or m), velocities and efforts (N m or N), in one order."""

    names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray
    efforts: np.ndarray


@dataclass(slots=True)
class EndpointReading:
    """One arm's hand (URDF hand frame) pose in the base frame, the wrist wrench the
    environment exerts on the gripper (base frame and hand frame) and the pad gap (m).
    Vectors are plain float lists (they go straight into messages)."""

    arm: str
    position: list[float]  # x, y, z (m)
    quaternion: list[float]  # w, x, y, z
    force: list[float]  # N, base frame
    torque: list[float]  # N m, base frame, about the hand-frame origin
    force_hand: list[float]  # N, hand frame
    torque_hand: list[float]  # N m, hand frame
    gripper_opening: float  # m between the pads


@dataclass(frozen=True)
class CameraReading:
    """One camera image: RGB (H, W, 3) uint8, depth (H, W) float32 metres or None, the
    intrinsics and the optical-frame pose in the base frame."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray | None
    intrinsics: cameras.Intrinsics
    position: np.ndarray
    quaternion: np.ndarray


class RobotInterface(ABC):
    """A two-armed robot as the bridge sees it. Not thread-safe: one thread drives it (for the
    simulator that is the thread that connected it, which owns its rendering context)."""

    arms: tuple[str, ...] = baxter.ARMS

    @abstractmethod
    def connect(self) -> None:
        """Open the robot (load the model, open the connection); idempotent."""

    @abstractmethod
    def disconnect(self) -> None:
        """Release everything (renderer, connection); idempotent."""

    @property
    @abstractmethod
    def is_connected(self) -> bool: ...

    def joint_names(self, arm: str) -> tuple[str, ...]:
        """The seven commandable joints of ``arm``, in command order."""
        return baxter.arm_joint_names(arm)

    # ------------------------------------------------------------------ state
    @abstractmethod
    def read_joints(self) -> JointReading:
        """All joints the robot reports (both arms, then the fingers)."""

    @abstractmethod
    def read_endpoint(self, arm: str) -> EndpointReading:
        """Hand pose, wrist wrench and gripper opening of one arm."""

    def read_endpoints(self) -> dict[str, EndpointReading]:
        """Every arm's endpoint; implementations may compute them together (cheaper)."""
        return {arm: self.read_endpoint(arm) for arm in self.arms}

    @abstractmethod
    def is_moving(self, arm: str) -> bool:
        """Whether the arm is still travelling towards its last goal."""

    # ------------------------------------------------------------------ commands
    @abstractmethod
    def send_joint_targets(self, arm: str, positions: np.ndarray,
                           stamp: float | None = None) -> None:
        """Goal angles (7, rad, in :meth:`joint_names` order) for one arm; the robot moves
        there within its speed limits. ``stamp`` (s, robot clock): the time the goal was
        computed for, so a stream's speed survives transport jitter. Callers validate first
        (limits, finiteness)."""

    @abstractmethod
    def send_gripper(self, arm: str, command: GripperVerb, opening: float = 0.0) -> None:
        """Open, close, or move the pads to ``opening`` metres apart."""

    @abstractmethod
    def hold(self, arm: str) -> None:
        """Stop the arm where it is now."""

    # ------------------------------------------------------------------ cameras
    @property
    @abstractmethod
    def cameras(self) -> list[str]:
        """Names of the cameras :meth:`read_camera` accepts."""

    @abstractmethod
    def read_camera(self, name: str, width: int, height: int, depth: bool = False) -> CameraReading:
        """One frame of camera ``name`` at ``width`` x ``height`` (with depth if asked)."""

    # ------------------------------------------------------------------ time
    @abstractmethod
    def time_ns(self) -> int:
        """The robot's clock (ns): sim time for a simulator, wall time for a real robot."""

    @abstractmethod
    def advance(self, seconds: float) -> None:
        """Let ``seconds`` of robot time pass: a simulator integrates physics (instantly);
        a real robot's time passes by itself, so a real bridge sleeps."""


class MujocoRobot(RobotInterface):
    """The simulated Baxter (``sim_bridge.sim.Simulator``) as a :class:`RobotInterface`, plus
    what only a simulation has: the teaching puppet, mocap bodies and ground truth.

    ``connect`` builds the simulator, so call it from the thread that will render (the EGL
    context belongs to it). Joint and endpoint states are computed here from MuJoCo's arrays
    with precomputed indices and plain float arithmetic, with the simulator's formulas: its
    per-call methods cost ~200 us per arm, a third of the physics budget at 100 Hz.
    ``tests/integration/test_sim_bridge_node.py`` checks both agree with ``Simulator``."""

    def __init__(self, scene: str = "assembly", seed: int = 0, layout: str = "default",
                 sensor_noise: bool = False) -> None:
        self.scene = scene
        self.seed = seed
        self.layout = layout  # sim_bridge.scene.LAYOUTS: where reset() may put the blocks
        self.sensor_noise = sensor_noise  # sim.SensorNoise on cameras, joint angles and wrist F/T
        self.sim: Simulator | None = None

    # ------------------------------------------------------------------ lifecycle
    def connect(self) -> None:
        if self.sim is not None:
            return
        from sim_bridge.scene import named_layout
        from sim_bridge.sensors import SensorNoise
        from sim_bridge.sim import Simulator

        self.sim = sim = Simulator(self.scene, seed=self.seed)
        if self.layout != "default":
            sim.layout = named_layout(self.layout, sim.objects.movable)
            sim.reset(self.seed)
        if self.sensor_noise:
            sim.set_sensor_noise(SensorNoise(), seed=self.seed)
        m, d = sim.model, sim.data
        base = sim.base_in_world
        self._p0 = base.position.tolist()
        self._r0t = cameras.quat_to_matrix(base.quaternion).T.ravel().tolist()
        self._r0_identity = bool(np.allclose(self._r0t, np.eye(3).ravel(), atol=0, rtol=0))
        # Per arm: sensor addresses, F/T and hand site ids, hand body id, the gripper
        # subtree's weight (world frame; a model constant), the finger joints' qpos addresses.
        self._arm_ids = []
        for a in self.arms:
            bid = m.body(f"{a}_hand").id
            weight = (float(m.body_subtreemass[bid]) * np.asarray(m.opt.gravity)).tolist()
            self._arm_ids.append((
                int(m.sensor_adr[m.sensor(f"{a}_ft_force").id]),
                int(m.sensor_adr[m.sensor(f"{a}_ft_torque").id]),
                m.site(f"{a}_ft").id, m.site(f"{a}_hand").id, bid, weight,
                [int(m.jnt_qposadr[m.joint(f"{a}_gripper_{f}_finger_joint").id]) for f in "lr"]))
        # Joint state in Simulator.joint_names' order (both arms, then the fingers).
        self._names = sim.joint_names
        self._qidx = np.array([m.jnt_qposadr[m.joint(n).id] for n in self._names])
        self._didx = np.array([m.jnt_dofadr[m.joint(n).id] for n in self._names])
        # Views of MjData's arrays, taken once: each attribute read builds a new array object
        # (~70 ns). The Simulator keeps its MjData for life (reset() works in place).
        self._qpos, self._qvel = d.qpos, d.qvel
        self._qfrc_act, self._qfrc_grav = d.qfrc_actuator, d.qfrc_gravcomp
        self._sensordata, self._site_xmat, self._site_xpos = d.sensordata, d.site_xmat, d.site_xpos
        self._subtree_com = d.subtree_com
        self._tare_from_sim()

    def _tare_from_sim(self) -> None:
        """Take the simulator's tare: our untared reading minus its tared one, per arm (both
        read without noise: a tare is taken once, so a noisy one would bias every reading)."""
        sim = self.sim
        assert sim is not None
        self._tare = [[0.0] * 6 for _ in self.arms]
        noise, sim.noise = sim.noise, None
        try:
            ours = self.read_endpoints()
            tares = []
            for arm in self.arms:
                w = sim.wrist_wrench(arm, "hand")
                got = ours[arm].force_hand + ours[arm].torque_hand
                tares.append([float(g - v) for g, v in zip(got, [*w.force, *w.torque],
                                                             strict=True)])
        finally:
            sim.noise = noise
        self._tare = tares

    def disconnect(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    @property
    def is_connected(self) -> bool:
        return self.sim is not None

    def _s(self) -> Simulator:
        if self.sim is None:
            raise NotConnectedError("MujocoRobot is not connected")
        return self.sim

    def reset(self, seed: int | None = None) -> None:
        """New seeded layout, arms home, sensors tared."""
        self._s().reset(self.seed if seed is None else seed)
        self._tare_from_sim()

    # ------------------------------------------------------------------ state
    def read_joints(self) -> JointReading:
        # Simulator.joint_state's formula (effort = servo + gravity compensation torque).
        sim = self._s()
        i = self._didx
        q = self._qpos[self._qidx]  # a new array (fancy index): noise may go in place
        noise = sim.noise
        if noise is not None and noise.joint_std > 0:
            q[:N_ARM_JOINTS] += noise.joint_std * sim.noise_draw(N_ARM_JOINTS)
        # Add over all dofs, then gather: one fancy index instead of two.
        return JointReading(self._names, q, self._qvel[i], (self._qfrc_act + self._qfrc_grav)[i])

    def read_endpoints(self) -> dict[str, EndpointReading]:
        """Both arms, in plain floats: on 3-vectors a numpy call costs more than the maths
        (``np.cross`` alone took 45 us). The wrench is ``Simulator.wrist_wrench``'s:
        F = -F_s - R^T m g, T = -T_s - R^T (c x m g), minus the tare, with R the F/T site's
        rotation and c the gripper subtree's centre of mass about the site; base-frame values
        are R0^T R times those (R0: the torso in the world)."""
        sim = self._s()
        # White F/T noise as Simulator.wrist_wrench adds it: on the hand-frame wrench, which
        # the base-frame one is rotated from.
        noise = sim.noise
        wrench_noise = None if noise is None else (
            sim.noise_draw(6 * len(self.arms)).reshape(-1, 2, 3)
            * [[noise.force_std], [noise.torque_std]]).tolist()
        # One tolist per small array (a numpy call costs ~1 us, a list index ~30 ns); of
        # subtree_com (every body) only the two hands' rows: a float object costs ~20 ns.
        sd, xmat = self._sensordata.tolist(), self._site_xmat.tolist()
        xpos, qpos, com = self._site_xpos.tolist(), self._qpos.tolist(), self._subtree_com
        r0t, r0_identity = self._r0t, self._r0_identity
        p0x, p0y, p0z = self._p0
        out = {}
        for k, (arm, (fa, ta, sid, hid, bid, (wx, wy, wz), fingers), tare) in enumerate(zip(
                self.arms, self._arm_ids, self._tare, strict=True)):
            fsx, fsy, fsz = sd[fa:fa + 3]
            tsx, tsy, tsz = sd[ta:ta + 3]
            r = xmat[sid]
            cx, cy, cz = com[bid].tolist()
            px, py, pz = xpos[sid]
            lx, ly, lz = cx - px, cy - py, cz - pz
            mx, my, mz = ly * wz - lz * wy, lz * wx - lx * wz, lx * wy - ly * wx  # lever x weight
            fh = [-fsx - (r[0] * wx + r[3] * wy + r[6] * wz) - tare[0],
                  -fsy - (r[1] * wx + r[4] * wy + r[7] * wz) - tare[1],
                  -fsz - (r[2] * wx + r[5] * wy + r[8] * wz) - tare[2]]
            th = [-tsx - (r[0] * mx + r[3] * my + r[6] * mz) - tare[3],
                  -tsy - (r[1] * mx + r[4] * my + r[7] * mz) - tare[4],
                  -tsz - (r[2] * mx + r[5] * my + r[8] * mz) - tare[5]]
            if wrench_noise is not None:
                (nfx, nfy, nfz), (ntx, nty, ntz) = wrench_noise[k]
                fh = [fh[0] + nfx, fh[1] + nfy, fh[2] + nfz]
                th = [th[0] + ntx, th[1] + nty, th[2] + ntz]
            hx, hy, hz = xpos[hid]
            rh = xmat[hid]
            gap = PAD_GAP_CLOSED + qpos[fingers[0]] + qpos[fingers[1]]  # 8 mm + both fingers
            fw, tw = _mat_vec(r, fh), _mat_vec(r, th)  # world frame
            hand = [hx - p0x, hy - p0y, hz - p0z]
            if r0_identity:  # the usual case: the torso is world-aligned
                out[arm] = EndpointReading(arm, hand, _mat_quat(rh), fw, tw, fh, th, gap)
            else:
                out[arm] = EndpointReading(arm, _mat_vec(r0t, hand), _mat_quat(_mat_mat(r0t, rh)),
                                           _mat_vec(r0t, fw), _mat_vec(r0t, tw), fh, th, gap)
        return out

    def read_endpoint(self, arm: str) -> EndpointReading:
        baxter.arm_joint_names(arm)  # validates the arm name
        return self.read_endpoints()[arm]

    def is_moving(self, arm: str) -> bool:
        sim = self._s()
        return bool(np.max(np.abs(sim.joint_goal(arm) - sim.joint_targets(arm))) > 1e-6)

    # ------------------------------------------------------------------ commands
    def send_joint_targets(self, arm: str, positions: np.ndarray,
                           stamp: float | None = None) -> None:
        self._s().set_joint_targets(arm, positions, stamp)

    def send_gripper(self, arm: str, command: GripperVerb, opening: float = 0.0) -> None:
        sim = self._s()
        if command == "position":
            if not math.isfinite(opening):
                raise ValueError(f"gripper opening must be finite, got {opening!r}")
            per_finger = (opening - PAD_GAP_CLOSED) / 2.0
            sim.set_gripper(arm, min(max(per_finger, 0.0), FINGER_TRAVEL))
        else:
            sim.set_gripper(arm, command)

    def hold(self, arm: str) -> None:
        self._s().hold(arm)

    # ------------------------------------------------------------------ cameras
    @property
    def cameras(self) -> list[str]:
        return self._s().camera_names()

    def read_camera(self, name: str, width: int, height: int, depth: bool = False) -> CameraReading:
        sim = self._s()
        rgb, dep = sim.render(name, width, height, depth=depth)
        info = sim.camera_info(name, width, height)
        return CameraReading(name, rgb, dep, info.intrinsics, info.position, info.quaternion)

    # ------------------------------------------------------------------ time
    def time_ns(self) -> int:
        return int(round(self._s().time * 1e9))

    def advance(self, seconds: float) -> None:
        self.step(int(round(seconds / self._s().timestep)))

    def step(self, n: int) -> None:
        """``n`` physics steps of 1 ms."""
        self._s().step(n)

    # ------------------------------------------------------------------ simulation only
    def has_body(self, name: str) -> bool:
        """Whether the scene has a mocap body ``name`` (puppet parts, teacher bricks)."""
        return name in self._s().mocap_bodies

    def pose_puppet(self, points: Mapping[str, Sequence[float]]) -> None:
        """Pose the teaching puppet (base-frame points; names as ``Simulator.pose_puppet``)."""
        self._s().pose_puppet(points)

    def set_mocap(self, name: str, position: Sequence[float],
                  quaternion: Sequence[float] | None = None) -> None:
        self._s().set_mocap(name, np.asarray(position, dtype=float),
                            None if quaternion is None else np.asarray(quaternion, dtype=float))

    def truth(self) -> dict[str, tuple[list[float], list[float]]]:
        """Ground-truth base-frame (position, quaternion) of every free object and mocap body
        (``Simulator.object_poses``; read directly when the torso is world-aligned, cheaper)."""
        sim = self._s()
        if not self._r0_identity:
            return {k: (p.position.tolist(), p.quaternion.tolist())
                    for k, p in sim.object_poses().items()}
        d = sim.data
        p0x, p0y, p0z = self._p0
        out = {}
        qpos = d.qpos
        for name, adr in sim.free_objects.items():
            x, y, z, *q = qpos[adr:adr + 7].tolist()
            out[name] = ([x - p0x, y - p0y, z - p0z], _unit(q))
        for name, mid in sim.mocap_bodies.items():
            x, y, z = d.mocap_pos[mid].tolist()
            out[name] = ([x - p0x, y - p0y, z - p0z], _unit(d.mocap_quat[mid].tolist()))
        return out

    def warnings(self) -> dict[str, int]:
        return self._s().warnings()


def _mat_vec(r: list[float], v: list[float]) -> list[float]:
    """A row-major 3x3 matrix (9 floats) times a 3-vector, in plain floats."""
    x, y, z = v
    return [r[0] * x + r[1] * y + r[2] * z, r[3] * x + r[4] * y + r[5] * z,
            r[6] * x + r[7] * y + r[8] * z]


def _mat_mat(a: list[float], b: list[float]) -> list[float]:
    """Product of two row-major 3x3 matrices (9 floats each)."""
    return [a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j]
            for i in range(3) for j in range(3)]


def _mat_quat(r: list[float]) -> list[float]:
    """Unit quaternion (w, x, y, z), w >= 0, of a row-major rotation matrix (Shepperd's
    method, as ``cameras.matrix_to_quat``, in plain floats)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    t = r00 + r11 + r22
    if t > 0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s]
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = [(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s]
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = [(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = [(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0:
        n = -n
    return [q[0] / n, q[1] / n, q[2] / n, q[3] / n]


def _unit(q: list[float]) -> list[float]:
    n = math.sqrt(sum(v * v for v in q))
    return [v / n for v in q]
