"""Kinect v2 skeleton layout: the 25 joint names in sensor order and tracking states."""

from __future__ import annotations

KINECT_JOINTS: tuple[str, ...] = (
    "SpineBase", "SpineMid", "Neck", "Head",
    "ShoulderLeft", "ElbowLeft", "WristLeft", "HandLeft",
    "ShoulderRight", "ElbowRight", "WristRight", "HandRight",
    "HipLeft", "KneeLeft", "AnkleLeft", "FootLeft",
    "HipRight", "KneeRight", "AnkleRight", "FootRight",
    "SpineShoulder", "HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight",
)
N_JOINTS = len(KINECT_JOINTS)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(KINECT_JOINTS)}

# Tracking states as the Kinect SDK reports them.
NOT_TRACKED = 0
INFERRED = 1
TRACKED = 2

# The simulator's teaching puppet (Simulator.pose_puppet point names) and the Kinect joints
# that pose it: what the synthetic teacher and a replayed recording send on sim/puppet.
PUPPET_JOINTS: dict[str, str] = {
    "head": "Head", "neck": "Neck", "spine_shoulder": "SpineShoulder", "spine_base": "SpineBase",
    "shoulder_left": "ShoulderLeft", "shoulder_right": "ShoulderRight",
    "elbow_left": "ElbowLeft", "elbow_right": "ElbowRight",
    "hand_left": "HandLeft", "hand_right": "HandRight",
}
