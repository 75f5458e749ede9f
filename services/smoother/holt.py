"""Holt's two-parameter (double) exponential smoothing for skeleton joints (thesis §4.4).

    S_t = alpha*y_t + (1-alpha)*(S_{t-1} + b_{t-1})     (eq. 4.11)
    b_t = gamma*(S_t - S_{t-1}) + (1-gamma)*b_{t-1}     (eq. 4.12)
    y_hat_{t+k} = S_t + k*b_t                           (eq. 4.13)
    S_1 = y_1,  b_1 = y_2 - y_1                         (eq. 4.14)

The code uses algebraically identical forms that need fewer array operations per frame:
with one alpha and gamma for all joints, eq. 4.11-4.12 expanded into one matrix product
[S_t; b_t] = M [S_{t-1}; b_{t-1}; y_t]; with per-joint factors, the error-correction form
(one-step forecast f = S_{t-1} + b_{t-1}, its error e = y_t - f, S_t = f + alpha*e and
b_t = b_{t-1} + gamma*alpha*e).

Pure: arrays in, arrays out; no I/O.
"""

from __future__ import annotations

import numpy as np

from protocol.arrays import surely_finite
from protocol.kinect import INFERRED, N_JOINTS

DEFAULT_ALPHA = 0.30
DEFAULT_GAMMA = 0.85
DEFAULT_MAX_GAP = 0.5  # s; a joint unseen for longer restarts from its next measurement


def _per_joint(value: float | np.ndarray, n_joints: int, name: str) -> np.ndarray:
    """A smoothing factor as a (J, 1) column (so it broadcasts over x, y, z), checked in [0, 1]."""
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (n_joints,)).copy()
    if not np.all(np.isfinite(arr)) or arr.min() < 0.0 or arr.max() > 1.0:
        raise ValueError(f"{name} must lie in [0, 1] for every joint, got {value!r}")
    return arr.reshape(n_joints, 1)


