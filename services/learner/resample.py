"""Cubic-spline resampling of demonstrations and stacking them into one GMM data matrix.

Thesis §5.2.2 / §5.3.4: each recorded joint trajectory is resampled to 100 key points
with a spline before it is encoded; the data rows are ``[t, q_1 .. q_n]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.interpolate import CubicSpline

from protocol.messages import Demonstration

MIN_SAMPLES = 5  # a cubic spline through fewer points says little about the motion
DEFAULT_POINTS = 100  # thesis §5.3.4
TimeBasis = Literal["normalised", "real"]
TIME_BASES: tuple[str, ...] = ("normalised", "real")


class DemoError(ValueError):
    """A demonstration that cannot be learned from; the message names it and says why."""

    def __init__(self, demo: str, reason: str) -> None:
        self.demo, self.reason = demo, reason
        super().__init__(f"{demo}: {reason}")


@dataclass(frozen=True)
class DemoArrays:
    """One demonstration as plain arrays; ``name`` (a file or a demo id) is used in errors."""

    name: str
    times: np.ndarray  # (T,) s
    positions: np.ndarray  # (T, n) rad
    joint_names: tuple[str, ...]

    @classmethod
    def from_message(cls, demo: Demonstration) -> DemoArrays:
        return cls(
            name=f"demo {demo.demo_id}",
            times=np.asarray(demo.times.numpy(), dtype=float),
            positions=np.asarray(demo.positions.numpy(), dtype=float),
            joint_names=tuple(demo.joint_names),
        )


@dataclass(frozen=True)
class Stacked:
    """Several resampled demonstrations as one data matrix plus what the model must remember."""

    data: np.ndarray  # (M * n_points, 1 + n) rows [t, q_1 .. q_n]
    variables: tuple[str, ...]  # ("t", joint names ...)
    n_points: int
    time_basis: str
    names: tuple[str, ...]
    durations: tuple[float, ...] = field(default=())  # s, per demo, from the raw times

    @property
    def n_demos(self) -> int:
        return len(self.names)

    def demos(self) -> np.ndarray:
        """The resampled demos, shape (M, n_points, 1 + n)."""
        return self.data.reshape(self.n_demos, self.n_points, -1)

    @property
    def t_range(self) -> tuple[float, float]:
        t = self.data[:, 0]
        return float(t.min()), float(t.max())


def validate(demo: DemoArrays) -> tuple[np.ndarray, np.ndarray]:
    """Check one demo; return (times, positions) as float arrays or raise DemoError."""
    t = np.asarray(demo.times, dtype=float)
    q = np.asarray(demo.positions, dtype=float)
    names = demo.joint_names
    if t.ndim != 1:
        raise DemoError(demo.name, f"times must be one-dimensional, got shape {t.shape}")
    if q.ndim != 2 or q.shape[0] != t.shape[0]:
        raise DemoError(demo.name, f"positions of shape {q.shape} do not match {t.shape[0]} times")
    if len(names) == 0:
        raise DemoError(demo.name, "no joints")
    if q.shape[1] != len(names):
        raise DemoError(demo.name, f"{q.shape[1]} position columns for {len(names)} joint names")
    if len(set(names)) != len(names):
        raise DemoError(demo.name, f"repeated joint names in {list(names)}")
    if t.shape[0] < MIN_SAMPLES:
        raise DemoError(demo.name, f"only {t.shape[0]} samples, need at least {MIN_SAMPLES}")
    bad_t = ~np.isfinite(t)
    if bad_t.any():
        i = int(np.argmax(bad_t))
        raise DemoError(demo.name, f"time is NaN or infinite at sample {i}")
    bad_q = ~np.isfinite(q)
    if bad_q.any():
        i, j = (int(v) for v in np.argwhere(bad_q)[0])
        raise DemoError(demo.name, f"NaN or infinite position at sample {i}, joint {names[j]}")
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.argmax(dt <= 0)) + 1
        raise DemoError(
            demo.name, f"time does not increase at sample {i} ({t[i]:g} s after {t[i - 1]:g} s)"
        )
    return t, q


def resample(
    demo: DemoArrays, n_points: int = DEFAULT_POINTS, *, time: TimeBasis = "normalised"
) -> np.ndarray:
    """Resample one demo to ``n_points`` rows ``[t, q_1 .. q_n]`` by cubic spline.

    ``time="normalised"`` maps the demo onto t in [0, 1] (so demos of different length
    line up, the usual choice for one GMM over several demos); ``"real"`` keeps seconds
    from the demo's first sample.
    """
    if n_points < 2:
        raise ValueError(f"n_points must be at least 2, got {n_points}")
    if time not in TIME_BASES:
        raise ValueError(f"time must be one of {TIME_BASES}, got {time!r}")
    t, q = validate(demo)
    t0, duration = t[0], t[-1] - t[0]
    # Fit on the normalised axis either way: the spline is the same up to scale, and
    # the coefficients stay well conditioned whatever the clock's origin.
    u = (t - t0) / duration
    spline = CubicSpline(u, q, axis=0)
    grid = np.linspace(0.0, 1.0, n_points)
    out = np.empty((n_points, 1 + q.shape[1]))
    out[:, 0] = grid if time == "normalised" else grid * duration
    out[:, 1:] = spline(grid)
    # The spline interpolates its knots; set the ends exactly so the start and goal
    # configurations are the recorded ones to the last bit.
    out[0, 1:], out[-1, 1:] = q[0], q[-1]
    return out


def resample_at(demo: DemoArrays, u: np.ndarray) -> np.ndarray:
    """Joint positions (len(u), n) of one demo at normalised times ``u`` in [0, 1]
    (0 = its first sample, 1 = its last), by the same cubic spline as :func:`resample`."""
    t, q = validate(demo)
    u = np.asarray(u, dtype=float)
    if u.ndim != 1 or not np.isfinite(u).all() or u.min(initial=0) < 0 or u.max(initial=0) > 1:
        raise ValueError("normalised times must be finite and within [0, 1]")
    return CubicSpline((t - t[0]) / (t[-1] - t[0]), q, axis=0)(u)


def stack(
    demos: Sequence[DemoArrays], n_points: int = DEFAULT_POINTS, *, time: TimeBasis = "normalised"
) -> Stacked:
    """Resample every demo and stack them into one data matrix for a single GMM.

    All demos must have the same joints in the same order; the first one sets them.
    """
    if not demos:
        raise ValueError("no demonstrations given")
    first = demos[0]
    blocks, durations = [], []
    for demo in demos:
        # A demo's own defects first: they are what its author must fix.
        block = resample(demo, n_points, time=time)
        if tuple(demo.joint_names) != tuple(first.joint_names):
            raise DemoError(
                demo.name,
                f"joints {list(demo.joint_names)} differ from {list(first.joint_names)} "
                f"of {first.name}",
            )
        blocks.append(block)
        t = np.asarray(demo.times, dtype=float)
        durations.append(float(t[-1] - t[0]))
    return Stacked(
        data=np.concatenate(blocks, axis=0),
        variables=("t", *first.joint_names),
        n_points=n_points,
        time_basis=time,
        names=tuple(d.name for d in demos),
        durations=tuple(durations),
    )
