"""Every runnable node by name, imported lazily so `lfd --help` stays fast."""

from __future__ import annotations

import importlib

from services.runtime import Node

NODES: dict[str, str] = {
    "sim_bridge": "sim_bridge.node:SimBridgeNode",
    "teacher": "sim_bridge.teacher_node:TeacherNode",
    "skeleton_replay": "sim_bridge.skeleton_replay:SkeletonReplayNode",
    "smoother": "services.smoother.node:SmootherNode",
    "mapper": "services.mapper.node:MapperNode",
    "perception": "services.perception.node:PerceptionNode",
    "learner": "services.learner.node:LearnerNode",
    "executor": "services.executor.node:ExecutorNode",
    "sequencer": "statemachine.node:SequencerNode",
    "recorder": "services.recorder.node:RecorderNode",
    "replay": "services.recorder.node:ReplayNode",
}


class UnknownNodeError(LookupError):
    """No node is registered under that name."""


def node_class(name: str) -> type[Node]:
    """The Node subclass registered as ``name``; the error lists what exists. A node whose
    module fails to import raises that import error, naming the module: nothing is skipped."""
    target = NODES.get(name)
    if target is None:
        raise UnknownNodeError(f"unknown node {name!r}; nodes: {', '.join(sorted(NODES))}")
    module_name, _, cls_name = target.partition(":")
    module = importlib.import_module(module_name)
    try:
        return getattr(module, cls_name)
    except AttributeError:
        raise ImportError(f"node {name!r}: {module_name} has no class {cls_name}") from None


def node_names() -> list[str]:
    """Every registered node's name, in registration order."""
    return list(NODES)
