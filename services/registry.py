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
    pass


def node_class(name: str) -> type[Node]:
    """The Node subclass registered as ``name``; the error lists what exists."""
    target = NODES.get(name)
    if target is None:
        raise UnknownNodeError(f"unknown node {name!r}; nodes: {', '.join(sorted(NODES))}")
    module_name, _, cls_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and module_name.startswith(err.name):
            raise UnknownNodeError(f"node {name!r} is not built yet ({module_name} missing)") from None
        raise
    return getattr(module, cls_name)


def available_nodes() -> list[str]:
    """Names of the nodes whose module exists in this build."""
    out = []
    for name in NODES:
        try:
            node_class(name)
        except UnknownNodeError:
            continue
        out.append(name)
    return out
