"""The robot-inverse teacher: a synthetic person who demonstrates "carry block A onto block B"
through the skeleton-joint mapping, seen by a Kinect (pure: no Zenoh, no asyncio, no MuJoCo).

Its skeleton is made *from the robot*: it plans the robot's hand path, solves Baxter's IK
along it and inverts the mapping into a body that maps back to exactly those joints, so every
demonstration is robot-feasible by construction. That makes it a test tool (a known answer
for the mapper, the segmenter and the learner), not a model of a person: the human teacher
(:mod:`sim_bridge.human`) moves in its own space. The teacher node picks one by ``model``.

One concern per module:

* :mod:`.config` -- every knob (the task and the facts of ``scene_teach.xml`` are in
  :mod:`sim_bridge.teach_scene`, shared with the human teacher and the node);
* :mod:`.plan` -- **the plan**: the robot's hand path per demonstration (rest -> above A ->
  down to A, "grasp", carry along an arc to above B, set down, release, withdraw), seeded
  variability between demonstrations, Baxter's S0-E1 solved along it with the mapper's fixed
  wrist, and its timing;
* :mod:`.body` -- **the body**: the mapping (thesis eq. 4.1-4.10) inverted analytically into a
  Kinect skeleton of human proportions, standing across the table facing the robot (about
  1.9 m from the head camera), bowing at the hips just enough that at the grasp pose the hand
  is on a block resting on the table and standing so that at the place pose the block is over
  ``teacher_target``. The person carries *their* block on *their* side of the table while the
  robot mirrors the arm angles; perception and the segmenter see the person's hand and block;
* :mod:`.feedback` -- **the closed loop** (thesis §5.2.1): moving ahead of a lagging robot,
  correcting a robot that lands off;
* :mod:`sim_bridge.kinect_noise` (shared with the human teacher) -- **the Kinect**: 30 Hz with
  stamp jitter and about 1.6 % dropped frames, white noise per joint at the measured levels,
  "inferred" episodes;
* :mod:`.core` -- :class:`Teacher`, which plays them frame by frame and **reports ground
  truth**: per frame the true body, hand and block in the base and Kinect frames (for
  ``PuppetState``); per demonstration the times of contact, grasp, lift, placed and release
  (:class:`DemoTruth`).

Times are teacher seconds from the start of the run; the node
(:mod:`sim_bridge.teacher_node`) adds the clock's origin.
"""

from sim_bridge.kinect_noise import NOISE_RESIDUAL_MM, KinectNoise
from sim_bridge.robot_inverse_teacher.body import Body, Person
from sim_bridge.robot_inverse_teacher.config import (
    FROZEN_PHASES,
    GRASPING_PHASES,
    Phase,
    TeacherConfig,
)
from sim_bridge.robot_inverse_teacher.core import DemoTruth, Teacher, TeacherFrame, round_trip_error
from sim_bridge.robot_inverse_teacher.feedback import ClosedLoop, FeedbackLog
from sim_bridge.robot_inverse_teacher.plan import ArmSolution, DemoPlan, Planner, Segment, solve_arm
from sim_bridge.teach_scene import (  # the scene's facts and the task, for this package's users
    BLOCK_HALF_HEIGHT,
    FLOOR_Z,
    HEAD_CAMERA_ORIENTATION,
    HEAD_CAMERA_POSITION,
    TABLE_Z,
    TEACHER_TARGET,
    Task,
)

__all__ = [
    "BLOCK_HALF_HEIGHT", "FLOOR_Z", "FROZEN_PHASES", "GRASPING_PHASES",
    "HEAD_CAMERA_ORIENTATION", "HEAD_CAMERA_POSITION", "NOISE_RESIDUAL_MM", "TABLE_Z",
    "TEACHER_TARGET", "ArmSolution", "Body", "ClosedLoop", "DemoPlan", "DemoTruth",
    "FeedbackLog", "KinectNoise", "Person", "Phase", "Planner", "Segment", "Task", "Teacher",
    "TeacherConfig", "TeacherFrame", "round_trip_error", "solve_arm",
]
