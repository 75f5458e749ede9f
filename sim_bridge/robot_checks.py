"""The contract of :class:`sim_bridge.robot.RobotInterface`, as checks any implementation can run.

The bridge node trusts what a robot implementation reports and does: joint names and limits,
unit quaternions, a clock that advances, goals reached within the speed limits, a hold that
holds. :func:`check_robot` exercises one connected robot and returns one result per check,
so a second implementation (a real Baxter) can be held to what :class:`MujocoRobot` is held
to (``tests/unit/test_robot_contract.py``) before a node ever drives it.

The motions are small and slow on purpose, so the checks are fit for a real arm standing
clear of everything: from wherever the arm is, E1 moves by 0.1 rad and back, S0 by 0.2 rad
(towards the middle of its range) and back, the gripper opens, closes and opens. The arm
ends where it started.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from protocol import baxter
from sim_bridge.robot import RobotInterface

REACH_TOL_RAD = math.radians(1.0)  # a settled goal is this close
SPEED_MARGIN = 1.10  # measured speed may exceed the limit by this factor (servo overshoot)
HOLD_TOL_RAD = 0.02  # a held arm drifts no further than this in HOLD_S
HOLD_S = 0.5
SETTLE_TIMEOUT_S = 5.0
CLOCK_TOL_S = 0.02  # advance(s) moves time_ns by s within this
CAMERA_SIZE = (64, 48)  # small: the check is about shapes and poses, not pictures


@dataclass(frozen=True)
class CheckResult:
    """One check: its name, whether the robot passed, and what was measured."""

    name: str
    ok: bool
    detail: str


class _Checks:
    def __init__(self) -> None:
        self.results: list[CheckResult] = []

    def add(self, name: str, ok: bool, detail: str) -> bool:
        self.results.append(CheckResult(name, bool(ok), detail))
        return bool(ok)

    def run(self, name: str, fn: Callable[[], tuple[bool, str]]) -> bool:
        """Run one check; an exception is a failure that names it, not an abort."""
        try:
            ok, detail = fn()
        except Exception as err:  # the robot under test may raise anything
            ok, detail = False, f"raised {type(err).__name__}: {err}"
        return self.add(name, ok, detail)


def _arm_positions(robot: RobotInterface, arm: str) -> np.ndarray:
    reading = robot.read_joints()
    index = {n: i for i, n in enumerate(reading.names)}
    return np.array([reading.positions[index[n]] for n in robot.joint_names(arm)], dtype=float)


def _settle(robot: RobotInterface, arm: str, goal: np.ndarray, timeout_s: float = SETTLE_TIMEOUT_S,
            step_s: float = 0.05) -> float:
    """Advance until the arm is within REACH_TOL_RAD of ``goal`` and no longer moving (or
    the timeout); its largest joint error then (rad)."""
    t = 0.0
    err = math.inf
    while t < timeout_s:
        robot.advance(step_s)
        t += step_s
        err = float(np.max(np.abs(_arm_positions(robot, arm) - goal)))
        if err < REACH_TOL_RAD and not robot.is_moving(arm):
            break
    return err


def _toward_middle(q: float, lo: float, hi: float, delta: float) -> float:
    """``q`` moved by ``delta`` towards the middle of [lo, hi], kept inside it."""
    step = delta if q < (lo + hi) / 2 else -delta
    return float(min(max(q + step, lo + 0.05), hi - 0.05))


def check_robot(robot: RobotInterface, arms: tuple[str, ...] | None = None,
                cameras: bool = True) -> list[CheckResult]:
    """Run every check on ``robot`` (connected here if it is not); one result per check."""
    c = _Checks()
    arms = tuple(arms or robot.arms)
    c.run("connect is idempotent", lambda: _connect_twice(robot))
    if not robot.is_connected:
        return c.results
    c.run("clock advances with advance()", lambda: _clock(robot))
    if not c.run("joint names and limits", lambda: _joints(robot, arms)):
        return c.results  # moving an arm whose joints cannot be read is not safe
    for arm in arms:
        c.run(f"{arm} endpoint is a pose, a wrench and an opening", lambda a=arm: _endpoint(robot, a))
        start = _arm_positions(robot, arm)
        try:
            c.run(f"{arm} reaches a small goal", lambda a=arm, q=start: _reach(robot, a, q))
            c.run(f"{arm} keeps to the speed limit", lambda a=arm, q=start: _speed(robot, a, q))
            c.run(f"{arm} holds where it is", lambda a=arm, q=start: _hold(robot, a, q))
            c.run(f"{arm} gripper opens and closes", lambda a=arm: _gripper(robot, a))
        finally:  # leave the arm where it was, whatever failed
            robot.send_joint_targets(arm, start)
            c.add(f"{arm} is back where it started", _settle(robot, arm, start) < REACH_TOL_RAD,
                  "returned to the starting pose")
    if cameras:
        for name in robot.cameras:
            c.run(f"camera {name}", lambda n=name: _camera(robot, n))
    return c.results


def _connect_twice(robot: RobotInterface) -> tuple[bool, str]:
    robot.connect()
    robot.connect()
    return robot.is_connected, f"is_connected {robot.is_connected} after two connects"


def _clock(robot: RobotInterface) -> tuple[bool, str]:
    t0 = robot.time_ns()
    robot.advance(0.2)
    dt = (robot.time_ns() - t0) / 1e9
    return abs(dt - 0.2) <= CLOCK_TOL_S, f"advance(0.2) moved the clock {dt:.4f} s"


def _joints(robot: RobotInterface, arms: tuple[str, ...]) -> tuple[bool, str]:
    reading = robot.read_joints()
    n = len(reading.names)
    if not (len(reading.positions) == len(reading.velocities) == len(reading.efforts) == n):
        return False, (f"{n} names but {len(reading.positions)} positions, "
                       f"{len(reading.velocities)} velocities, {len(reading.efforts)} efforts")
    problems = []
    for arm in arms:
        names = robot.joint_names(arm)
        if tuple(names) != baxter.arm_joint_names(arm):
            problems.append(f"{arm} joint names {names}")
            continue
        missing = [j for j in names if j not in reading.names]
        if missing:
            problems.append(f"read_joints lacks {missing}")
            continue
        q = _arm_positions(robot, arm)
        if not np.all(np.isfinite(q)):
            problems.append(f"{arm} positions not finite: {q}")
        outside = [(j, round(float(v), 3)) for j, v, lo, hi in
                   zip(names, q, baxter.LOWER, baxter.UPPER, strict=True)
                   if not lo - 0.01 <= v <= hi + 0.01]
        if outside:
            problems.append(f"{arm} outside Baxter's limits: {outside}")
    if not (np.all(np.isfinite(reading.velocities)) and np.all(np.isfinite(reading.efforts))):
        problems.append("velocities or efforts not finite")
    return not problems, "; ".join(problems) or f"{n} joints, both arms' seven within limits"


def _endpoint(robot: RobotInterface, arm: str) -> tuple[bool, str]:
    e = robot.read_endpoint(arm)
    problems = []
    if e.arm != arm:
        problems.append(f"reading is for arm {e.arm!r}")
    vectors = {"position": e.position, "force": e.force, "torque": e.torque,
               "force_hand": e.force_hand, "torque_hand": e.torque_hand}
    for name, v in vectors.items():
        if len(v) != 3 or not all(map(math.isfinite, v)):
            problems.append(f"{name} {v} is not three finite numbers")
    norm = math.sqrt(sum(x * x for x in e.quaternion)) if len(e.quaternion) == 4 else math.nan
    if not abs(norm - 1.0) < 1e-3:
        problems.append(f"quaternion {e.quaternion} has norm {norm:.4f}, not 1")
    if not (math.isfinite(e.gripper_opening) and 0.0 <= e.gripper_opening <= 0.2):
        problems.append(f"gripper opening {e.gripper_opening} m")
    reach = math.dist(e.position, (0.0, 0.0, 0.0))
    if not reach < 2.0:
        problems.append(f"hand {reach:.2f} m from the base: not Baxter's reach")
    return not problems, "; ".join(problems) or f"hand at {np.round(e.position, 3).tolist()}"


def _reach(robot: RobotInterface, arm: str, start: np.ndarray) -> tuple[bool, str]:
    goal = start.copy()
    e1 = 3
    goal[e1] = _toward_middle(start[e1], baxter.LOWER[e1], baxter.UPPER[e1], 0.1)
    robot.send_joint_targets(arm, goal)
    err = _settle(robot, arm, goal)
    return err < REACH_TOL_RAD, f"E1 {start[e1]:.3f} -> {goal[e1]:.3f} rad: error {math.degrees(err):.2f} deg"


def _speed(robot: RobotInterface, arm: str, start: np.ndarray) -> tuple[bool, str]:
    s0 = 0
    here = _arm_positions(robot, arm)
    goal = here.copy()
    goal[s0] = _toward_middle(here[s0], baxter.LOWER[s0], baxter.UPPER[s0], 0.2)
    limit = float(baxter.MAX_SPEED[s0])
    dt = 0.05
    before = here[s0]  # sampled before the goal goes out: a jump on sending counts too
    robot.send_joint_targets(arm, goal)
    fastest = 0.0
    for _ in range(int(0.4 / dt)):  # a 0.2 rad step at 2 rad/s takes 0.1 s; watch 0.4 s
        robot.advance(dt)
        now = _arm_positions(robot, arm)[s0]
        fastest = max(fastest, abs(now - before) / dt)
        before = now
    err = _settle(robot, arm, goal)
    ok = fastest <= limit * SPEED_MARGIN and err < REACH_TOL_RAD
    return ok, (f"S0 stepped 0.2 rad: fastest {fastest:.2f} rad/s over {dt * 1000:.0f} ms "
                f"(limit {limit:.2f}), then within {math.degrees(err):.2f} deg of the goal")


def _hold(robot: RobotInterface, arm: str, start: np.ndarray) -> tuple[bool, str]:
    s0 = 0
    here = _arm_positions(robot, arm)
    goal = here.copy()
    goal[s0] = _toward_middle(here[s0], baxter.LOWER[s0], baxter.UPPER[s0], 0.3)
    robot.send_joint_targets(arm, goal)
    robot.advance(0.05)  # moving now
    robot.hold(arm)
    held = _arm_positions(robot, arm)
    robot.advance(HOLD_S)
    drift = float(np.max(np.abs(_arm_positions(robot, arm) - held)))
    short = abs(goal[s0] - held[s0]) > 0.05  # it did stop short of the goal
    return drift <= HOLD_TOL_RAD and short, (
        f"held {abs(goal[s0] - held[s0]):.3f} rad short of the goal; drifted "
        f"{drift:.4f} rad in {HOLD_S} s (at most {HOLD_TOL_RAD})")


def _gripper(robot: RobotInterface, arm: str) -> tuple[bool, str]:
    def opening_after(verb: str, value: float = 0.0) -> float:
        robot.send_gripper(arm, verb, value)  # type: ignore[arg-type]
        robot.advance(1.0)
        return robot.read_endpoint(arm).gripper_opening

    opened = opening_after("open")
    closed = opening_after("close")
    middle = opening_after("position", (opened + closed) / 2)
    opening_after("open")
    ok = opened > closed + 0.02 and abs(middle - (opened + closed) / 2) < 0.005
    return ok, f"open {opened * 1000:.1f} mm, closed {closed * 1000:.1f} mm, halfway {middle * 1000:.1f} mm"


def _camera(robot: RobotInterface, name: str) -> tuple[bool, str]:
    w, h = CAMERA_SIZE
    r = robot.read_camera(name, w, h, depth=True)
    problems = []
    if r.rgb.shape != (h, w, 3) or r.rgb.dtype != np.uint8:
        problems.append(f"rgb {r.rgb.shape} {r.rgb.dtype}, not ({h}, {w}, 3) uint8")
    if r.depth is not None and (r.depth.shape != (h, w) or r.depth.dtype != np.float32):
        problems.append(f"depth {r.depth.shape} {r.depth.dtype}, not ({h}, {w}) float32")
    k = r.intrinsics
    if (k.width, k.height) != (w, h) or not (k.fx > 0 and k.fy > 0 and 0 <= k.cx <= w
                                               and 0 <= k.cy <= h):
        problems.append(f"intrinsics {k}")
    norm = float(np.linalg.norm(r.quaternion))
    if not abs(norm - 1.0) < 1e-3 or not np.all(np.isfinite(r.position)):
        problems.append(f"pose {np.round(r.position, 3).tolist()} q norm {norm:.4f}")
    return not problems, "; ".join(problems) or (
        f"{w}x{h}, depth {'yes' if r.depth is not None else 'no'}, fx {k.fx:.1f}")
