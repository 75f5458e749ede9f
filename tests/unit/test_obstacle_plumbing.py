"""`lfd demo --scene obstacle` / `lfd eval --scene obstacle`: which scenes, teacher and
perception objects the run's nodes get (no node is started)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from lfd.demo import SCENES, Demo, DemoOptions, add_run_flags
from services.perception.node import PerceptionConfig
from sim_bridge.scene import SCENES as SIM_SCENES
from sim_bridge.teacher_node import TEACH_SCENES


def _flag(args: list[str], name: str) -> str:
    return args[args.index(name) + 1]


def test_obstacle_run_teaches_over_a_wall_and_looks_for_the_obstacle(tmp_path: Path) -> None:
    demo = Demo(DemoOptions(out=tmp_path, scene="obstacle", teach_video=True))
    assert demo.opt.teach_scene == "obstacle_teach"
    assert _flag(demo.teacher_args(), "--scene") == "obstacle_teach"
    objects = _flag(demo.core_args(tmp_path)["perception"], "--objects")
    assert objects == "block_a:red,block_b:blue,obstacle:green"
    PerceptionConfig(objects=objects.split(","))  # a valid perception setting
    assert "--video-path" in demo.sim_args("obstacle", 3)  # reproduction.mp4 of that scene
    assert "--video-path" in demo.sim_args("obstacle_teach", 3)  # and the teaching's
    assert "--video-path" not in Demo(DemoOptions(out=tmp_path)).sim_args("obstacle", 3)


def test_assembly_run_is_as_before(tmp_path: Path) -> None:
    demo = Demo(DemoOptions(out=tmp_path))
    assert demo.opt.teach_scene == "teach"
    assert _flag(demo.teacher_args(), "--scene") == "teach"
    assert _flag(demo.core_args(tmp_path)["perception"], "--objects") == \
        ",".join(PerceptionConfig().objects)


def test_every_scene_choice_names_scenes_the_nodes_know(tmp_path: Path) -> None:
    for scene, (teach, _) in SCENES.items():
        assert scene in SIM_SCENES and teach in SIM_SCENES and teach in TEACH_SCENES
    with pytest.raises(ValueError, match="scene must be one of"):
        DemoOptions(out=tmp_path, scene="kitchen")
    parser = argparse.ArgumentParser()
    add_run_flags(parser)
    assert parser.parse_args([]).scene == "assembly"
    assert parser.parse_args(["--scene", "obstacle"]).scene == "obstacle"
    with pytest.raises(SystemExit):
        parser.parse_args(["--scene", "kitchen"])
