"""The session files (deploy/sessions/*.toml) configure fields that exist, and the sessions
and the deployment manifests run the same thresholds."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import pytest

from lfd import sessions, teach
from lfd.bus_flags import add_bus_flags
from lfd.cli import manifest_specs
from lfd.demo import DEMO_SESSION, Demo, DemoOptions
from services.runtime import NodeConfig
from services.runtime import config as cfg
from services.runtime.registry import node_class, node_names
from statemachine.segmenter import SegmenterConfig
from tests.helpers import REPO

SESSIONS = sorted((REPO / "deploy" / "sessions").glob("*.toml"))


def run_config(node: str, argv: list[str]) -> NodeConfig:
    """The config ``lfd run NODE ARGV`` starts ``node`` with (its --config table, then its
    flags), parsed as cmd_run parses them."""
    cls = node_class(node)
    parser = argparse.ArgumentParser(prog=f"lfd run {node}", exit_on_error=False)
    add_bus_flags(parser)
    cfg.add_config_flags(parser, cls.Config)
    args = parser.parse_args(argv)
    return cfg.load(cls.Config, args.config, node, cfg.overrides_from_args(args))


def test_every_session_has_a_file() -> None:
    assert {p.stem for p in SESSIONS} == {"demo", "teach", "follow"}


@pytest.mark.parametrize("path", SESSIONS, ids=lambda p: p.stem)
def test_every_table_and_field_exists_on_the_node_config(path: Path) -> None:
    doc = cfg.read_toml(path)
    assert doc, f"{path} configures nothing"
    for name, table in doc.items():
        assert name in node_names(), f"{path}: [{name}] is no node"
        missing = cfg.unknown_fields(node_class(name).Config, table)
        assert not missing, f"{path}: [{name}] sets fields its config does not have: {missing}"


def test_check_session_names_an_unknown_table_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "s.toml"
    bad.write_text("[sequncer]\nwait_demo_stored = false\n")
    with pytest.raises(cfg.ConfigError, match=r"unknown table \[sequncer\]"):
        sessions.check_session(bad, teach.SESSION_NODES)
    bad.write_text("[sequencer.segmenter]\ngrasp_distance = 0.1\n")
    with pytest.raises(cfg.ConfigError, match="'segmenter.grasp_distance'"):
        sessions.check_session(bad, teach.SESSION_NODES)
    bad.write_text("[recorder]\n")  # a node, but not one lfd teach runs
    with pytest.raises(cfg.ConfigError, match=r"unknown table \[recorder\]"):
        sessions.check_session(bad, teach.SESSION_NODES)


def test_make_config_refuses_an_unknown_option() -> None:
    with pytest.raises(cfg.ConfigError, match="unknown field 'grasp_distance_m'"):
        sessions.make_config(teach.TEACH_SESSION, "sequencer", grasp_distance_m=0.1)


def test_teach_sequencer_runs_the_segmenter_defaults_and_waits_for_the_learner() -> None:
    c = teach.sequencer_config(teach.TeachOptions(demos=2, arm="left"))
    assert c.segmenter == SegmenterConfig()
    # The learner judges each demonstration: only the ones it stored count.
    assert c.machine.demos_to_learn == 2 and c.wait_demo_stored is True
    assert c.arm == "left" and c.hand_joint == "HandLeft"


def demo_config(node: str, tmp_path: Path) -> NodeConfig:
    """The config lfd demo starts ``node`` with (one of the nodes both scenes share)."""
    d = Demo(DemoOptions(out=tmp_path))
    return run_config(node, [*d.common(), *d.core_args(tmp_path / "data")[node]])


def test_single_host_manifest_runs_the_demo_thresholds(tmp_path: Path) -> None:
    specs, common = manifest_specs(str(REPO / "deploy/manifests/single-host.toml"), "local")
    seq = next(s for s in specs if s.node == "sequencer")
    deployed = run_config("sequencer", [*common, *seq.args])
    demo = demo_config("sequencer", tmp_path)
    assert deployed.segmenter == demo.segmenter
    assert deployed.pairing == demo.pairing
    assert deployed.watch_object_states == demo.watch_object_states


def test_teach_configs_take_the_session_and_the_options() -> None:
    c = teach.node_configs(teach.TeachOptions(demos=4, arm="left", seed=5, pause_s=1.0))
    assert set(c) == set(teach.SESSION_NODES)
    assert c["perception"].max_objects == 3 and c["perception"].colors["blue"]
    assert c["sim_bridge"].wrist_rate_hz == 0.0 and c["sim_bridge"].seed == 5
    assert c["mapper"].arms == ["left"] and c["executor"].arm == "left"
    assert c["teacher"].demos == 4 and c["teacher"].pause_s == 1.0
    assert c["learner"].arm == "left"
    assert teach.node_configs(teach.TeachOptions(data_dir="/x"))["learner"].data_dir == "/x"


def test_follow_configs_take_the_session_and_the_options() -> None:
    from lfd import follow

    c = follow.node_configs(follow.FollowOptions(file="rec.csv", lead_in_s=3.0, mirror=True))
    assert set(c) == set(follow.FOLLOW_NODES)
    assert c["skeleton_replay"].puppet is True and c["skeleton_replay"].file == "rec.csv"
    assert c["skeleton_replay"].hold_first_s == 3.0 and c["mapper"].mirror is True
    assert c["sim_bridge"].head_rate_hz == 0.0 and c["sim_bridge"].video_path == ""


def test_demo_nodes_read_the_demo_session(tmp_path: Path) -> None:
    learner = demo_config("learner", tmp_path)
    assert learner.duration_s == cfg.read_toml(DEMO_SESSION)["learner"]["duration_s"]
    assert learner.data_dir == str(tmp_path / "data")


def test_describe_prints_each_section_as_an_indented_block() -> None:
    from lfd.bus_tools import _config_lines

    config = json.loads(json.dumps(dataclasses.asdict(teach.sequencer_config(teach.TeachOptions()))))
    lines = _config_lines(config)
    at = {line.split("=")[0].strip(): i for i, line in enumerate(lines)}
    assert lines[at["[segmenter]"]] == "  [segmenter]"
    assert lines[at["grasp_distance_m"]] == "    grasp_distance_m        = 0.1"
    assert at["[segmenter]"] < at["grasp_distance_m"] and at["wait_demo_stored"] < at["[machine]"]
    assert "    [machine.timeouts_s]" in lines and '  required_nodes      = ["executor", ' \
        '"perception", "sim_bridge"]' in lines
    assert "  wait_demo_stored    = true" in lines
