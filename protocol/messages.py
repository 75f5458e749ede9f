"""Every payload that crosses the wire, as typed msgspec structs.

Each message carries a ``header`` and a ``schema_version``. Validation runs in
``__post_init__``, so it happens on construction *and* on decode: a message that
decodes is a message that is safe to use (finite where it must be, right shapes).
"""

from __future__ import annotations

import math
from typing import ClassVar, Literal

import msgspec

from protocol.arrays import Blob, NDArray, is_finite, nbytes
from protocol.kinect import N_JOINTS


class Header(msgspec.Struct, kw_only=True):
    """Stamp (ns, sim clock when simulated), frame, per-publisher sequence number and sender."""

    stamp_ns: int = 0
    frame_id: str = ""
    seq: int = 0
    source: str = ""


class Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Base of every wire message. Unknown fields are refused: otherwise a message of
    another type whose fields happen to fit (a MappedJoints put on cmd/{arm}/joints) would
    decode as a valid message of this one."""

    SCHEMA_VERSION: ClassVar[int] = 1
    header: Header = msgspec.field(default_factory=Header)
    schema_version: int = 1

    def __post_init__(self) -> None:
        if self.schema_version > self.SCHEMA_VERSION:
            raise ValueError(
                f"schema_version {self.schema_version} is newer than this build's "
                f"{self.SCHEMA_VERSION}"
            )
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming what is wrong; subclasses add their checks."""


def _finite(name: str, *values: float) -> None:
    if not is_finite(values):
        raise ValueError(f"{name} must be finite, got {values}")


# --------------------------------------------------------------------------- sensors

class SkeletonFrame(Message):
    """25 Kinect v2 joints (metres, camera frame) and their tracking states (0/1/2)."""

    positions: NDArray  # (25, 3) float
    states: NDArray  # (25,) uint8: 0 not tracked, 1 inferred, 2 tracked
    body_id: int = 0

    def validate(self) -> None:
        self.positions.expect((N_JOINTS, 3), name="positions")
        self.states.expect((N_JOINTS,), name="states")
        if self.states.dtype == "|u1":  # the usual case: the bytes are the values
            if max(self.states.data, default=0) > 2:
                raise ValueError("states must be 0, 1 or 2")
        else:
            st = self.states.numpy()
            if st.min(initial=0) < 0 or st.max(initial=0) > 2:
                raise ValueError("states must be 0, 1 or 2")
        # A lost joint may carry NaN; a joint reported as seen must be a real point. Most
        # frames are finite throughout, which is the cheap check.
        if not self.positions.all_finite():
            pos = self.positions.numpy()
            if not is_finite(pos[self.states.numpy() > 0]):
                raise ValueError("positions of tracked or inferred joints contain NaN or inf")


class JointState(Message):
    """Measured joint positions (rad), velocities (rad/s) and efforts (N m)."""

    names: list[str]
    position: NDArray
    velocity: NDArray
    effort: NDArray

    def validate(self) -> None:
        n = len(self.names)
        for field in ("position", "velocity", "effort"):
            getattr(self, field).expect((n,), finite=True, name=field)


class EndpointState(Message):
    """Hand pose, twist and wrist wrench in the robot base frame."""

    arm: str
    position: list[float]  # x, y, z (m)
    orientation: list[float]  # quaternion w, x, y, z
    force: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])  # N, base frame
    torque: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])  # N m
    force_hand: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])  # hand frame
    gripper_opening: float = 0.0  # m between the fingers

    def validate(self) -> None:
        for field, n in (("position", 3), ("orientation", 4), ("force", 3), ("torque", 3),
                         ("force_hand", 3)):
            v = getattr(self, field)
            if len(v) != n:
                raise ValueError(f"{field} needs {n} values, got {len(v)}")
            _finite(field, *v)