class HoltFilter:
    """Streaming Holt filter with independent state per joint and axis (arrays of shape (J, 3)).

    A joint counts as measured in a frame when its tracking state is inferred (1) or tracked
    (2) and its three coordinates are finite. An unmeasured joint holds its last estimate
    (level and trend unchanged, the gap timer keeps running); after more than ``max_gap``
    seconds without a measurement the joint restarts from its next measurement, as does every
    joint if time goes backwards (a replay restarted). Joints never measured read NaN.

    After the first measurement the trend is 0 until the second arrives; then eq. 4.14 gives
    b = y_2 - y_1 (and S_2 = y_2, as eq. 4.11 yields with that initialisation).
    """

    def __init__(self, n_joints: int = N_JOINTS, alpha: float | np.ndarray = DEFAULT_ALPHA,
                 gamma: float | np.ndarray = DEFAULT_GAMMA,
                 max_gap: float = DEFAULT_MAX_GAP) -> None:
        if n_joints < 1:
            raise ValueError(f"n_joints must be positive, got {n_joints}")
        if not max_gap > 0.0:
            raise ValueError(f"max_gap must be positive seconds, got {max_gap!r}")
        self.n_joints = n_joints
        self.max_gap = float(max_gap)
        self._alpha = _per_joint(alpha, n_joints, "alpha")
        self._gamma = _per_joint(gamma, n_joints, "gamma")
        self._ga = self._gamma * self._alpha  # gamma*alpha, used by the trend update
        shape = (n_joints, 3)
        # Level, trend and the incoming frame live in one (3, J, 3) array z = [S; b; y]. With
        # the same alpha and gamma for every joint the update is one small matrix product,
        # [S; b] <- M z with M = [[1-a, 1-a, a], [-ga, 1-ga, ga]] (eq. 4.11-4.12 expanded):
        # three numpy calls a frame. Otherwise (per-joint factors) it is the error-correction
        # form with K = [alpha; gamma*alpha] as full (2, J, 3) arrays (same-shape ufuncs are
        # much cheaper than broadcasting a (J, 1) column).
        # Two such arrays take turns (the product goes into the other one, which becomes
        # current), so nothing is copied back; every method reaches them through the views
        # _bind sets.
        self._zs = (np.zeros((3, *shape)), np.zeros((3, *shape)))
        # The views of each array, made once: building six views a frame cost a fifth of it.
        self._views = tuple(self._views_of(i) for i in (0, 1))
        self._bind(0)
        self._s.fill(np.nan)
        a, g = float(self._alpha[0, 0]), float(self._gamma[0, 0])
        uniform = bool(np.all(self._alpha == a) and np.all(self._gamma == g))
        self._m = np.array([[1 - a, 1 - a, a], [-g * a, 1 - g * a, g * a]]) if uniform else None
        self._k = np.stack([np.repeat(self._alpha, 3, axis=1), np.repeat(self._ga, 3, axis=1)])
        self._e = np.empty(shape)  # scratch: forecast error
        self._d = np.empty((2, *shape))  # scratch: K * e
        self._count = np.zeros(n_joints, dtype=np.int64)  # measurements since (re)start, max 2
        self._last_t = np.full(n_joints, -np.inf)  # time of each joint's last measurement
        self._fresh = np.zeros(n_joints, dtype=bool)  # measured in the latest update
        self._t_prev = -np.inf
        # True while every joint has level and trend and all were measured at _t_prev, so a
        # frame with every joint measured can take the mask-free path.
        self._steady = False
        # Joints without level and trend yet (fewer than 2 measurements since a restart):
        # while every measured joint has them, a frame with some joints unmeasured takes
        # the held path (uniform factors: one product for all, the held ones put back).
        self._not_running = np.ones(n_joints, dtype=bool)

    def _views_of(self, i: int) -> tuple[np.ndarray, ...]:
        """[S; b], S, b, y, y flat, z as (3, 3J), and the other array's [S; b] as (2, 3J)."""
        z = self._zs[i]
        return (z[:2], z[0], z[1], z[2], z[2].reshape(-1), z.reshape(3, -1),
                self._zs[1 - i].reshape(3, -1)[:2])

    def _bind(self, i: int) -> None:
        """Make ``_zs[i]`` the current [S; b; y] (views into it) and the other the target."""
        self._cur = i
        self._x, self._s, self._b, self._y, self._yflat, self._z2, self._target = self._views[i]

    @property
    def alpha(self) -> np.ndarray:
        """Per-joint data smoothing factors, shape (J,)."""
        return self._alpha[:, 0].copy()

    @property
    def gamma(self) -> np.ndarray:
        """Per-joint trend smoothing factors, shape (J,)."""
        return self._gamma[:, 0].copy()

    @property
    def level(self) -> np.ndarray:
        """Current smoothed positions S_t, shape (J, 3) (a copy)."""
        return self._s.copy()

    @property
    def trend(self) -> np.ndarray:
        """Current trend b_t per frame step, shape (J, 3) (a copy)."""
        return self._b.copy()

    @property
    def initialised(self) -> np.ndarray:
        """Joints that have an estimate (at least one measurement since the last restart)."""
        return self._count > 0

    @property
    def fresh(self) -> np.ndarray:
        """Joints measured in the latest update (the others were held)."""
        return self._fresh.copy()

    def reset(self, joints: np.ndarray | None = None) -> None:
        """Forget the estimate of the given joints (indices or bool mask), or of all joints."""
        if self._steady:
            self._last_t.fill(self._t_prev)  # materialise the lazily kept times first
        sel = slice(None) if joints is None else joints
        self._s[sel] = np.nan
        self._b[sel] = 0.0
        self._count[sel] = 0
        self._last_t[sel] = -np.inf
        self._fresh[sel] = False
        self._steady = False
        self._not_running[sel] = True

    def update(self, t: float, positions: np.ndarray, states: np.ndarray | None = None,
               out: np.ndarray | None = None) -> np.ndarray:
        """Feed one frame (time in seconds, positions (J, 3), tracking states (J,) or None for
        "all tracked") and return the smoothed positions (J, 3), written into ``out`` if given.
        """
        y = positions
        # Fast path: every joint measured, no masks. The checks are the cheapest ones numpy
        # offers for 25x3 (a rare overflow of the dot product falls through to the exact
        # masked path): about 1.5 µs of the budget.
        if (self._steady and t >= self._t_prev and t - self._t_prev <= self.max_gap
                and getattr(y, "shape", None) == self._s.shape
                and (states is None or np.count_nonzero(states) == self.n_joints)):
            # y goes into its slot first (the other paths read their argument, not the
            # slot), so the finiteness test runs on a flat view made once.
            self._y[...] = y  # item assignment: cheaper than np.copyto for 25x3
            if surely_finite(self._yflat):
                if self._m is not None:
                    np.dot(self._m, self._z2, out=self._target)
                    self._bind(1 - self._cur)
                else:
                    s, e = self._s, self._e
                    s += self._b  # s holds the forecast f = S_{t-1} + b_{t-1}
                    np.subtract(y, s, out=e)
                    np.multiply(self._k, e, out=self._d)
                    self._x += self._d  # S_t = f + alpha*e, b_t = b_{t-1} + gamma*alpha*e
                self._t_prev = t  # _last_t is filled lazily when the steady run ends
                return self._output(out)
            # A coordinate is not finite: the paths below hold that joint as unmeasured.
        if (t >= self._t_prev and getattr(y, "shape", None) == self._s.shape
                and self._update_held(t, y, states)):
            return self._output(out)
        self._update_masked(float(t), np.asarray(y, dtype=np.float64), states)
        return self._output(out)

    def _update_held(self, t: float, y: np.ndarray, states: np.ndarray | None) -> bool:
        """Some joints unmeasured (an occluded hand, feet behind the table), every measured
        one running. Uniform factors: the fast path's product for all joints, then the
        unmeasured ones' level and trend copied back from the other array (columns of the
        product are independent, so their NaN touches nothing else). Per-joint factors: the
        error-correction update restricted to the measured joints. False, with nothing
        changed but the lazily kept times, when a measured joint must (re)start (too few
        measurements, or away too long): the general path does that."""
        if states is not None:
            states = np.asarray(states)
            if states.shape != (self.n_joints,):
                return False  # the general path says what is wrong
            valid = states >= INFERRED
        else:
            valid = np.ones(self.n_joints, dtype=bool)
        self._y[...] = y
        if not surely_finite(self._yflat):
            valid &= np.isfinite(self._y).all(axis=1)
        if self._steady:
            self._last_t.fill(self._t_prev)  # every joint was measured at _t_prev
            self._steady = False
        if np.count_nonzero(valid & (self._not_running | (self._last_t < t - self.max_gap))):
            return False
        if self._m is not None:
            old = self._x
            np.dot(self._m, self._z2, out=self._target)
            self._bind(1 - self._cur)
            np.copyto(self._x, old, where=~valid[None, :, None])
        else:
            self._correct_where(self._y, valid[:, None])
        self._last_t[valid] = t
        self._fresh = valid
        self._t_prev = t
        # Every joint measured after all: the next frame may take the fast path.
        self._steady = np.count_nonzero(valid) == self.n_joints
        return True

    def _output(self, out: np.ndarray | None) -> np.ndarray:
        if out is None:
            return self._s.copy()
        out[...] = self._s
        return out

    def _update_masked(self, t: float, y: np.ndarray, states: np.ndarray | None) -> None:
        """General path: per-joint validity, (re)starts and holds, still without a joint loop."""
        if y.shape != (self.n_joints, 3):
            raise ValueError(f"positions must have shape ({self.n_joints}, 3), got {y.shape}")
        if self._steady:
            self._last_t.fill(self._t_prev)  # every joint was measured at _t_prev
            self._steady = False
        if t < self._t_prev:
            self.reset()
        valid = np.isfinite(y).all(axis=1)
        if states is not None:
            states = np.asarray(states)
            if states.shape != (self.n_joints,):
                raise ValueError(f"states must have shape ({self.n_joints},), got {states.shape}")
            valid &= states >= INFERRED
        count = self._count
        # A joint unseen for too long restarts: its old trend says nothing about now.
        stale = valid & (t - self._last_t > self.max_gap)
        if np.count_nonzero(stale):  # count_nonzero: a fraction of the cost of .any()
            count[stale] = 0
        run = valid & (count >= 2)
        col = run[:, None]
        # The others (held, or initialising below) keep level and trend.
        self._correct_where(y, col)
        init = valid & (count < 2)
        if np.count_nonzero(init):
            second = (init & (count == 1))[:, None]
            first = (init & (count == 0))[:, None]
            # Second measurement: eq. 4.14 gives the trend; eq. 4.11 then gives S_2 = y_2.
            np.copyto(self._b, y - self._s, where=second)
            np.copyto(self._s, y, where=second)
            np.copyto(self._s, y, where=first)
            np.copyto(self._b, 0.0, where=first)
            count[init] += 1
        self._last_t[valid] = t
        self._fresh = valid
        self._t_prev = t
        self._steady = np.count_nonzero(run) == self.n_joints
        np.less(count, 2, out=self._not_running)

    def _correct_where(self, y: np.ndarray, col: np.ndarray) -> None:
        """The error-correction update (eq. 4.11-4.12) for the joints where ``col`` (J, 1) is
        true; the others keep level and trend (their y is never read, NaN or not)."""
        e = self._e
        e.fill(0.0)
        np.subtract(y, self._s + self._b, out=e, where=col)
        d = self._d
        np.multiply(self._k, e, out=d)
        np.add(d[0], self._b, out=d[0], where=col)  # S_t = S + b + alpha*e
        self._x += d

    def forecast(self, k: float = 1.0) -> np.ndarray:
        """k-step-ahead forecast S_t + k*b_t (eq. 4.13), e.g. k = latency / frame period.

        Held joints are not extrapolated: their trend is stale, so they read S_t.
        """
        if self._steady:
            return self._s + k * self._b
        return self._s + (k * self._fresh)[:, None] * self._b


