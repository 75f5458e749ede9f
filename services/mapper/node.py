"""Mapper node: smoothed skeleton frames in, Baxter joint targets per arm out (thesis §4.3)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol.arrays import NDArray
from protocol.baxter import ARMS, arm_joint_names
from protocol.kinect import JOINT_INDEX, NOT_TRACKED
from protocol.messages import Header, MappedJoints, SkeletonFrame
from services.mapper.skeleton_map import DEFAULT_W1, MapperConfig, map_frame_arms
from services.runtime import Node, NodeConfig

HAND = {"right": JOINT_INDEX["HandRight"], "left": JOINT_INDEX["HandLeft"]}
_NO_ANGLES = np.empty(0, np.float64)  # the positions of a frame that was not mapped


@dataclass
class MapperNodeConfig(NodeConfig):
    arms: list[str] = field(default_factory=lambda: list(ARMS))  # robot arms to publish (right, left)
    mirror: bool = False  # teacher's right arm drives the robot's left arm and vice versa
    clamp: bool = True  # clamp targets to Baxter's joint limits
    w_s0: float = 1.0  # scale factor of S0 (thesis eq. 4.3)
    w_s1: float = 1.0  # scale factor of S1 (eq. 4.5)
    w_e0: float = 1.0  # scale factor of E0 (eq. 4.8)
    w_e1: float = 1.0  # scale factor of E1 (eq. 4.10)
    w0: float = 0.0  # fixed W0 of the right arm (rad); the left arm gets -w0
    w1: float = DEFAULT_W1  # fixed W1 (rad): keeps the gripper roughly perpendicular to the table
    w2: float = 0.0  # fixed W2 of the right arm (rad); the left arm gets -w2
    accept_inferred: bool = True  # use joints the Kinect reports as inferred
    min_segment: float = 0.03  # m; shorter body segments give no direction (frame not mapped)
    min_angle_deg: float = 2.0  # segments closer to parallel than this make a frame unmappable
    signed_s0: bool = False  # give S0's angle a sign (reach across the body); thesis: unsigned
    signed_e0: bool = False  # give E0's angle a sign (forearm inwards/outwards); thesis: unsigned

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.arms or any(a not in ARMS for a in self.arms) or len(set(self.arms)) != len(self.arms):
            raise ValueError(f"arms must be distinct names from {ARMS}, got {self.arms!r}")
        self.mapper_config()  # validates the mapping fields; its ValueError names the field

    def mapper_config(self) -> MapperConfig:
        """The pure mapper's settings."""
        return MapperConfig(
            w_s0=self.w_s0, w_s1=self.w_s1, w_e0=self.w_e0, w_e1=self.w_e1,
            wrist=(self.w0, self.w1, self.w2), mirror=self.mirror, clamp=self.clamp,
            accept_inferred=self.accept_inferred, min_segment=self.min_segment,
            min_angle_deg=self.min_angle_deg, signed_s0=self.signed_s0, signed_e0=self.signed_e0)


class MapperNode(Node):
    """Turns sensors/skeleton/smoothed into teach/mapped/{arm}: S0, S1, E0, E1 from the
    teacher's arm angles (skeleton-joint mapping), W0-W2 fixed; for a frame it cannot map,
    no angles (ok=False, empty names and positions) and the reason."""

    kind = "mapper"
    Config = MapperNodeConfig
    inputs = ("skeleton_smoothed",)
    outputs = ("mapped",)
    config: MapperNodeConfig

    async def setup(self) -> None:
        self.mapping = self.config.mapper_config()
        self.names = {arm: list(arm_joint_names(arm)) for arm in self.config.arms}
        self.out = {arm: self.publisher(self.keys.mapped(arm), express=True)
                    for arm in self.config.arms}
        # Latest-value: a target computed from a stale skeleton is worth nothing. Inline:
        # mapped on Zenoh's thread when the loop is idle (the teach path's latency).
        self.subscribe(self.keys.skeleton_smoothed, self.on_frame, inline=True)

    def on_frame(self, key: str, frame: SkeletonFrame) -> None:
        positions = frame.positions.numpy()
        states = frame.states.numpy()
        # Each arm is published as soon as it is mapped: the first arm's target does not
        # wait for the second's mapping.
        for res in map_frame_arms(positions, states, self.mapping, self.config.arms):
            arm = res.arm
            # The teacher's hand that drives this robot arm (the other one in mirror mode).
            human = arm if not self.mapping.mirror else ("left" if arm == "right" else "right")
            hand = positions[HAND[human]]
            seen = states[HAND[human]] != NOT_TRACKED and bool(np.all(np.isfinite(hand)))
            # A frame that cannot be mapped goes out with no angles at all, only the reason:
            # a placeholder target (zeros) would look like a command to whoever reads it.
            if res.angles is not None:
                names, q = self.names[arm], np.asarray(res.angles, np.float64)
            else:
                names, q = [], _NO_ANGLES
            self.out[arm].put(MappedJoints(
                header=Header(stamp_ns=frame.header.stamp_ns, frame_id=frame.header.frame_id),
                arm=arm, names=names, positions=NDArray.of(q), ok=res.ok, reason=res.reason,
                hand_position=[float(v) for v in hand] if seen else None))