class CameraFrame(Message):
    """An image with its intrinsics and the camera pose in the base frame.

    Field names ``width``, ``height``, ``encoding``, ``step`` and ``data`` follow
    foxglove.RawImage so recordings show as images. Optical frame: z forward,
    x right, y down.
    """

    camera: str
    width: int
    height: int
    encoding: Literal["rgb8", "32FC1", "mono8"]
    step: int
    data: Blob  # bytes when built here, a read-only memoryview into the payload when decoded
    fx: float
    fy: float
    cx: float
    cy: float
    position: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    orientation: list[float] = msgspec.field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])

    BYTES_PER_PIXEL: ClassVar[dict[str, int]] = {"rgb8": 3, "32FC1": 4, "mono8": 1}

    def validate(self) -> None:
        if self.width <= 0 or self.height <= 0 or self.width * self.height > 4096 * 4096:
            raise ValueError(f"bad image size {self.width}x{self.height}")
        bpp = self.BYTES_PER_PIXEL[self.encoding]
        if self.step != self.width * bpp:
            raise ValueError(f"step {self.step} != width*{bpp}")
        if nbytes(self.data) != self.step * self.height:
            raise ValueError(f"data has {nbytes(self.data)} bytes, expected {self.step * self.height}")
        _finite("intrinsics", self.fx, self.fy, self.cx, self.cy)
        if len(self.position) != 3 or len(self.orientation) != 4:
            raise ValueError("camera pose needs 3 position and 4 quaternion values")
        _finite("camera pose", *self.position, *self.orientation)


class ObjectDetection(msgspec.Struct, kw_only=True):
    """One object found in an image, located in the base frame."""

    label: str
    position: list[float]  # x, y, z (m), base frame
    pixel: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0])  # u, v
    yaw: float = 0.0  # rad, about base z
    area_px: float = 0.0
    confidence: float = 1.0

    def __post_init__(self) -> None:
        if len(self.position) != 3:
            raise ValueError("position needs 3 values")
        _finite("detection", *self.position, *self.pixel, self.yaw, self.area_px, self.confidence)


class ObjectDetections(Message):
    """All objects one camera saw in one frame, with that camera's pose in the base frame
    (optical convention), so skeleton points from the same sensor can be put in the base frame."""

    camera: str
    objects: list[ObjectDetection] = msgspec.field(default_factory=list)
    camera_position: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    camera_orientation: list[float] = msgspec.field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])


# --------------------------------------------------------------------------- robot commands

class JointCommand(Message):
    """Joint position targets for one arm (rad). Only the executor publishes these."""

    arm: str
    names: list[str]
    positions: NDArray
    velocities: NDArray | None = None  # optional feed-forward (rad/s)

    def validate(self) -> None:
        n = len(self.names)
        if n == 0:
            raise ValueError("names must not be empty")
        self.positions.expect((n,), finite=True, name="positions")
        if self.velocities is not None:
            self.velocities.expect((n,), finite=True, name="velocities")


class GripperCommand(Message):
    """Open, close, or move the fingers to an opening (m)."""

    arm: str
    command: Literal["open", "close", "position"]
    position: float = 0.0
    max_force: float = 20.0  # N

    def validate(self) -> None:
        _finite("gripper", self.position, self.max_force)


class Fault(Message):
    """Something refused or failed; ``code`` is machine-readable, ``message`` for people."""

    node: str
    code: str
    message: str
    key: str = ""


class Clock(Message):
    """Simulation time; ``header.stamp_ns`` is the sim time."""

    real_time_factor: float = 1.0


# --------------------------------------------------------------------------- simulation

class PuppetState(Message):
    """The teacher's true body (named points, base frame) and grip, to pose the sim puppet."""

    names: list[str]
    points: NDArray  # (N, 3)
    grasping: bool = False
    block_position: list[float] | None = None
    # The person's target block centre (base frame) when their layout changes between
    # demonstrations (issue #20, varied layouts); None: it stays where the scene puts it.
    target_position: list[float] | None = None
    # The person's wall (obstacle teaching) as x, y, z (centre, base frame, m) and yaw (rad)
    # when it moves with their layout; None: it stays where the scene puts it.
    wall_pose: list[float] | None = None

    def validate(self) -> None:
        self.points.expect((len(self.names), 3), finite=True, name="points")
        for name, n in (("target_position", 3), ("wall_pose", 4)):
            v = getattr(self, name)
            if v is not None and (len(v) != n or not all(math.isfinite(x) for x in v)):
                raise ValueError(f"PuppetState.{name} needs {n} finite numbers, got {v!r}")


