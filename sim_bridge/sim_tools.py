"""Plain functions behind the ``lfd sim ...`` commands: run the sim, take a snapshot, make a video.

They use :class:`sim_bridge.sim.Simulator` directly (no Zenoh). Arm motion is scripted (slow
sinusoids around Baxter's neutral pose) so that something moves.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402

from protocol import baxter  # noqa: E402
from sim_bridge.sim import Simulator  # noqa: E402

# Scripted motion: amplitude (rad) and period (s) per joint suffix, around the neutral pose.
_AMPLITUDE = np.array([0.35, 0.2, 0.3, 0.3, 0.5, 0.4, 0.8])
_PERIOD = np.array([6.0, 5.0, 7.0, 4.5, 5.5, 4.0, 3.5])
_NEUTRAL = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
_COMMAND_PERIOD_S = 0.01  # joint commands at 100 Hz, as the executor streams them


def scripted_targets(arm: str, t: float) -> np.ndarray:
    """Joint goals (7) at time ``t`` of a smooth demo motion (mirror-image for the left arm)."""
    sign = 1.0 if arm == "right" else -1.0
    phase = 2.0 * math.pi * t / _PERIOD
    q = _NEUTRAL + _AMPLITUDE * np.sin(phase) * np.array([sign, 1, sign, 1, sign, 1, sign])
    return baxter.clamp_to_limits(q)


def _command(sim: Simulator, t: float) -> None:
    for arm in baxter.ARMS:
        sim.set_joint_targets(arm, scripted_targets(arm, t))
    # Open and close the grippers every 2 s.
    sim.set_gripper("right", "open" if int(t / 2.0) % 2 == 0 else "close")
    sim.set_gripper("left", "close" if int(t / 2.0) % 2 == 0 else "open")


def run(scene: str = "assembly", speed: float | None = None, fast: bool = False,
        duration: float = 10.0, seed: int = 0) -> float:
    """Run the scene for ``duration`` simulated seconds with scripted arm motion, paced at
    real time (``speed`` None), at ``speed`` x real time, or as fast as possible (``fast``).
    Prints progress once per wall-clock second; returns the real-time factor reached."""
    if speed is not None and speed <= 0:
        raise ValueError(f"speed must be positive, got {speed}")
    factor = None if fast else (1.0 if speed is None else float(speed))
    sim = Simulator(scene, seed=seed)
    chunk = int(round(_COMMAND_PERIOD_S / sim.timestep))
    n_chunks = int(math.ceil(duration / _COMMAND_PERIOD_S))
    mode = "as fast as possible" if factor is None else f"{factor:g}x real time"
    print(f"sim run: scene={scene} duration={duration:g}s seed={seed} ({mode})", flush=True)
    start = time.perf_counter()
    last_report = start
    for i in range(n_chunks):
        _command(sim, sim.time)
        sim.step(chunk)
        now = time.perf_counter()
        if factor is not None:
            # Sleep until the wall clock catches up with sim time / factor.
            ahead = sim.time / factor - (now - start)
            if ahead > 0:
                time.sleep(ahead)
                now = time.perf_counter()
        if now - last_report >= 1.0 or i == n_chunks - 1:
            elapsed = now - start
            print(f"  t_sim={sim.time:7.2f}s  wall={elapsed:7.2f}s  rtf={sim.time / elapsed:6.2f}"
                  f"  warnings={sim.warnings() or 'none'}", flush=True)
            last_report = now
    elapsed = time.perf_counter() - start
    rtf = sim.time / elapsed if elapsed > 0 else float("inf")
    sim.close()
    print(f"done: {sim.time:.2f} s simulated in {elapsed:.2f} s wall, real-time factor {rtf:.2f}",
          flush=True)
    return rtf


def _side_by_side(sim: Simulator, width: int, height: int) -> np.ndarray:
    """Head-camera view and overview, side by side, as a BGR image for OpenCV."""
    head, _ = sim.render("head_camera", width, height)
    over, _ = sim.render("overview", width, height)
    return cv2.cvtColor(np.hstack([head, over]), cv2.COLOR_RGB2BGR)


class FilmedSim:
    """A :class:`Simulator` that films itself: while it steps, an overview frame goes to an mp4
    every 1/``fps`` of sim time. For tools that drive the simulator directly (``lfd grasp``);
    everything but ``step`` and ``close`` is the wrapped simulator's."""

    def __init__(self, sim: Simulator, path: str | os.PathLike[str], fps: float = 15.0,
                 width: int = 480, height: int = 360, camera: str = "overview") -> None:
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        if camera not in sim.camera_names():
            raise ValueError(f"camera {camera!r} is not in the scene (it has {sim.camera_names()})")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                       (width, height))
        if not self._writer.isOpened():
            raise OSError(f"could not open a video writer for {self.path}")
        self._sim, self._camera, self._size = sim, camera, (width, height)
        self.fps = fps
        self._period = 1.0 / fps
        self._next = sim.time  # sim time of the next frame
        self.frames = 0

    def step(self, n: int = 1) -> None:
        sim = self._sim
        if sim.time < self._next - self._period - 1e-9:  # reset: the clock started again
            self._next = sim.time
        while n > 0:
            due = max(int(math.ceil((self._next - sim.time) / sim.timestep - 1e-9)), 0)
            k = min(n, due)
            if k:
                sim.step(k)
                n -= k
            if sim.time >= self._next - 1e-9:
                rgb, _ = sim.render(self._camera, *self._size)
                self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                self.frames += 1
                self._next += self._period

    def close(self) -> None:
        """Finish the video (the simulator stays open: its owner closes it)."""
        self._writer.release()

    def __getattr__(self, name: str):  # noqa: ANN204 (whatever the simulator has)
        return getattr(self._sim, name)


def snapshot(scene: str = "assembly", path_png: str | os.PathLike[str] = "sim_snapshot.png",
             seed: int = 0, width: int = 640, height: int = 480) -> Path:
    """Write a PNG with the head-camera view (left) and the overview (right)."""
    path = Path(path_png)
    path.parent.mkdir(parents=True, exist_ok=True)
    with Simulator(scene, seed=seed) as sim:
        image = _side_by_side(sim, width, height)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")
    print(f"snapshot: {path} ({image.shape[1]}x{image.shape[0]})", flush=True)
    return path


def video(scene: str = "assembly", path_mp4: str | os.PathLike[str] = "sim_video.mp4",
          duration: float = 5.0, seed: int = 0, fps: int = 30, width: int = 480,
          height: int = 360) -> Path:
    """Write an mp4 ('mp4v') of the head-camera view and the overview side by side while the
    arms follow the scripted motion."""
    path = Path(path_mp4)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (2 * width, height))
    if not writer.isOpened():
        raise OSError(f"could not open a video writer for {path}")
    n_frames = int(round(duration * fps))
    with Simulator(scene, seed=seed) as sim:
        chunk = int(round(_COMMAND_PERIOD_S / sim.timestep))
        try:
            for frame in range(n_frames):
                while sim.time < frame / fps - 1e-9:
                    _command(sim, sim.time)
                    sim.step(chunk)
                writer.write(_side_by_side(sim, width, height))
        finally:
            writer.release()
    print(f"video: {path} ({n_frames} frames, {duration:g} s at {fps} fps)", flush=True)
    return path
