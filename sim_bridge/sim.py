"""The simulated Baxter: a MuJoCo core with no Zenoh and no asyncio (the bridge node wraps it).

Frames: every pose this module returns or accepts is in the robot **base frame**, which is
the URDF torso frame (x forward, y left, z up). The model places the torso at a fixed world
pose on its pedestal; :attr:`Simulator.base_in_world` gives it. Quaternions are (w, x, y, z).

Joint servo: ``set_joint_targets`` sets a goal; inside the sim the joint target moves towards
it at no more than Baxter's speed limit (``protocol.baxter.MAX_SPEED``) with a bounded
acceleration (:data:`MAX_ACCEL`), and a stiff PD servo tracks that target: MuJoCo
``intvelocity`` (position) + ``velocity`` (speed feed-forward) + ``motor`` (inertial
feed-forward) actuators, their sum clamped to Baxter's torque limits, gravity compensated
passively like Baxter's own model. The rate limiter updates once per control chunk of
:data:`CONTROL_CHUNK` physics steps (MuJoCo integrates the target in between), so the Python
cost per physics step stays small.

Wrist wrench: the force and torque the environment exerts on the gripper (pressing down on
the table reads +z in the base frame), gravity-compensated and tared; see
:meth:`Simulator.wrist_wrench`.

Cameras: :meth:`Simulator.render` gives RGB and metric depth; :meth:`Simulator.camera_info`
the intrinsics and the optical-frame pose (x right, y down, z forward) in the base frame.

The sensors themselves (wrist F/T, cameras, their noise) are :mod:`sim_bridge.sensors`; the
scenes, the object layouts and the ground-truth :func:`~sim_bridge.scene.seated` are
:mod:`sim_bridge.scene`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import mujoco  # noqa: E402

from protocol import (
    baxter,  # noqa: E402
    cameras,  # noqa: E402
)
from sim_bridge.objects import Pose, SceneObjects  # noqa: E402
from sim_bridge.scene import Layout, default_layout, resolve_scene  # noqa: E402
from sim_bridge.sensors import (  # noqa: E402
    CameraInfo,
    Offscreen,
    SensorNoise,
    Wrench,
    WristSensors,
    as_slice,
    image_noise,
)

TIMESTEP = 0.001  # s; the scenes are written for a 1 kHz physics step
CONTROL_CHUNK = 10  # physics steps per rate-limiter update (10 ms)
# Joint target acceleration bound (rad/s^2), per joint suffix: the servo then tracks a
# speed-limited move within a degree without saturating Baxter's torque limits.
MAX_ACCEL = np.array([6.0, 6.0, 8.0, 8.0, 16.0, 16.0, 16.0])
GRIPPER_OPEN = 0.04  # m, per-finger opening when fully open
GRIPPER_CLOSED = 0.0
# Tool centre point (between the finger pads) along the hand frame's z axis, metres.
GRIPPER_TCP_OFFSET = 0.055
# Joint commands closer together than this (sim time) are a stream (>= 20 Hz): the goal has
# a velocity, and is extrapolated with it until the next command is due.
STREAM_GAP_S = 0.05
TARE_SETTLE_S = 0.2  # s of physics before the wrist sensors are tared in reset()
_TOL2 = 1e-18  # squared: "arrived" when every joint is within 1e-9 rad and at rest

_WARNING_NAMES = {int(w): name.removeprefix("mjWARN_").lower()
                  for name, w in mujoco.mjtWarning.__members__.items() if name != "mjNWARNING"}


@dataclass(frozen=True)
class JointStateSample:
    """Names, positions (rad or m), velocities and efforts (N m or N) of the arm joints
    (``right_s0 … right_w2``, ``left_s0 … left_w2``) followed by the four finger joints."""

    names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray
    efforts: np.ndarray


class Simulator:
    """The MuJoCo Baxter. ``scene`` is "assembly", "teach", "grasp" or a path to an MJCF file
    that includes ``baxter.xml``. ``reset(seed)`` is called once on construction."""

    def __init__(self, scene: str | os.PathLike[str] = "assembly", seed: int = 0,
                 layout: Layout | None = None) -> None:
        self.scene_path = resolve_scene(scene)
        self.model = mujoco.MjModel.from_xml_path(str(self.scene_path))
        self.data = mujoco.MjData(self.model)
        m = self.model
        if abs(m.opt.timestep - TIMESTEP) > 1e-12:
            raise ValueError(f"{self.scene_path.name}: timestep {m.opt.timestep} s, expected {TIMESTEP}")
        self._renderer: Offscreen | None = None

        torso = m.body("torso").id
        self._torso_id = torso
        # The torso is welded to the world: its pose is a constant of the model.
        mujoco.mj_kinematics(m, self.data)
        self._p0 = self.data.xpos[torso].copy()
        self._r0 = self.data.xmat[torso].reshape(3, 3).copy()
        self._q0 = self.data.xquat[torso].copy()
        self._home_key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")

        # Arm joints: index arrays into qpos/qvel, act (target) and ctrl (rate, feed-forward).
        self.arm_names = {arm: baxter.arm_joint_names(arm) for arm in baxter.ARMS}
        names = [n for arm in baxter.ARMS for n in self.arm_names[arm]]
        self._q_adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in names])
        self._v_adr = np.array([m.jnt_dofadr[m.joint(n).id] for n in names])
        self._act_adr = np.array([m.actuator_actadr[m.actuator(n).id] for n in names])
        self._ctrl_pos = np.array([m.actuator(n).id for n in names])
        self._ctrl_vel = np.array([m.actuator(f"{n}_vel").id for n in names])
        self._ctrl_ff = np.array([m.actuator(f"{n}_ff").id for n in names])
        # The hot path writes each actuator group as one slice (baxter.xml groups them).
        self._act_sl = as_slice(self._act_adr)
        self._pos_sl = as_slice(self._ctrl_pos)
        self._vel_sl = as_slice(self._ctrl_vel)
        self._ff_sl = as_slice(self._ctrl_ff)
        # Cached views into MjData and the step size, for the hot path.
        self._act = self.data.act
        self._ctrl = self.data.ctrl
        self._dt = float(m.opt.timestep)
        self._acc_buf = np.zeros(m.nv)  # scratch for the inertial feed-forward M(q) a
        self._tau_buf = np.zeros(m.nv)
        self._vmax = np.tile(baxter.MAX_SPEED, 2)
        self._vmin = -self._vmax
        self._amax = np.tile(MAX_ACCEL, 2)
        # Planning deceleration: 80% of the bound, leaving room for the chunked update.
        self._two_a = 2.0 * 0.8 * self._amax
        self._dv_k, self._dv_max, self._dv_min = 0, self._amax, -self._amax
        self._lower = np.tile(baxter.LOWER, 2)
        self._upper = np.tile(baxter.UPPER, 2)
        self._arm_slice = {"right": slice(0, 7), "left": slice(7, 14)}
        self._arm_index = {"right": 0, "left": 1}
        self._arm_slices = (slice(0, 7), slice(7, 14))
        self._lower_arm = {a: self._lower[sl].copy() for a, sl in self._arm_slice.items()}
        self._upper_arm = {a: self._upper[sl].copy() for a, sl in self._arm_slice.items()}

        self.finger_names = tuple(f"{arm}_gripper_{s}_finger_joint" for arm in baxter.ARMS for s in ("l", "r"))
        self._finger_q = np.array([m.jnt_qposadr[m.joint(n).id] for n in self.finger_names])
        self._finger_v = np.array([m.jnt_dofadr[m.joint(n).id] for n in self.finger_names])
        self._finger_ctrl = {arm: np.array([m.actuator(f"{arm}_gripper_{s}").id for s in ("l", "r")])
                             for arm in baxter.ARMS}
        self.joint_names = tuple(names) + self.finger_names

        self._hand_site = {arm: m.site(f"{arm}_hand").id for arm in baxter.ARMS}
        self._wrist = WristSensors(m, self.data, self._r0)
        self.noise: SensorNoise | None = None  # set_sensor_noise() turns it on
        self._noise_rng = np.random.default_rng(seed)

        # Objects: bodies with a free joint (bricks) and mocap bodies (puppet, teacher bricks).
        self.objects = SceneObjects(m, self.data, self._p0, self._r0, self._q0)
        self.free_objects = self.objects.free_objects
        self.mocap_bodies = self.objects.mocap_bodies
        self.layout = layout or default_layout(self.objects.movable)

        self._goal = np.zeros(14)
        self._v_cmd = np.zeros(14)
        # Streamed goals: their velocity (from successive commands), the time of each arm's
        # last command and the interval between its last two.
        self._v_goal = np.zeros(14)
        self._goal_eff = np.zeros(14)
        self._cmd_t = [-math.inf, -math.inf]  # arrival (sim time) of each arm's last command
        self._cmd_stamp = [-math.inf, -math.inf]  # the time that command was computed for
        self._cmd_dt = [0.0, 0.0]
        # How long after its last command a stream counts as ended: 1.5 times the longer of
        # its last two intervals, so a controller that alternates (10 ms, 20 ms: targets
        # between regular ticks) is not taken for one that stopped at every long gap.
        self._cmd_wait = [0.0, 0.0]
        self._goal_moving = [False, False]
        self._unconfirmed = [False, False]  # a stream ended but not yet known to be lost
        self._moving = False
        self.reset(seed)

    # ------------------------------------------------------------------ frames
    @property
    def base_in_world(self) -> Pose:
        """The torso (base) frame's pose in the MuJoCo world frame."""
        return Pose(self._p0.copy(), self._q0.copy())

    def _base_rt(self) -> tuple[np.ndarray, np.ndarray]:
        return self._p0, self._r0

    def world_to_base(self, p_world: np.ndarray, r_world: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray | None]:
        """A world point (and optionally rotation) in the base frame."""
        p0, r0 = self._base_rt()
        p = r0.T @ (np.asarray(p_world, dtype=float) - p0)
        return p, (None if r_world is None else r0.T @ r_world)

    def base_to_world(self, p_base: np.ndarray, r_base: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray | None]:
        """A base-frame point (and optionally rotation) in the world frame."""
        p0, r0 = self._base_rt()
        p = r0 @ np.asarray(p_base, dtype=float) + p0
        return p, (None if r_base is None else r0 @ r_base)

    # ------------------------------------------------------------------ time and stepping
    @property
    def time(self) -> float:
        """Simulated time in seconds since the last reset."""
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps of 1 ms. The joint-target rate limiter runs once per
        chunk of up to :data:`CONTROL_CHUNK` steps; MuJoCo integrates the targets between.
        The wrist F/T sensors read the mean over each chunk, not its last step (see
        :meth:`~sim_bridge.sensors.WristSensors.step_chunk`)."""
        wrist = self._wrist
        while n > 0:
            k = min(n, CONTROL_CHUNK)
            if self._moving:
                self._update_rates(k)
            wrist.step_chunk(k)
            n -= k

    def _update_rates(self, k: int) -> None:
        """Choose joint target speeds for the next ``k`` steps: an acceleration-bounded,
        speed-limited approach to the goal that arrives exactly (trapezoidal profile).
        Written for few numpy calls (each costs ~1 us on 14-vectors): it runs every 10 ms
        while an arm moves."""
        horizon = k * self._dt
        if k != self._dv_k:  # per-chunk speed change bound, cached for the usual chunk size
            self._dv_k, self._dv_max = k, self._amax * horizon
            self._dv_min = -self._dv_max
        goal = self._goal
        if self._goal_moving[0] or self._goal_moving[1]:
            # Streamed goals: extrapolate each at its velocity until the next command is due
            # (1.5 times the longer of its last two intervals, for jitter); if none came,
            # the stream has ended and the last command is the goal again (so the arm ends
            # exactly where it was sent).
            now = self.data.time
            goal = self._goal_eff
            goal[:] = self._goal
            for i, sl in enumerate(self._arm_slices):
                if self._goal_moving[i]:
                    age = now - self._cmd_t[i]
                    if age > self._cmd_wait[i] + 1e-9:
                        self._v_goal[sl] = 0.0
                        self._goal_moving[i] = False
                        self._unconfirmed[i] = True
                        goal[sl] = self._goal[sl]
                    elif age > 0.0:
                        goal[sl] += self._v_goal[sl] * age
        if self._unconfirmed[0] or self._unconfirmed[1]:
            # A stream silent for longer than any stream's interval is lost (a cut link, a
            # dead controller), not paused between commands: an arm still moving away from
            # its last goal stops where it can instead of coming back to it.
            now = self.data.time
            for i, sl in enumerate(self._arm_slices):
                if self._unconfirmed[i] and now - self._cmd_t[i] > STREAM_GAP_S:
                    self._unconfirmed[i] = False
                    self._end_stream(sl)
                    goal[sl] = self._goal[sl]
        err = goal - self._act[self._act_sl]
        dist = np.abs(err)
        # Relative to the (moving) goal: the fastest speed from which the target can still
        # stop at it or, within one chunk, the speed that lands on it exactly; plus the goal's
        # own speed; within the speed limit.
        v_rel = np.copysign(np.minimum(dist / horizon, np.sqrt(self._two_a * dist)), err)
        v_des = np.minimum(np.maximum(self._v_goal + v_rel, self._vmin), self._vmax)
        dv = np.minimum(np.maximum(v_des - self._v_cmd, self._dv_min), self._dv_max)
        v = self._v_cmd + dv
        self._v_cmd = v
        ctrl = self._ctrl
        ctrl[self._pos_sl] = v
        ctrl[self._vel_sl] = v
        if dv @ dv > 0.0:
            # Inertial feed-forward: the target's velocity steps by dv at the chunk start;
            # asking the joints for the mean acceleration dv / horizon over the chunk (through
            # the full mass matrix, so coupled joints help each other) removes most servo lag.
            self._acc_buf[self._v_adr] = dv / horizon
            mujoco.mj_mulM(self.model, self.data, self._tau_buf, self._acc_buf)
            ctrl[self._ff_sl] = self._tau_buf[self._v_adr]
        else:
            ctrl[self._ff_sl] = 0.0
        if dist @ dist < _TOL2 and v @ v < _TOL2:
            self._stop_rates()

    def _end_stream(self, sl: slice) -> None:
        """A stream of goals ended (the controller stopped, or its link went): each joint
        keeps the last command as its goal if the target can still stop there, and otherwise
        stops as soon as it can (at the planning deceleration, where it is then) rather than
        overshoot and come back to a goal it has already passed."""
        v = self._v_cmd[sl]
        stop = self._act[self._act_sl][sl] + v * np.abs(v) / self._two_a[sl]
        passed = (self._goal[sl] - stop) * v < 0.0
        self._goal[sl] = np.where(passed, np.minimum(np.maximum(stop, self._lower[sl]), self._upper[sl]),
                                  self._goal[sl])

    def _stop_rates(self) -> None:
        d = self.data
        self._v_cmd = np.zeros(14)
        d.ctrl[self._pos_sl] = 0.0
        d.ctrl[self._vel_sl] = 0.0
        d.ctrl[self._ff_sl] = 0.0
        self._moving = False

    # ------------------------------------------------------------------ commands
    def _arm(self, arm: str) -> slice:
        try:
            return self._arm_slice[arm]
        except KeyError:
            raise ValueError(f"unknown arm {arm!r}; expected one of {baxter.ARMS}") from None

    def set_joint_targets(self, arm: str, q: Sequence[float] | np.ndarray,
                          stamp: float | None = None) -> None:
        """Goal joint angles (7, rad) for one arm, clamped to the joint limits. The sim's
        joint target moves there at Baxter's speed limits.

        Goals may be streamed (a trajectory sampled at 20 Hz or faster, e.g. the executor's
        100 Hz): commands that follow each other within :data:`STREAM_GAP_S` give the goal a
        velocity; the target follows the goal extrapolated at that velocity until the next
        command is due, without the lag a stop-at-every-goal profile would add. When the
        commands stop (1.5 times the longer of the last two intervals), the last one is the
        goal. Once they have stopped for longer than any stream's interval
        (:data:`STREAM_GAP_S`: the stream is lost, e.g. a cut link), an arm still moving away
        from that goal stops as soon as it can rather than come back to it.

        ``stamp`` (s, sim clock) is the time the command was computed for (its header stamp):
        the goal's speed is measured between stamps rather than between arrivals, so
        commands that arrive bunched (transport jitter, a busy controller) still give the
        speed they were sent at. Without it, arrival times are used."""
        sl = self._arm(arm)
        q = np.asarray(q, dtype=float)
        # dot, not sum/isfinite: a BLAS call is the cheapest reduction on a 7-vector, and this
        # runs at 100 Hz per arm. Any NaN or inf makes it non-finite.
        if q.shape != (7,) or not math.isfinite(q @ q):
            raise ValueError(f"expected 7 finite joint angles, got {q!r}")
        i = self._arm_index[arm]
        old = self._goal[sl].copy()
        # minimum/maximum, not np.clip (several times slower on small arrays).
        goal = np.minimum(np.maximum(q, self._lower_arm[arm]), self._upper_arm[arm], out=self._goal[sl])
        now = self.data.time
        t_cmd = now if stamp is None else stamp
        gap = t_cmd - self._cmd_stamp[i]
        if 0.0 < gap <= STREAM_GAP_S:
            vmax = self._vmax[sl]
            self._v_goal[sl] = np.minimum(np.maximum((goal - old) / gap, -vmax), vmax)
            before = self._cmd_dt[i] if self._goal_moving[i] else 0.0
            self._cmd_dt[i] = gap
            self._cmd_wait[i] = 1.5 * max(gap, before)
            self._goal_moving[i] = True
        elif gap != 0.0:  # a pause, or stamps that went back (a new controller): no stream
            self._v_goal[sl] = 0.0
            self._goal_moving[i] = False
        self._cmd_t[i] = now
        self._cmd_stamp[i] = t_cmd
        self._unconfirmed[i] = False
        self._moving = True

    def hold(self, arm: str) -> None:
        """Stop the arm where it is now: target and goal jump to the measured joint angles
        (so a force-guarded stop does not keep pushing towards the old goal)."""
        sl = self._arm(arm)
        d = self.data
        q = np.clip(d.qpos[self._q_adr[sl]], self._lower[sl], self._upper[sl])
        d.act[self._act_adr[sl]] = q
        self._goal[sl] = q
        self._v_cmd[sl] = 0.0
        self._v_goal[sl] = 0.0
        i = self._arm_index[arm]
        self._cmd_t[i] = self._cmd_stamp[i] = -math.inf
        self._goal_moving[i] = False
        self._unconfirmed[i] = False
        d.ctrl[self._ctrl_pos[sl]] = 0.0
        d.ctrl[self._ctrl_vel[sl]] = 0.0
        d.ctrl[self._ctrl_ff[sl]] = 0.0

    def joint_targets(self, arm: str) -> np.ndarray:
        """The sim's current (rate-limited) joint target for one arm."""
        return self.data.act[self._act_adr[self._arm(arm)]].copy()

    def joint_goal(self, arm: str) -> np.ndarray:
        """The last goal given by :meth:`set_joint_targets` (clamped)."""
        return self._goal[self._arm(arm)].copy()

    def set_gripper(self, arm: str, command: str | float) -> None:
        """Gripper command: "open", "close", or a per-finger opening in metres in [0, 0.04]
        (the gap between the pads is 8 mm + twice that). Closing on an object squeezes it
        with up to the finger servo's force limit (25 N per finger)."""
        self._arm(arm)
        if isinstance(command, str):
            table = {"open": GRIPPER_OPEN, "close": GRIPPER_CLOSED, "closed": GRIPPER_CLOSED}
            if command.lower() not in table:
                raise ValueError(f"gripper command must be 'open', 'close' or metres, got {command!r}")
            value = table[command.lower()]
        else:
            value = float(command)
            if not math.isfinite(value):
                raise ValueError(f"gripper opening must be finite, got {command!r}")
        self.data.ctrl[self._finger_ctrl[arm]] = min(max(value, GRIPPER_CLOSED), GRIPPER_OPEN)

    def gripper_opening(self, arm: str) -> float:
        """Measured per-finger opening (m), the mean of the two fingers."""
        self._arm(arm)
        i = 0 if arm == "right" else 2
        return float(np.mean(self.data.qpos[self._finger_q[i:i + 2]]))

    # ------------------------------------------------------------------ state
    def joint_state(self) -> JointStateSample:
        """All 14 arm joints then the 4 finger joints. Efforts are the servo torque plus the
        gravity compensation torque (what Baxter's joint torque sensors report)."""
        d = self.data
        q = np.concatenate([d.qpos[self._q_adr], d.qpos[self._finger_q]])
        dof = np.concatenate([self._v_adr, self._finger_v])
        v = d.qvel[dof].copy()
        effort = d.qfrc_actuator[dof] + d.qfrc_gravcomp[dof]
        if self.noise is not None and self.noise.joint_std > 0:
            q[:14] += self._noise_rng.normal(0.0, self.noise.joint_std, 14)
        return JointStateSample(self.joint_names, q, v, effort)

    def arm_positions(self, arm: str) -> np.ndarray:
        """Measured joint angles (7) of one arm."""
        return self.data.qpos[self._q_adr[self._arm(arm)]].copy()

    def hand_pose(self, arm: str) -> Pose:
        """Pose of the URDF hand frame in the base frame (what ``forward_kinematics`` gives)."""
        self._arm(arm)
        d = self.data
        sid = self._hand_site[arm]
        p, r = self.world_to_base(d.site_xpos[sid], d.site_xmat[sid].reshape(3, 3))
        return Pose(p, cameras.matrix_to_quat(r))

    def gripper_pose(self, arm: str) -> Pose:
        """Pose of the gripper's tool centre point (between the finger pads) in the base frame."""
        hand = self.hand_pose(arm)
        r = cameras.quat_to_matrix(hand.quaternion)
        return Pose(hand.position + r[:, 2] * GRIPPER_TCP_OFFSET, hand.quaternion)

    def tare(self, arm: str | None = None) -> None:
        """Zero the wrist sensor(s) at the current reading (call with the gripper empty and the
        arm at rest). The analytic gravity compensation already removes the gripper's weight;
        the tare takes out what is left (servo and contact-solver residue), like taring a real
        F/T sensor."""
        for a in (baxter.ARMS if arm is None else (arm,)):
            self._arm(a)
            self._wrist.tare(a)

    def wrist_wrench(self, arm: str, frame: str = "hand") -> Wrench:
        """Force (N) and torque (N m) the environment exerts on the gripper, measured by the
        wrist F/T sensor between W2 and the gripper, gravity-compensated and tared (~0 at rest
        with the gripper empty). Torque is about the hand-frame origin. ``frame="base"``
        rotates both into the base frame: pressing the gripper down on the table reads
        +z force there."""
        self._arm(arm)
        return self._wrist.wrench(arm, frame, self.noise, self._noise_rng)

    def object_poses(self) -> dict[str, Pose]:
        """Ground-truth base-frame poses of the free objects (bricks) and the mocap bodies
        (puppet parts, the teacher's bricks)."""
        return self.objects.poses()

    def set_object_pose(self, name: str, position: np.ndarray, quaternion: np.ndarray | None = None) -> None:
        """Teleport a free object (base frame) and zero its velocity (tests, scripted setups)."""
        self.objects.set_pose(name, position, quaternion)

    def set_mocap(self, name: str, position: np.ndarray, quaternion: np.ndarray | None = None) -> None:
        """Pose a mocap body (puppet part, teacher brick) in the base frame. Takes effect in
        the next physics step (and the next render)."""
        self.objects.set_mocap(name, position, quaternion)

    def pose_puppet(self, points: Mapping[str, Sequence[float]]) -> None:
        """Pose the teaching puppet from body points in the base frame (see
        :meth:`SceneObjects.pose_puppet`)."""
        self.objects.pose_puppet(points)

    # ------------------------------------------------------------------ cameras
    def _camera_id(self, camera: str) -> int:
        cid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cid < 0:
            names = [self.model.camera(i).name for i in range(self.model.ncam)]
            raise ValueError(f"no camera {camera!r}; have {names}")
        return cid

    def camera_names(self) -> list[str]:
        return [self.model.camera(i).name for i in range(self.model.ncam)]

    def render(self, camera: str, width: int = 320, height: int = 240,
               depth: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Render ``camera``: RGB (height, width, 3) uint8 and, with ``depth``, depth
        (height, width) float32 in metres along the optical axis (one render pass for both);
        otherwise ``None`` for depth. Pixels beyond the far plane read as the far distance."""
        cid = self._camera_id(camera)
        if self._renderer is None:
            self._renderer = Offscreen(self.model)
        rgb, z = self._renderer.render(self.data, cid, int(width), int(height), depth)
        if self.noise is None:
            return rgb, z
        return image_noise(rgb, z, self.noise, self._noise_rng)

    def noise_draw(self, n: int) -> np.ndarray:
        """``n`` standard normal samples from the sensor-noise generator (seeded with the
        noise), for readers outside this class that add the same noise."""
        return self._noise_rng.standard_normal(n)

    def set_sensor_noise(self, noise: SensorNoise | None, seed: int | None = None) -> None:
        """Turn sensor noise on (``noise``) or off (None); ``seed`` restarts its generator."""
        self.noise = noise
        if seed is not None:
            self._noise_rng = np.random.default_rng(seed)

    def camera_info(self, camera: str, width: int = 320, height: int = 240) -> CameraInfo:
        """Intrinsics for a ``width`` x ``height`` image and the camera's optical-frame pose
        (x right, y down, z forward) in the base frame, matching :meth:`render`."""
        cid = self._camera_id(camera)
        d = self.data
        intr = cameras.intrinsics_from_fovy(float(self.model.cam_fovy[cid]), width, height)
        p, r = self.world_to_base(d.cam_xpos[cid], cameras.optical_from_mujoco(d.cam_xmat[cid]))
        assert r is not None
        return CameraInfo(camera, intr, p, cameras.matrix_to_quat(r))

    def close(self) -> None:
        """Free the rendering context (the simulator stays usable without rendering)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ diagnostics
    def warnings(self) -> dict[str, int]:
        """MuJoCo warning counters since the last reset (e.g. ``badqacc``: the simulation
        blew up and MuJoCo reset the state; ``contactfull``: contact buffer overflow).
        Only non-zero counters are listed."""
        out = {}
        for w, name in _WARNING_NAMES.items():
            n = int(self.data.warning[w].number)
            if n:
                out[name] = n
        return out

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, layout: Layout | None = None) -> None:
        """Arms to Baxter's neutral pose, grippers open, free objects placed at random within
        ``layout`` (default: :attr:`layout`) using ``seed``, then a short settle and a tare of
        the wrist sensors."""
        m, d = self.model, self.data
        if self._home_key >= 0:
            mujoco.mj_resetDataKeyframe(m, d, self._home_key)
        else:
            mujoco.mj_resetData(m, d)
        history = d.history.copy()  # sensor history as a reset at time 0 leaves it
        rng = np.random.default_rng(seed)
        self.objects.place(rng, layout or self.layout)
        for arm in baxter.ARMS:
            self.set_gripper(arm, "open")
        d.qpos[self._finger_q] = GRIPPER_OPEN
        d.act[self._act_adr] = np.clip(d.qpos[self._q_adr], self._lower, self._upper)
        self._goal = d.act[self._act_adr].copy()
        self._v_goal = np.zeros(14)
        self._cmd_t = [-math.inf, -math.inf]
        self._cmd_stamp = [-math.inf, -math.inf]
        self._cmd_wait = [0.0, 0.0]
        self._goal_moving = [False, False]
        self._unconfirmed = [False, False]
        self._stop_rates()
        mujoco.mj_forward(m, d)
        self.step(int(round(TARE_SETTLE_S / m.opt.timestep)))
        self.tare()
        d.time = 0.0
        # Back to its state at time 0 too: MuJoCo records a sample only when the time has
        # passed the newest one, so the settle's samples would block the first 0.2 s.
        d.history[:] = history
        # Warnings raised while settling belong to the reset, not to the run.
        for w in range(len(d.warning)):
            d.warning[w].number = 0
