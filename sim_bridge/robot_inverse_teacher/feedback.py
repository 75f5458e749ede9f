"""The closed loop (thesis §5.2.1, the teacher watches the robot): the robot's measured hand
against the intended hand path. A robot that *lags* is met by moving ahead of the plan by most
of the estimated lag (the person's own time runs ``lead`` ahead of the plan's); a robot that
*lands off* is met by an integral correction of the arm angles in joint space (through the
damped pseudo-inverse of the position Jacobian, bounded), learned while the plan stands
still. See :meth:`ClosedLoop.feedback`."""

from __future__ import annotations

import math

import numpy as np

from protocol import kinematics
from sim_bridge.robot_inverse_teacher.config import FROZEN_PHASES, TeacherConfig
from sim_bridge.robot_inverse_teacher.plan import Planner, RobotArm

LAG_CANDIDATES = np.arange(0.0, 0.43, 0.03)  # s, robot lags the teacher tests
LAG_AVERAGE_S = 2.0  # the lag costs are averaged over about this long
LAG_MIN_SPEED = 0.05  # m/s: only a moving intended hand tells the lag


class FeedbackLog:
    """The last ``capacity`` (t, error) pairs in preallocated arrays: a teacher looping for
    hours keeps the same memory (a deque of tuples grew by about 10 MB per 20 minutes)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._data = np.full((capacity, 2), np.nan)  # written now, so its pages count from the start
        self._n = 0  # pairs ever appended

    def append(self, t: float, error: float) -> None:
        self._data[self._n % len(self._data)] = (t, error)
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, len(self._data))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, error) of the pairs kept, oldest first (copies)."""
        cap = len(self._data)
        if self._n <= cap:
            kept = self._data[: self._n]
        else:
            kept = np.roll(self._data, -(self._n % cap), axis=0)
        return kept[:, 0].copy(), kept[:, 1].copy()



class ClosedLoop:
    """The person's reaction to the robot following ``planner``'s plan with ``robot``'s arm:
    the lead over a lagging robot and the joint-space correction of an offset."""

    def __init__(self, cfg: TeacherConfig, planner: Planner, robot: RobotArm) -> None:
        self.config = cfg
        self.planner = planner
        self.arm = robot.arm
        self.wrist = robot.wrist
        self._c = np.zeros(4)  # the joint-space offset correction in force
        self._err_f: np.ndarray | None = None  # low-passed hand error
        self._lead = 0.0  # s the person is ahead of the plan's clock
        self._lead_target = 0.0
        self._lag_cost = np.zeros(len(LAG_CANDIDATES))
        self._lag_seen = False
        self.lag_estimate = math.nan  # s, the robot's lag behind the person as last estimated
        self._fb_t = -math.inf
        # (t, |intended - measured|) per endpoint message, the last 10 min at 100 Hz.
        self.feedback_log = FeedbackLog(60_000)

    @property
    def lead(self) -> float:
        """Seconds the person is ahead of the plan's clock to make up for the robot's lag."""
        return self._lead

    def advance_lead(self) -> None:
        """One frame on: gain or give up lead slowly, so that plan time always runs forwards."""
        cfg = self.config
        if cfg.closed_loop:
            step = cfg.lead_rate / cfg.rate_hz
            self._lead += float(np.clip(self._lead_target - self._lead, -step, step))

    def _update_lag(self, t: float, p: np.ndarray, dt: float) -> None:
        """Which lag best explains where the robot's hand is: averaged squared distance to
        the plan delayed by each candidate (only while the plan moves); the person then moves
        ``lead_gain`` of it ahead (see ``step``)."""
        cfg = self.config
        here, before = self.planner.intended_hand(t), self.planner.intended_hand(t - 0.05)
        if np.linalg.norm(here - before) / 0.05 < LAG_MIN_SPEED:
            return
        tau = t + self._lead_at(t)
        cost = np.array([float(np.sum((self.planner.intended_hand(tau - lag) - p) ** 2))
                         for lag in LAG_CANDIDATES])
        a = min(1.0, dt / LAG_AVERAGE_S) if self._lag_seen else 1.0
        self._lag_cost += a * (cost - self._lag_cost)
        self._lag_seen = True
        self.lag_estimate = float(LAG_CANDIDATES[int(np.argmin(self._lag_cost))])
        self._lead_target = min(cfg.max_lead_s, cfg.lead_gain * self.lag_estimate)

    def _lead_at(self, t: float) -> float:
        """The lead in force around time ``t`` (the newest one: it changes slowly)."""
        return self._lead

    def _pinv_step(self, q4: np.ndarray, err: np.ndarray) -> np.ndarray:
        poses = kinematics.fk_all(self.arm, np.concatenate([q4, self.wrist]))
        jp = kinematics.jacobian(poses)[:3, :4]
        lam = 1e-3
        return jp.T @ np.linalg.solve(jp @ jp.T + lam * np.eye(3), err)

    def feedback(self, t: float, position: np.ndarray) -> float:
        """The robot's measured hand (base frame) at teacher time ``t``; returns its distance
        (m) from the intended hand at that time. With the loop closed the person reacts as a
        person would, in two ways:

        * **lag**: while the plan moves, the delay that best explains where the robot's hand
          is gets estimated, and the person moves ``lead_gain`` of it ahead (see ``step``);
        * **landing off**: once the plan has been still for ``offset_settle_s`` (the robot
          had time to arrive) the remaining error, low-passed over ``error_filter_s``, is
          integrated through J+ into a bounded joint-space correction of the arm. Not while
          the person holds the block down (``grasp``, ``hold``, ``release``: the hand stays
          put there), and never proportional to a moving error: that is lag, and a
          correction frozen at a stop would then push the robot past the stop.

        Nothing is learned while the robot is led in from its start posture or when it is far
        off (``max_feedback_error``: not following at all), so nothing winds up."""
        cfg = self.config
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return math.nan
        q4, phase, _ = self.planner.intended(t)
        here = self.planner.intended_hand(t)
        err = here - p
        dist = float(np.linalg.norm(err))
        self.feedback_log.append(t, dist)
        if not cfg.closed_loop or dist > cfg.max_feedback_error or t < self.planner.lead_in_end:
            return dist
        dt = min(max(t - self._fb_t, 0.0), 0.1) if math.isfinite(self._fb_t) else 0.0
        self._fb_t = t
        self._update_lag(t, p, dt)
        still = float(np.linalg.norm(here - self.planner.intended_hand(t - cfg.offset_settle_s))) < 0.005
        if phase in FROZEN_PHASES or not still:
            self._err_f = None  # a new still stretch starts its own average
            return dist
        a = 1.0 - math.exp(-dt / cfg.error_filter_s) if dt > 0 else 1.0
        self._err_f = err if self._err_f is None else self._err_f + a * (err - self._err_f)
        dq = self._pinv_step(q4, self._err_f)
        leak = math.exp(-dt / cfg.integral_leak_s)
        self._c = np.clip(leak * self._c + cfg.ki * dt * dq, -cfg.max_correction,
                          cfg.max_correction)
        return dist

    def correction(self, t: float) -> np.ndarray:
        """The joint-space correction (4,) applied at teacher time ``t`` (the last one the
        feedback computed; zero with the loop open)."""
        return self._c.copy() if self.config.closed_loop else np.zeros(4)

