"""What a synthetic teacher gives the node frame by frame, and each demonstration's truth;
shared by the human teacher (:mod:`sim_bridge.human`) and the robot-inverse test tool
(:mod:`sim_bridge.robot_inverse_teacher`). Pure: numpy and the Kinect's joint table only."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from protocol.kinect import JOINT_INDEX, PUPPET_JOINTS

NO_ROBOT = np.full(7, np.nan)  # a teacher with no robot angles to show (the human one)


@dataclass
class DemoTruth:
    """What really happened in one demonstration (teacher seconds)."""

    index: int
    t_start: float
    t_end: float = math.nan
    grasp: float = math.nan  # the hand closes on the block
    lift: float = math.nan  # the block starts to move
    placed: float = math.nan  # the block is set down on the target
    release: float = math.nan  # the hand opens
    contact: float = math.nan  # first frame with the hand within contact_distance of the block
    block_start: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    block_placed: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


@dataclass(frozen=True)
class TeacherFrame:
    """One Kinect frame and the truth behind it. The robot fields (``q_command``,
    ``q_intended``, ``robot_hand_intended``) are the robot-inverse teacher's: a person shows
    no robot angles and intends no robot hand, so the human teacher leaves them NaN and fills
    ``arm_angles`` and ``bow`` (their own arm and trunk) instead."""

    index: int
    t: float  # teacher seconds
    plan_time: float  # where the person is in the plan: t + any lead over a lagging robot
    dropped: bool  # the Kinect lost this frame: do not publish the skeleton
    positions: np.ndarray  # (25, 3) as the Kinect reports them (noisy; NaN where lost)
    states: np.ndarray  # (25,) uint8 tracking states
    true_kinect: np.ndarray  # (25, 3) noise-free, Kinect frame
    true_base: np.ndarray  # (25, 3) noise-free, base frame
    hand_base: np.ndarray  # the demonstrating hand (Kinect HandRight/HandLeft joint)
    hand_kinect: np.ndarray
    block_base: np.ndarray  # the person's block centre
    block_kinect: np.ndarray
    grasping: bool
    phase: str  # the teacher's phase names (each teacher's Phase literal)
    demo: int  # index of the demonstration under way, -1 between them
    q_command: np.ndarray = field(default_factory=lambda: NO_ROBOT.copy())  # (7,) the robot angles this skeleton maps to
    q_intended: np.ndarray = field(default_factory=lambda: NO_ROBOT.copy())  # (7,) the planned angles shown
    robot_hand_intended: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # base frame
    arm_angles: Any = None  # the person's own arm (sim_bridge.human.arm.ArmAngles), if a person
    bow: float = 0.0  # the person's trunk pitch (rad)

    def puppet_points(self) -> dict[str, np.ndarray]:
        """Base-frame points for Simulator.pose_puppet / PuppetState."""
        return {k: self.true_base[JOINT_INDEX[v]] for k, v in PUPPET_JOINTS.items()}