class ObjectPose(msgspec.Struct, kw_only=True):
    name: str
    position: list[float]
    orientation: list[float]  # w, x, y, z


class ObstacleTruth(msgspec.Struct, kw_only=True):
    """What touched the scene's obstacle since the simulator started (ground truth)."""

    contact_samples: dict[str, int] = msgspec.field(default_factory=dict)  # samples (one every sample_s) in contact, per toucher: "robot" or a block's name
    sample_s: float = 0.02  # s of sim time between samples
    max_penetration: float = 0.0  # m, deepest contact
    max_force: float = 0.0  # N, largest normal force of one contact
    min_clearance: float | None = None  # m, nearest the gripper and the blocks came (None: not measured)


class SimTruth(Message):
    """Ground-truth object poses, for evaluation only (never for control); in a scene with an
    obstacle also what touched it (``obstacle``; None elsewhere)."""

    objects: list[ObjectPose] = msgspec.field(default_factory=list)
    obstacle: ObstacleTruth | None = None


# --------------------------------------------------------------------------- teaching and learning

class MappedJoints(Message):
    """Joint targets for one arm computed from the teacher's skeleton, or why there are none.

    A frame that could not be mapped carries no angles at all (``ok`` False, ``names`` and
    ``positions`` empty, ``reason`` saying why), so no consumer can mistake it for a target.
    """

    arm: str
    names: list[str]
    positions: NDArray  # (n,) rad, one per name; empty when ok is False
    ok: bool = True
    reason: str = ""  # why the frame could not be mapped (empty when ok)
    hand_position: list[float] | None = None  # the teacher's hand, camera frame (m)

    def validate(self) -> None:
        self.positions.expect((len(self.names),), finite=True, name="positions")
        if self.ok and not self.names:
            raise ValueError("MappedJoints with ok=True needs joint names and positions")
        if not self.ok and self.names:
            raise ValueError("MappedJoints with ok=False carries no joint angles "
                             f"(got {len(self.names)} names)")
        if not self.ok and not self.reason:
            raise ValueError("MappedJoints with ok=False needs a reason")


class SegmentEvent(Message):
    """Start or end of a demonstration, found from object-hand distance."""

    event: Literal["start", "end", "abort"]
    demo_id: str
    arm: str = "right"
    reason: str = ""
    start_stamp_ns: int = 0
    end_stamp_ns: int = 0
    thresholds: dict[str, float] = msgspec.field(default_factory=dict)
    # On an end: how far (m) the carried object's underside stayed above the top of an
    # obstacle it passed over, the least over the demonstration; None: it passed over none
    # (or was not seen while over one).
    obstacle_clearance_m: float | None = None


class Lineage(msgspec.Struct, kw_only=True):
    """Where a demonstration came from and with what settings."""

    source: str = ""
    segment_start_ns: int = 0
    segment_end_ns: int = 0
    segmentation: dict[str, float] = msgspec.field(default_factory=dict)
    smoother: dict[str, float] = msgspec.field(default_factory=dict)
    obstacle_clearance_m: float | None = None  # m, the segment's (SegmentEvent's) clearance over an obstacle


class Demonstration(Message):
    """One recorded demonstration of a skill."""

    demo_id: str
    skill: str
    arm: str
    joint_names: list[str]
    times: NDArray  # (T,) s from the start
    positions: NDArray  # (T, n) rad
    hand_track: NDArray | None = None  # (T, 3)
    object_track: NDArray | None = None  # (T, 3)
    lineage: Lineage = msgspec.field(default_factory=Lineage)

    def validate(self) -> None:
        self.times.expect((None,), finite=True, name="times")
        t = self.times.shape[0]
        self.positions.expect((t, len(self.joint_names)), finite=True, name="positions")
        for field in ("hand_track", "object_track"):
            arr = getattr(self, field)
            if arr is not None:
                arr.expect((t, 3), name=field)


class DemoVerdict(Message):
    """The learner's verdict on one demonstration when it arrives (accepted and stored, or
    refused, with every reason; services/learner/feasibility.py). ``demo_id`` is the id of the
    segment events; ``stored_as`` says where it went: ``demos/<id>`` (learned from),
    ``rejected/<id>`` (kept for inspection, never learned from) or "" (not stored)."""

    demo_id: str
    skill: str
    arm: str = "right"
    accepted: bool = True
    reasons: list[str] = msgspec.field(default_factory=list)  # why refused, each with its number
    figures: dict[str, float] = msgspec.field(default_factory=dict)  # what the check measured
    notes: list[str] = msgspec.field(default_factory=list)  # checks that did not run, and why
    stored_as: str = ""