def holt_series(y: np.ndarray, alpha: float | np.ndarray = DEFAULT_ALPHA,
                gamma: float | np.ndarray = DEFAULT_GAMMA) -> tuple[np.ndarray, np.ndarray]:
    """Batch Holt smoothing along axis 0 of ``y`` (T, ...): returns level S and trend b, both
    shaped like ``y``. ``alpha``/``gamma`` broadcast against ``y.shape[1:]`` (e.g. (J, 1) for
    per-joint factors on (T, J, 3) data). S_0 = y_0, b_0 = y_1 - y_0 (eq. 4.14), so S_1 = y_1.

    No missing-data handling: NaNs propagate. Streams with untracked joints or gaps belong in
    :class:`HoltFilter`.
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim < 1 or y.shape[0] == 0:
        raise ValueError(f"y must have at least one sample along axis 0, got shape {y.shape}")
    a = np.asarray(alpha, dtype=np.float64)
    g = np.asarray(gamma, dtype=np.float64)
    for name, v in (("alpha", a), ("gamma", g)):
        if np.any(~np.isfinite(v)) or np.any(v < 0.0) or np.any(v > 1.0):
            raise ValueError(f"{name} must lie in [0, 1], got {v!r}")
    shape = np.broadcast_shapes(y.shape[1:], a.shape, g.shape)
    if shape != y.shape[1:]:
        raise ValueError(f"alpha {a.shape} / gamma {g.shape} do not broadcast to {y.shape[1:]}")
    ga = g * a
    s = np.empty_like(y)
    b = np.empty_like(y)
    s[0] = y[0]
    b[0] = y[1] - y[0] if y.shape[0] > 1 else 0.0
    e = np.empty(y.shape[1:])
    for i in range(1, y.shape[0]):
        f = s[i]  # write the forecast straight into the output slot, then correct it
        np.add(s[i - 1], b[i - 1], out=f)
        np.subtract(y[i], f, out=e)
        np.multiply(ga, e, out=b[i])
        b[i] += b[i - 1]
        e *= a
        f += e
    return s, b


def smooth_recording(t: np.ndarray, positions: np.ndarray, states: np.ndarray | None = None, *,
                     alpha: float | np.ndarray = DEFAULT_ALPHA,
                     gamma: float | np.ndarray = DEFAULT_GAMMA,
                     max_gap: float = DEFAULT_MAX_GAP) -> tuple[np.ndarray, np.ndarray]:
    """Run a :class:`HoltFilter` over a whole recording, frame by frame as a live node would.

    Returns smoothed positions (T, J, 3) and a mask (T, J) of entries that have an estimate;
    entries without one (a joint not yet measured since the last restart) are NaN.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(positions, dtype=np.float64)
    if y.ndim != 3 or y.shape[2] != 3 or t.shape != (y.shape[0],):
        raise ValueError(f"want t (T,) and positions (T, J, 3), got {t.shape} and {y.shape}")
    if states is not None and np.shape(states) != y.shape[:2]:
        raise ValueError(f"states must have shape {y.shape[:2]}, got {np.shape(states)}")
    filt = HoltFilter(y.shape[1], alpha, gamma, max_gap)
    out = np.empty_like(y)
    have = np.zeros(y.shape[:2], dtype=bool)
    for i in range(y.shape[0]):
        filt.update(float(t[i]), y[i], None if states is None else states[i], out=out[i])
        have[i] = filt.initialised
    return out, have
