"""The RobotInterface contract (sim_bridge/robot_checks.py) on the MuJoCo Baxter, and on
robots broken on purpose so that each kind of check is seen to fail."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from sim_bridge.robot import EndpointReading, MujocoRobot  # noqa: E402
from sim_bridge.robot_checks import check_robot  # noqa: E402


def _failed(results) -> dict[str, str]:
    return {r.name: r.detail for r in results if not r.ok}


@pytest.mark.parametrize("scene", ["assembly", "teach", "grasp"])
def test_mujoco_robot_meets_the_contract(scene: str) -> None:
    robot = MujocoRobot(scene)
    try:
        results = check_robot(robot)
    finally:
        robot.disconnect()
    assert _failed(results) == {}
    assert len(results) >= 15 and any(r.name.startswith("camera ") for r in results)


class _Teleporting(MujocoRobot):
    """Jumps to every goal at once: no speed limit."""

    def send_joint_targets(self, arm, positions, stamp=None) -> None:
        super().send_joint_targets(arm, positions, stamp)
        sim = self._s()
        for name, q in zip(self.joint_names(arm), positions, strict=True):
            sim.data.qpos[sim.model.joint(name).qposadr[0]] = q
            sim.data.qvel[sim.model.joint(name).dofadr[0]] = 0.0


class _Deaf(MujocoRobot):
    """Ignores joint goals."""

    def send_joint_targets(self, arm, positions, stamp=None) -> None:
        pass


class _BadQuaternion(MujocoRobot):
    def read_endpoint(self, arm: str) -> EndpointReading:
        e = super().read_endpoint(arm)
        e.quaternion = [2 * v for v in e.quaternion]
        return e


class _StoppedClock(MujocoRobot):
    def time_ns(self) -> int:
        return 0


class _NoHold(MujocoRobot):
    def hold(self, arm: str) -> None:
        pass


def _right_arm_checks(robot_type: type[MujocoRobot]) -> list:
    """The checks of the right arm alone, no cameras (fast), on a fresh robot."""
    robot = robot_type("assembly")
    try:
        return check_robot(robot, arms=("right",), cameras=False)
    finally:
        robot.disconnect()


@pytest.mark.parametrize("robot_type, failing", [
    (_Deaf, "right reaches a small goal"),
    (_Teleporting, "right keeps to the speed limit"),
    (_BadQuaternion, "right endpoint is a pose, a wrench and an opening"),
    (_StoppedClock, "clock advances with advance()"),
    (_NoHold, "right holds where it is"),
])
def test_a_broken_robot_fails_its_check(robot_type, failing: str) -> None:
    results = _right_arm_checks(robot_type)
    assert failing in _failed(results), results


def test_an_exception_is_a_named_failure() -> None:
    class _Broken(MujocoRobot):
        def read_joints(self):
            raise RuntimeError("joint bus down")

    results = _right_arm_checks(_Broken)
    detail = _failed(results)["joint names and limits"]
    assert "RuntimeError: joint bus down" in detail
    # Nothing moved an arm whose joints could not be read.
    assert not any("reaches" in r.name or "holds" in r.name for r in results)
