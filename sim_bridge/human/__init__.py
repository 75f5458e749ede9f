"""The human teacher (issue #19): a person who demonstrates "carry my block onto my target"
with their own arm, in their own space and proportions, seen by a Kinect; the robot's joints
are whatever the skeleton mapping makes of that arm (pure: numpy only; no Zenoh, no asyncio,
no MuJoCo). Unlike ``sim_bridge.robot_inverse_teacher`` nothing here knows the robot: this
package imports neither the executor's IK nor the mapper (an import-linter contract and a
unit test check it).

* :mod:`.body` -- segment lengths measured on the real Kinect recordings, human joint limits,
  a seeded population of people (:class:`Person`: sizes and habits), the standing trunk;
* :mod:`.arm` -- a 3-DOF shoulder, elbow and wrist: forward kinematics and the analytic
  inverse with the elbow swivel as the person's free choice;
* :mod:`.motion` -- minimum-jerk movements timed by Fitts' law, pauses at grasp and release,
  signal-dependent motor noise, the bow a reach needs;
* :mod:`.adapt` -- the person watching the robot's gripper (late and coarsely) and adapting;
* :mod:`.teacher` -- :class:`HumanTeacher`, frame by frame with the ground truth;
* :mod:`.scene` -- the facts of ``scene_teach.xml`` it relies on.

See docs/human_teacher.md.
"""

from sim_bridge.human.adapt import Adaptation, FeedbackLog, Watcher
from sim_bridge.human.arm import (
    ArmAngles,
    ArmFrame,
    ArmLengths,
    ArmSolution,
    forward_kinematics,
    solve_arm,
)
from sim_bridge.human.body import (
    HUMAN_LIMITS,
    MEASURED,
    SEGMENTS,
    JointLimits,
    Person,
    SegmentStats,
    Stance,
    measure_segments,
)
from sim_bridge.human.motion import DemoPlan, MotorNoise, Segment, fitts_duration, min_jerk
from sim_bridge.human.teacher import DemoTruth, HumanTeacher, HumanTeacherConfig, TeacherFrame

__all__ = [
    "HUMAN_LIMITS", "MEASURED", "SEGMENTS", "Adaptation", "ArmAngles", "ArmFrame", "ArmLengths",
    "ArmSolution", "DemoPlan", "DemoTruth", "FeedbackLog", "HumanTeacher", "HumanTeacherConfig",
    "JointLimits", "MotorNoise", "Person", "Segment", "SegmentStats", "Stance", "TeacherFrame",
    "Watcher", "fitts_duration", "forward_kinematics", "measure_segments", "min_jerk",
    "solve_arm",
]