class FitReport(msgspec.Struct, kw_only=True):
    log_likelihood: float = math.nan
    n_iter: int = 0
    converged: bool = False
    bic: float = math.nan


class SkillModel(Message):
    """A GMM over [t, q_1..q_n]."""

    skill: str
    variables: list[str]
    priors: NDArray  # (K,)
    means: NDArray  # (K, D)
    covariances: NDArray  # (K, D, D)
    n_states: int
    fit: FitReport = msgspec.field(default_factory=FitReport)
    demo_ids: list[str] = msgspec.field(default_factory=list)
    lineage: dict[str, str] = msgspec.field(default_factory=dict)

    def validate(self) -> None:
        k, d = self.n_states, len(self.variables)
        self.priors.expect((k,), finite=True, name="priors")
        self.means.expect((k, d), finite=True, name="means")
        self.covariances.expect((k, d, d), finite=True, name="covariances")


class SkillRange(msgspec.Struct, kw_only=True):
    """What the demonstrations covered: the spread (min, max over the demonstrations) of the
    hand's displacement from the grasp (A) to the place (B), in the base frame. ``distance``
    is the horizontal (xy) length, ``direction`` its angle from base +x towards +y (unwrapped
    around the demonstrations' circular mean, so ``direction_min_rad`` may be below -pi),
    ``height`` the change in z (place minus grasp)."""

    n_demos: int
    distance_min_m: float
    distance_max_m: float
    direction_min_rad: float
    direction_max_rad: float
    height_min_m: float
    height_max_m: float

    def __post_init__(self) -> None:
        _finite("skill range", self.distance_min_m, self.distance_max_m, self.direction_min_rad,
                self.direction_max_rad, self.height_min_m, self.height_max_m)
        if self.n_demos < 1:
            raise ValueError(f"skill range needs at least one demonstration, got {self.n_demos}")
        for name, low, high in (("distance", self.distance_min_m, self.distance_max_m),
                                ("direction", self.direction_min_rad, self.direction_max_rad),
                                ("height", self.height_min_m, self.height_max_m)):
            if low > high:
                raise ValueError(f"skill range: {name} min {low} > max {high}")
        if self.direction_max_rad - self.direction_min_rad >= 2 * math.pi:
            raise ValueError("skill range: direction spread must be less than a full turn")


class Trajectory(Message):
    """A regenerated trajectory: times, mean joint positions and their covariances. A TP
    skill's hand path uses the same message with ``joint_names`` ``hand_x, hand_y, hand_z``
    (metres, base frame)."""

    skill: str
    arm: str
    joint_names: list[str]
    times: NDArray  # (T,)
    means: NDArray  # (T, n)
    covariances: NDArray | None = None  # (T, n, n)
    demo_range: SkillRange | None = None  # what the demonstrations covered (None: not known)
    # m: the least clearance the demonstrations kept over an obstacle they carried over (the
    # carried object's underside above its top); None: none passed over one. The executor
    # keeps a reproduction at least this far above obstacles.
    demo_clearance_m: float | None = None

    def validate(self) -> None:
        self.times.expect((None,), finite=True, name="times")
        if self.demo_clearance_m is not None and not (
                math.isfinite(self.demo_clearance_m) and self.demo_clearance_m >= 0):
            raise ValueError(f"demo_clearance_m must be finite and >= 0, got "
                             f"{self.demo_clearance_m!r}")
        t, n = self.times.shape[0], len(self.joint_names)
        self.means.expect((t, n), finite=True, name="means")
        if self.covariances is not None:
            self.covariances.expect((t, n, n), finite=True, name="covariances")


# The joint_names of a Trajectory that is a hand path (m, base frame), not joint angles.
HAND_PATH_NAMES: tuple[str, ...] = ("hand_x", "hand_y", "hand_z")


