"""What makes a synthetic teacher look like a real Kinect v2: per-joint white noise at the
levels measured on ../shared/data/kinect-gestures, joints reported "inferred" in short episodes
(more noise and an offset meanwhile), the occasional lost hand, dropped frames and stamp
jitter. Shared by the teachers (robot-inverse and human); it knows no teacher and no robot."""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from protocol.kinect import INFERRED, JOINT_INDEX, KINECT_JOINTS, N_JOINTS, NOT_TRACKED, TRACKED

J = JOINT_INDEX

# RMS residual (mm, per axis) after a 9-frame quadratic Savitzky-Golay fit, as measured on the
# six real recordings (DESIGN §7): head and spine ~0.2, shoulders 0.4-1.2, elbows, wrists and
# hands 2-6 (part of that is real motion, so the arm values sit in the lower half).
NOISE_RESIDUAL_MM: dict[str, float] = {
    "SpineBase": 0.2, "SpineMid": 0.2, "Neck": 0.2, "Head": 0.2, "SpineShoulder": 0.2,
    "ShoulderLeft": 0.8, "ShoulderRight": 0.8,
    "ElbowLeft": 3.5, "ElbowRight": 3.5, "WristLeft": 4.0, "WristRight": 4.0,
    "HandLeft": 4.0, "HandRight": 4.0,
    "HipLeft": 0.2, "HipRight": 0.2, "KneeLeft": 0.5, "KneeRight": 0.5,
    "AnkleLeft": 1.5, "AnkleRight": 1.5, "FootLeft": 3.0, "FootRight": 3.0,
    "HandTipLeft": 5.0, "HandTipRight": 5.0, "ThumbLeft": 8.0, "ThumbRight": 8.0,
}
# White noise of std s leaves a residual of s * sqrt(1 - 59/231) after a 9-point quadratic
# Savitzky-Golay fit (59/231 is that filter's centre weight): divide to get s.
SG_RESIDUAL_FACTOR = math.sqrt(1.0 - 59.0 / 231.0)
# Fraction of frames a joint is reported inferred (state 1) on the real recordings: hands
# ~11 %, wrists up to 7 %; the rest rarely or never.
INFERRED_RATE: dict[str, float] = {
    "HandLeft": 0.11, "HandRight": 0.11, "HandTipLeft": 0.11, "HandTipRight": 0.11,
    "ThumbLeft": 0.11, "ThumbRight": 0.11, "WristLeft": 0.05, "WristRight": 0.05,
    "ElbowLeft": 0.01, "ElbowRight": 0.01, "ShoulderLeft": 0.01, "ShoulderRight": 0.01,
    "Head": 0.005,
}
INFERRED_EPISODE_FRAMES = 4.0  # mean length of an inferred episode (frames)
INFERRED_NOISE_GAIN = 2.0  # inferred joints are noisier ...
INFERRED_OFFSET_GAIN = 1.0  # ... and off by a per-episode offset (std per axis, x the noise)
DROP_RATE = 0.016  # 1.6 % of the real frames are followed by a 67 ms gap
STAMP_JITTER_S = 0.0003  # the real stamps alternate 33/34 ms


class NoiseSettings(Protocol):
    """What :class:`KinectNoise` reads of a teacher's config."""

    @property
    def noise_scale(self) -> float: ...  # multiplies the measured noise levels
    @property
    def drop_rate(self) -> float: ...  # fraction of frames dropped
    @property
    def lost_rate(self) -> float: ...  # fraction of frames a hand is lost (NaN, state 0)


class KinectNoise:
    """Per-joint white noise, inferred episodes (a Markov chain per joint), lost hands, drops."""

    def __init__(self, cfg: NoiseSettings, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.sigma = np.array([NOISE_RESIDUAL_MM[n] for n in KINECT_JOINTS]) * 1e-3 \
            / SG_RESIDUAL_FACTOR * cfg.noise_scale
        rate = np.array([INFERRED_RATE.get(n, 0.0) for n in KINECT_JOINTS])
        self.p_exit = 1.0 / INFERRED_EPISODE_FRAMES
        # Stationary share r of a two-state chain: p_enter = r p_exit / (1 - r).
        self.p_enter = rate * self.p_exit / (1.0 - rate)
        self.inferred = np.zeros(N_JOINTS, dtype=bool)
        self.offset = np.zeros((N_JOINTS, 3))
        self.hands = np.array([J["HandLeft"], J["HandRight"]])

    def jitter(self) -> float:
        """Stamp jitter (s) of the next frame."""
        return float(np.clip(self.rng.normal(0.0, STAMP_JITTER_S), -3 * STAMP_JITTER_S,
                             3 * STAMP_JITTER_S))

    def drop(self) -> bool:
        """Whether the Kinect drops this frame."""
        return bool(self.rng.random() < self.cfg.drop_rate)

    def apply(self, true_kinect: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions, states) the Kinect reports for the true (25, 3) Kinect-frame joints."""
        rng = self.rng
        u = rng.random(N_JOINTS)
        start = ~self.inferred & (u < self.p_enter)
        stop = self.inferred & (u < self.p_exit)
        self.inferred = (self.inferred | start) & ~stop
        self.offset[start] = rng.normal(0.0, 1.0, (int(start.sum()), 3)) \
            * (INFERRED_OFFSET_GAIN * self.sigma[start])[:, None]
        gain = np.where(self.inferred, INFERRED_NOISE_GAIN, 1.0)
        noise = rng.normal(0.0, 1.0, (N_JOINTS, 3)) * (self.sigma * gain)[:, None]
        pos = true_kinect + noise + np.where(self.inferred[:, None], self.offset, 0.0)
        states = np.where(self.inferred, INFERRED, TRACKED).astype(np.uint8)
        lost = rng.random(2) < self.cfg.lost_rate
        for j in self.hands[lost]:
            states[j] = NOT_TRACKED
            pos[j] = np.nan
        return pos, states
