"""The simulated Baxter's sensors apart from the joint encoders: the wrist force/torque
sensors (:class:`WristSensors`: chunk-averaged, gravity-compensated, tared), the cameras
(:class:`Offscreen` rendering, :class:`CameraInfo`) and the noise any of them may add
(:class:`SensorNoise`). The :class:`sim_bridge.sim.Simulator` owns one of each."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import mujoco  # noqa: E402

from protocol import (
    baxter,  # noqa: E402
    cameras,  # noqa: E402
)


@dataclass(frozen=True)
class Wrench:
    """Force (N) and torque (N m) the environment exerts on the gripper, about the hand-frame
    origin (the sensor site), expressed in ``frame`` ("hand" or "base")."""

    force: np.ndarray
    torque: np.ndarray
    frame: str


@dataclass(frozen=True)
class CameraInfo:
    """Intrinsics of one rendered image size plus the camera pose in the base frame.

    The pose is that of the **optical frame**: x right, y down, z forward (OpenCV/ROS
    convention), so :func:`protocol.cameras.project` applies directly."""

    name: str
    intrinsics: cameras.Intrinsics
    position: np.ndarray
    quaternion: np.ndarray
    frame: str = "base"
    convention: str = "optical: x right, y down, z forward"

    @property
    def fx(self) -> float:
        return self.intrinsics.fx

    @property
    def fy(self) -> float:
        return self.intrinsics.fy

    @property
    def cx(self) -> float:
        return self.intrinsics.cx

    @property
    def cy(self) -> float:
        return self.intrinsics.cy



@dataclass(frozen=True)
class SensorNoise:
    """Noise added to what the sensors report (off by default; `lfd eval` turns it on).
    Depth follows the Kinect axial-noise model of Nguyen et al. (2012),
    sigma(z) = depth_a + depth_b * (z - 0.4)^2 m; the rest is white."""

    depth_a: float = 0.0012  # m
    depth_b: float = 0.0019  # m per m^2
    rgb_std: float = 2.0  # intensity levels (0-255)
    force_std: float = 0.15  # N per axis of the wrist F/T sensor
    torque_std: float = 0.005  # N m per axis
    joint_std: float = 1e-4  # rad on the measured joint angles (encoder resolution order)


class Offscreen:
    """One EGL context + MuJoCo render context for the whole model; every image size up to
    the model's offscreen buffer renders into a viewport of it. RGB and depth come from the
    same render pass."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.max_w = int(model.vis.global_.offwidth)
        self.max_h = int(model.vis.global_.offheight)
        self.gl = mujoco.GLContext(self.max_w, self.max_h)
        self.gl.make_current()
        self.ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.ctx)
        self.ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # reversed Z: precise far away
        self.scene = mujoco.MjvScene(model, maxgeom=2000)
        self.option = mujoco.MjvOption()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        extent = float(model.stat.extent)
        self.znear = float(model.vis.map.znear) * extent
        self.zfar = float(model.vis.map.zfar) * extent

    def render(self, data: mujoco.MjData, cam_id: int, width: int, height: int,
               depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        if not (0 < width <= self.max_w and 0 < height <= self.max_h):
            raise ValueError(f"image {width}x{height} exceeds the offscreen buffer "
                             f"{self.max_w}x{self.max_h} (visual/global offwidth/offheight)")
        self.gl.make_current()
        self.camera.fixedcamid = cam_id
        mujoco.mjv_updateScene(self.model, data, self.option, None, self.camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self.scene)
        rect = mujoco.MjrRect(0, 0, width, height)
        mujoco.mjr_render(rect, self.scene, self.ctx)
        rgb = np.empty((height, width, 3), dtype=np.uint8)
        zbuf = np.empty((height, width), dtype=np.float32) if depth else None
        mujoco.mjr_readPixels(rgb, zbuf, rect, self.ctx)
        # OpenGL rows start at the bottom; images start at the top.
        rgb = np.ascontiguousarray(rgb[::-1])
        if zbuf is None:
            return rgb, None
        return rgb, cameras.depth_from_reversed_z(zbuf[::-1], self.znear, self.zfar)

    def close(self) -> None:
        if self.ctx is not None:
            self.gl.make_current()
            self.ctx.free()
            self.ctx = None
            self.gl.free()



class WristSensors:
    """Both wrist F/T sensors of ``model``: they read the mean over each control chunk (see
    :meth:`step_chunk`) and report the environment's wrench on the gripper, gravity
    compensated and tared. ``base_rotation`` is the (constant) base frame in the world."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData,
                 base_rotation: np.ndarray) -> None:
        m = self.model = model
        self.data = data
        self._r0 = base_rotation
        self._hand_body = {arm: m.body(f"{arm}_hand").id for arm in baxter.ARMS}
        self._site = {arm: m.site(f"{arm}_ft").id for arm in baxter.ARMS}
        force = {arm: m.sensor(f"{arm}_ft_force") for arm in baxter.ARMS}
        torque = {arm: m.sensor(f"{arm}_ft_torque") for arm in baxter.ARMS}
        self._adr = {arm: (int(m.sensor_adr[force[arm].id]),
                           int(m.sensor_adr[torque[arm].id])) for arm in baxter.ARMS}
        # Every wrist F/T value (force and torque, both arms) as one index array: the
        # sensors report their mean over each control chunk (see step_chunk()).
        ft_idx = np.concatenate([np.arange(a, a + 3) for pair in self._adr.values()
                                 for a in pair])
        self.idx = as_slice(np.sort(ft_idx))  # a slice (a view, no copies) in our models
        self._sum = np.zeros(ft_idx.size)
        # Where MuJoCo keeps each wrist sensor's last samples (the model asks for a chunk's
        # worth, nsample): per sensor [time cursor, sample cursor, n times, n x 3 values].
        # One index array picks all values, ordered like idx, as (sensor, sample, axis).
        ft_ids = sorted((s.id for arm in baxter.ARMS for s in (force[arm], torque[arm])),
                        key=lambda i: int(m.sensor_adr[i]))
        n_hist = {int(m.sensor_history[i][0]) for i in ft_ids}
        self.hist_n = n_hist.pop() if len(n_hist) == 1 else 0  # 0: no usable history
        self.mean_views: tuple[np.ndarray, np.ndarray] | None = None
        if self.hist_n:
            n = self.hist_n
            self._hist_idx = np.stack([
                int(m.sensor_historyadr[i]) + 2 + n + np.arange(3 * n).reshape(n, 3)
                for i in ft_ids])
            self.mean_views = self._history_views()
        self.tares = {arm: np.zeros(6) for arm in baxter.ARMS}

    def _history_views(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(samples, out): the wrist samples in MuJoCo's history as a (sensor, sample, axis)
        view and the wrist readings in sensordata as a (sensor, axis) view, when the layout
        allows views (the usual case: blocks of equal size, readings side by side), so a
        chunk's mean is one reduction into place instead of a gather and copies."""
        idx, d = self._hist_idx, self.data
        # Each sensor's samples are one contiguous block (built so in __init__); a view needs
        # the blocks equally spaced and the readings to be a slice of sensordata.
        first = idx[:, 0, 0]
        gaps = np.diff(first)
        if not isinstance(self.idx, slice) or (gaps.size and not (gaps == gaps[0]).all()):
            return None
        stride = int(gaps[0]) if gaps.size else 0
        hist = d.history[int(first[0]):int(idx.max()) + 1]
        item = hist.itemsize
        samples = np.lib.stride_tricks.as_strided(
            hist, shape=idx.shape, strides=(stride * item, idx.shape[2] * item, item),
            writeable=False)
        return samples, d.sensordata[self.idx].reshape(len(first), idx.shape[2])

    def step_chunk(self, k: int) -> None:
        """Advance ``k`` physics steps (one control chunk), leaving each wrist sensor's mean
        over them in its readings: a real sensor's anti-aliasing filter does the same, and
        the 1 kHz contact chatter of a stud sliding in its socket would otherwise reach the
        100 Hz readings as single-sample spikes of several newtons."""
        m, d = self.model, self.data
        idx = self.idx
        if k == 1:
            mujoco.mj_step(m, d)
        elif k == self.hist_n:
            # The usual chunk: MuJoCo steps it in one call and has kept the samples.
            mujoco.mj_step(m, d, nstep=k)
            views = self.mean_views
            if views is not None:
                samples, out = views
                np.add.reduce(samples, axis=1, out=out)
                out *= 1.0 / k
            else:
                d.sensordata[idx] = d.history[self._hist_idx].sum(axis=1).reshape(-1) * (1.0 / k)
        else:
            total = self._sum
            total[:] = 0.0
            for _ in range(k):
                mujoco.mj_step(m, d)
                np.add(total, d.sensordata[idx], out=total)
            d.sensordata[idx] = total * (1.0 / k)

    def raw_wrench_hand(self, arm: str) -> np.ndarray:
        """External wrench on the gripper in the hand frame, before taring.

        MuJoCo's force/torque sensors report what the parent (W2 link) exerts on the hand
        body's subtree, in the site frame. At rest that just carries the gripper's weight, so
        the environment's wrench is  F_ext = -F_sensor - m g  and  T_ext = -T_sensor - c x m g,
        with m and c the mass and centre of mass of the subtree below the sensor (gripper and
        fingers, whatever their opening). This compensation holds in any orientation."""
        m, d = self.model, self.data
        fa, ta = self._adr[arm]
        f_s = d.sensordata[fa:fa + 3]
        t_s = d.sensordata[ta:ta + 3]
        sid, bid = self._site[arm], self._hand_body[arm]
        r = d.site_xmat[sid].reshape(3, 3)
        weight = m.body_subtreemass[bid] * m.opt.gravity
        lever = d.subtree_com[bid] - d.site_xpos[sid]
        f_g = r.T @ weight
        t_g = r.T @ np.cross(lever, weight)
        return np.concatenate([-f_s - f_g, -t_s - t_g])

    def tare(self, arm: str) -> None:
        """Zero ``arm``'s sensor at its current reading."""
        self.tares[arm] = self.raw_wrench_hand(arm)

    def wrench(self, arm: str, frame: str, noise: SensorNoise | None,
               rng: np.random.Generator) -> Wrench:
        """The tared wrench of ``arm`` (with ``noise`` drawn from ``rng``) in ``frame``."""
        w = self.raw_wrench_hand(arm) - self.tares[arm]
        if noise is not None:
            n = rng.standard_normal(6)
            w = w + n * np.repeat([noise.force_std, noise.torque_std], 3)
        if frame == "hand":
            return Wrench(w[:3].copy(), w[3:].copy(), "hand")
        if frame != "base":
            raise ValueError(f"frame must be 'hand' or 'base', got {frame!r}")
        r = self._r0.T @ self.data.site_xmat[self._site[arm]].reshape(3, 3)
        return Wrench(r @ w[:3], r @ w[3:], "base")


def image_noise(rgb: np.ndarray, z: np.ndarray | None, noise: SensorNoise,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray | None]:
    """``rgb`` (and depth ``z``) with ``noise``'s white RGB and Kinect axial depth noise."""
    if noise.rgb_std > 0:
        noisy = rgb + rng.normal(0.0, noise.rgb_std, rgb.shape).astype(np.float32)
        rgb = np.clip(noisy, 0, 255).astype(np.uint8)
    if z is not None:
        sigma = noise.depth_a + noise.depth_b * np.square(z - 0.4)
        z = (z + sigma * rng.standard_normal(z.shape, dtype=np.float32)).astype(np.float32)
    return rgb, z


def as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """A slice for contiguous ascending indices (fast views), else the index array itself."""
    if len(idx) and np.all(np.diff(idx) == 1):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx
