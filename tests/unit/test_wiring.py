"""deploy/wiring.toml says what the code does: every node's keys and message types."""

from __future__ import annotations

from protocol.keys import SPEC_BY_NAME
from services.runtime.registry import node_class, node_names
from services.runtime.wiring import DOC, diff


def test_wiring_document_matches_code() -> None:
    problems = diff(DOC)
    assert not problems, "deploy/wiring.toml is stale (regenerate: lfd wiring --write " \
                         "deploy/wiring.toml):\n" + "\n".join(problems)


def test_declared_ports_are_registered_keys() -> None:
    for name in node_names():
        cls = node_class(name)
        for spec in (*cls.inputs, *cls.outputs):
            assert spec == "*" or spec in SPEC_BY_NAME, f"{name} declares unknown key {spec!r}"


def test_only_the_executor_writes_commands() -> None:
    writers = [n for n in node_names()
               if {"cmd_joints", "cmd_gripper"} & set(node_class(n).outputs)]
    assert writers in ([], ["executor"]), writers
