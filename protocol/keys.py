"""The one place where key expressions are built. No key string lives anywhere else.

All keys sit under ``lfd/{robot}/``. Each template is registered with its message
type, so tools (echo, record, replay) can decode any key they see.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

from protocol import messages as m

ROOT = "lfd"
DEFAULT_ROBOT = "baxter"

Kind = Literal["sensor", "command", "event", "query", "status"]


@dataclass(frozen=True)
class KeySpec:
    """A key template relative to ``lfd/{robot}/``, its payload type and delivery kind.

    ``sensor`` keys are read latest-value (stale samples are useless); ``command`` and
    ``event`` keys are read first-in first-out (none may be lost).
    """

    name: str
    template: str
    type: type[m.Message] | None
    kind: Kind

    @cached_property
    def regex(self) -> re.Pattern[str]:
        pattern = re.sub(r"\\\{(\w+)\\\}", r"(?P<\1>[^/]+)", re.escape(self.template))
        return re.compile(pattern + r"\Z")


SPECS: tuple[KeySpec, ...] = (
    KeySpec("skeleton_raw", "sensors/skeleton/raw", m.SkeletonFrame, "sensor"),
    KeySpec("skeleton_smoothed", "sensors/skeleton/smoothed", m.SkeletonFrame, "sensor"),
    KeySpec("camera_rgb", "sensors/camera/{cam}/rgb", m.CameraFrame, "sensor"),
    KeySpec("camera_depth", "sensors/camera/{cam}/depth", m.CameraFrame, "sensor"),
    KeySpec("objects", "perception/objects", m.ObjectDetections, "sensor"),
    KeySpec("mapped", "teach/mapped/{arm}", m.MappedJoints, "sensor"),
    KeySpec("joint_states", "robot/joint_states", m.JointState, "sensor"),
    KeySpec("endpoint", "robot/{arm}/endpoint", m.EndpointState, "sensor"),
    KeySpec("cmd_joints", "cmd/{arm}/joints", m.JointCommand, "command"),
    KeySpec("cmd_gripper", "cmd/{arm}/gripper", m.GripperCommand, "command"),
    KeySpec("task_cmd", "task/cmd", m.TaskCommand, "command"),
    KeySpec("task_status", "task/status", m.TaskStatus, "event"),
    KeySpec("task_segment", "task/segment", m.SegmentEvent, "event"),
    KeySpec("executor_goal", "executor/goal", m.ExecutorGoal, "command"),
    KeySpec("executor_result", "executor/result", m.ExecutorResult, "event"),
    KeySpec("demo", "learner/demos/{demo_id}", m.Demonstration, "query"),
    KeySpec("demo_verdict", "learner/verdict", m.DemoVerdict, "event"),
    KeySpec("model", "learner/models/{skill}", m.SkillModel, "query"),
    KeySpec("trajectory", "learner/trajectory", m.Trajectory, "event"),
    # The TP skill reproduced for a new layout; selector parameters grasp=x,y,z;place=x,y,z
    # (hand positions, m, base frame) and optionally yaw=rad (services/learner/tp_skill.py).
    KeySpec("reproduce", "learner/reproduce/{skill}", m.SkillReproduction, "query"),
    KeySpec("health", "health/{node}", m.Health, "status"),
    KeySpec("fault", "faults/{node}", m.Fault, "event"),
    KeySpec("alive", "alive/{node}", None, "status"),
    KeySpec("info", "info/{node}", m.NodeInfo, "query"),
    KeySpec("clock", "clock", m.Clock, "sensor"),
    KeySpec("puppet", "sim/puppet", m.PuppetState, "sensor"),
    KeySpec("truth", "sim/truth", m.SimTruth, "sensor"),
)
SPEC_BY_NAME: dict[str, KeySpec] = {s.name: s for s in SPECS}


# Key parameters that name an open-ended set: a demonstration per recording, any node or
# skill a deployment (or a hostile client) makes up. Nodes count such keys per template,
# not per key, so a long-running node's health report and memory do not grow with each.
OPEN_ENDED_PARAMS = frozenset({"demo_id", "node", "skill"})


class UnknownKeyError(LookupError):
    """A key that no template matches."""


class Keys:
    """Key expressions for one robot: ``Keys("baxter").cmd_joints("right")``."""

    def __init__(self, robot: str = DEFAULT_ROBOT) -> None:
        if not re.fullmatch(r"[A-Za-z0-9_\-]+", robot):
            raise ValueError(f"robot name {robot!r} must be letters, digits, '_' or '-'")
        self.robot = robot
        self.prefix = f"{ROOT}/{robot}/"

    def build(self, name: str, **params: str) -> str:
        """The concrete key of template ``name`` with its parameters filled in."""
        spec = SPEC_BY_NAME[name]
        for value in params.values():
            if not value or "/" in value or "*" in value:
                raise ValueError(f"key parameter {value!r} must be a non-empty chunk")
        return self.prefix + spec.template.format(**params)

    def pattern(self, name: str) -> str:
        """A wildcard expression covering every instance of template ``name``."""
        return self.prefix + re.sub(r"\{\w+\}", "*", SPEC_BY_NAME[name].template)

    @property
    def everything(self) -> str:
        return self.prefix + "**"

    def parse(self, key: str) -> tuple[KeySpec, dict[str, str]]:
        """The template and parameters of a concrete key; raises ``UnknownKeyError`` if none fits."""
        if not key.startswith(self.prefix):
            raise UnknownKeyError(f"key {key!r} is not under {self.prefix}")
        rest = key[len(self.prefix):]
        for spec in SPECS:
            match = spec.regex.match(rest)
            if match:
                return spec, match.groupdict()
        raise UnknownKeyError(f"no message type is registered for key {key!r}")

    def counted(self, key: str) -> str:
        """The key a node counts ``key`` under: the key itself, or its template with the
        open-ended parameters as ``*`` (every demonstration as ``learner/demos/*``). Keys that
        no template matches share one entry, the wildcard of everything."""
        try:
            spec, params = self.parse(key)
        except UnknownKeyError:
            return self.everything
        if OPEN_ENDED_PARAMS.isdisjoint(params):
            return key
        return self.prefix + spec.template.format(
            **{k: "*" if k in OPEN_ENDED_PARAMS else v for k, v in params.items()})

    def type_of(self, key: str) -> type[m.Message] | None:
        return self.parse(key)[0].type

    # Short names for the keys nodes use most.
    skeleton_raw = property(lambda self: self.build("skeleton_raw"))
    skeleton_smoothed = property(lambda self: self.build("skeleton_smoothed"))
    objects = property(lambda self: self.build("objects"))
    joint_states = property(lambda self: self.build("joint_states"))
    task_cmd = property(lambda self: self.build("task_cmd"))
    task_status = property(lambda self: self.build("task_status"))
    task_segment = property(lambda self: self.build("task_segment"))
    executor_goal = property(lambda self: self.build("executor_goal"))
    executor_result = property(lambda self: self.build("executor_result"))
    trajectory = property(lambda self: self.build("trajectory"))
    demo_verdict = property(lambda self: self.build("demo_verdict"))
    clock = property(lambda self: self.build("clock"))
    puppet = property(lambda self: self.build("puppet"))
    truth = property(lambda self: self.build("truth"))

    def camera(self, cam: str, stream: Literal["rgb", "depth"]) -> str:
        return self.build(f"camera_{stream}", cam=cam)

    def mapped(self, arm: str) -> str:
        return self.build("mapped", arm=arm)

    def endpoint(self, arm: str) -> str:
        return self.build("endpoint", arm=arm)

    def cmd_joints(self, arm: str) -> str:
        return self.build("cmd_joints", arm=arm)

    def cmd_gripper(self, arm: str) -> str:
        return self.build("cmd_gripper", arm=arm)

    def demo(self, demo_id: str) -> str:
        return self.build("demo", demo_id=demo_id)

    def model(self, skill: str) -> str:
        return self.build("model", skill=skill)

    def reproduce(self, skill: str) -> str:
        return self.build("reproduce", skill=skill)

    def health(self, node: str) -> str:
        return self.build("health", node=node)

    def fault(self, node: str) -> str:
        return self.build("fault", node=node)

    def alive(self, node: str) -> str:
        return self.build("alive", node=node)

    def relative(self, key: str) -> str:
        """``key`` without this robot's ``lfd/{robot}/`` prefix (as it is if it has none)."""
        return key[len(self.prefix):] if key.startswith(self.prefix) else key

    def info(self, node: str) -> str:
        return self.build("info", node=node)