class SkillReproduction(Message):
    """The learner's answer to a reproduce query (``learner/reproduce/{skill}``): the TP
    skill's hand path for the layout asked for, or why there is none (``ok`` False,
    ``reason`` saying what was wrong with the request or the model). ``layout`` echoes the
    request as understood: grasp_x..z, place_x..z (m) and yaw (rad)."""

    skill: str
    ok: bool
    reason: str = ""
    path: Trajectory | None = None  # hand path, joint_names hand_x, hand_y, hand_z
    layout: dict[str, float] = msgspec.field(default_factory=dict)

    def validate(self) -> None:
        if self.ok and self.path is None:
            raise ValueError("SkillReproduction with ok=True needs a path")
        if not self.ok and (self.path is not None or not self.reason):
            raise ValueError("SkillReproduction with ok=False carries no path and needs a reason")
        _finite("layout", *self.layout.values())


# --------------------------------------------------------------------------- task level

TaskVerb = Literal["teach", "learn", "reproduce", "pause", "resume", "abort", "reset"]


class TaskCommand(Message):
    """An operator's command to the sequencer."""

    command: TaskVerb
    skill: str = "assembly"
    args: dict[str, str] = msgspec.field(default_factory=dict)


class TaskStatus(Message):
    """The state machine's state path (e.g. ``reproduce/insert/descend``) after a transition."""

    state: str
    previous: str = ""
    trigger: str = ""
    cause: str = ""
    progress: float = 0.0
    detail: dict[str, str] = msgspec.field(default_factory=dict)


ExecutorAction = Literal[
    "follow", "stop", "hold", "locate", "approach", "descend", "grasp", "lift",
    "transport", "align", "insert", "release", "retreat", "home",
]


class ExecutorGoal(Message):
    """A motion for the executor; ``params`` holds numbers such as target positions."""

    goal_id: str
    action: ExecutorAction
    arm: str = "right"
    params: dict[str, float] = msgspec.field(default_factory=dict)
    timeout_s: float = 30.0

    def validate(self) -> None:
        _finite("params", *self.params.values(), self.timeout_s)


class ExecutorResult(Message):
    """How a goal ended."""

    goal_id: str
    action: str
    success: bool
    cause: str = ""
    detail: dict[str, float] = msgspec.field(default_factory=dict)
    # Which way the action ran where there are two (transport: "learned", or "min_jerk" when
    # it fell back), and why; empty for actions with one way and in older payloads.
    path: str = ""
    path_reason: str = ""


class Health(Message):
    """A node's vital signs, published every second."""

    node: str
    pid: int = 0
    host: str = ""
    uptime_s: float = 0.0
    state: str = "running"
    msgs_in: dict[str, int] = msgspec.field(default_factory=dict)
    msgs_out: dict[str, int] = msgspec.field(default_factory=dict)
    decode_errors: dict[str, int] = msgspec.field(default_factory=dict)
    last_error: str = ""
    rss_bytes: int = 0


class NodeInfo(Message):
    """What a running node is (``lfd describe``): its kind, where it runs, the key templates
    it reads and writes, and the config it runs with. Served on request, not published."""

    node: str
    kind: str = ""
    pid: int = 0
    host: str = ""
    started_ns: int = 0  # wall clock
    inputs: list[str] = msgspec.field(default_factory=list)  # key template names (protocol/keys.py)
    outputs: list[str] = msgspec.field(default_factory=list)
    config_json: str = ""  # the node's config dataclass, field -> value, as a JSON object
    # How Zenoh callbacks reach the node's loop: "inline" (the gated loop lends itself while
    # asleep), "hand-off" (call_soon_threadsafe), or "hand-off (...)" naming the asyncio
    # internals the gated loop found missing and fell back from.
    delivery: str = ""


# Every message type by name, for `lfd pub`, the recorder and schema export.
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.__name__: cls
    for cls in (
        SkeletonFrame, JointState, EndpointState, CameraFrame, ObjectDetections, JointCommand,
        GripperCommand, Fault, Clock, PuppetState, SimTruth, MappedJoints, SegmentEvent,
        Demonstration, DemoVerdict, SkillModel, Trajectory, SkillReproduction, TaskCommand,
        TaskStatus, ExecutorGoal, ExecutorResult, Health, NodeInfo,
    )
}
