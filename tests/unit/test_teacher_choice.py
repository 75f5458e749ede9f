"""Which teacher teaches: the teacher node's ``model`` and its factory, the flags of ``lfd
teach`` and ``lfd demo`` that choose it, and that the node module itself depends on neither
the mapper nor the executor (the human teacher must not)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from lfd import teach
from lfd.cli import build_parser
from lfd.demo import TEACH_VIDEO, Demo, DemoOptions
from services.runtime import config as cfg
from sim_bridge.teacher_node import (
    HUMAN_PACKAGE,
    TEACHER_MODELS,
    TeacherNodeConfig,
    make_teacher,
)
from tests.helpers import REPO
from tests.unit.test_sessions import run_config


def parse(argv: list[str]) -> argparse.Namespace:
    return build_parser().parse_args(argv)


# --------------------------------------------------------------------------- the node's model


def test_the_default_model_is_the_human_teacher() -> None:
    from sim_bridge.human import HumanTeacher

    c = TeacherNodeConfig(demos=1, seed=4)
    assert c.model == "human" and isinstance(make_teacher(c), HumanTeacher)


def test_the_robot_inverse_model_builds_the_test_tool() -> None:
    from sim_bridge.robot_inverse_teacher import Teacher

    c = TeacherNodeConfig(model="robot_inverse", demos=1, seed=4, feedback=False, w1=-1.2)
    teacher = make_teacher(c)
    assert isinstance(teacher, Teacher)
    assert teacher.demos == 1 and teacher.config.seed == 4
    assert teacher.config.closed_loop is False  # feedback off: it ignores the robot's hand
    assert teacher.config.mapper.wrist == (0.0, -1.2, 0.0)


def test_the_robot_inverse_teacher_inverts_the_mappers_default_w1_unless_told() -> None:
    from services.mapper.skeleton_map import DEFAULT_W1

    teacher = make_teacher(TeacherNodeConfig(model="robot_inverse", demos=0))
    assert teacher.config.mapper.wrist == (0.0, DEFAULT_W1, 0.0)  # type: ignore[attr-defined]
    assert teacher.config.closed_loop is True  # type: ignore[attr-defined]


def test_an_unknown_model_is_an_error_naming_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match="model must be one of human, robot_inverse, got 'robot'"):
        TeacherNodeConfig(model="robot")
    assert TEACHER_MODELS == ("human", "robot_inverse")


def test_the_robots_blocks_and_w1_belong_to_the_robot_inverse_teacher_only() -> None:
    with pytest.raises(ValueError, match="w1: settings of the robot_inverse teacher only"):
        TeacherNodeConfig(model="human", w1=-1.2)
    with pytest.raises(ValueError, match="block_a, block_b: settings of the robot_inverse"):
        TeacherNodeConfig(model="human", block_a=[0.6, -0.2, -0.17], block_b=[0.6, -0.4, -0.17])
    TeacherNodeConfig(model="robot_inverse", block_a=[0.65, -0.25, -0.1675])  # its own


def test_bad_robot_inverse_settings_fail_when_the_config_is_made() -> None:
    with pytest.raises(ValueError, match="lead_in_s must cover lead_in_hold_s"):
        TeacherNodeConfig(model="robot_inverse", lead_in_s=1.0)  # TeacherConfig's own check: the lead-in is 3.5 s


def test_the_human_model_without_its_package_says_which_package_is_missing(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, HUMAN_PACKAGE, None)  # as if it were not installed
    c = TeacherNodeConfig(model="human", demos=1)  # the config itself needs no package
    with pytest.raises(RuntimeError, match=r"needs the package sim_bridge\.human"):
        make_teacher(c)


def test_the_human_model_builds_the_human_teacher() -> None:
    from sim_bridge.human import HumanTeacher

    c = TeacherNodeConfig(model="human", demos=2, seed=3, arm="left", feedback=False,
                          pause_s=1.5, camera_position=[0.1, 0.0, 1.0])
    teacher = make_teacher(c)
    assert isinstance(teacher, HumanTeacher) and teacher.demos == 2
    h = teacher.config
    assert (h.seed, h.arm, h.feedback, h.pause_s, h.lead_in_s) == (3, "left", False, 1.5,
                                                                   c.lead_in_s)
    assert h.scene.camera_position == (0.1, 0.0, 1.0)
    frame = teacher.step()  # it plays as the node drives it
    assert frame.positions.shape == (25, 3) and teacher.next_time > 0


ROBOT_SIDE = ("services.mapper", "services.executor", "sim_bridge.robot_inverse_teacher")


def loaded_after(statement: str) -> list[str]:
    """The robot-side modules a fresh interpreter has loaded after ``statement``."""
    code = (f"import json, sys; {statement}; "
            f"print(json.dumps(sorted(m for m in sys.modules if m.startswith({ROBOT_SIDE!r}))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=60, check=True).stdout.strip()
    return json.loads(out)


def test_the_teacher_node_module_imports_neither_the_mapper_nor_the_executor() -> None:
    """The human teacher runs in this node: its skeleton must not come from the robot, so
    the node loads the mapper (and the robot-inverse teacher's IK) only when that teacher is
    built."""
    node = "from sim_bridge.teacher_node import TeacherNodeConfig, make_teacher"
    assert loaded_after(f"{node}; TeacherNodeConfig(model='human')") == []
    # ... and the same check sees them once the robot-inverse teacher is configured.
    robot = loaded_after(f"{node}; TeacherNodeConfig(model='robot_inverse')")
    assert "services.mapper.skeleton_map" in robot and "services.executor.ik" in robot


def test_the_node_builds_the_human_teacher_without_the_mapper_or_the_executor() -> None:
    node = "from sim_bridge.teacher_node import TeacherNodeConfig, make_teacher"
    assert loaded_after(f"{node}; make_teacher(TeacherNodeConfig(model='human', demos=1))") == []


def test_lfd_run_teacher_takes_the_model_and_feedback_flags() -> None:
    c = run_config("teacher", ["--model", "human", "--feedback", "false"])
    assert c.model == "human" and c.feedback is False
    assert run_config("teacher", ["--model", "robot_inverse", "--w1", "-1.2"]).w1 == -1.2
    with pytest.raises(cfg.ConfigError, match="model must be one of human, robot_inverse"):
        run_config("teacher", ["--model", "person"])
    with pytest.raises(cfg.ConfigError, match="unknown field 'closed_loop'"):
        cfg.build(TeacherNodeConfig, {"closed_loop": False})  # folded into feedback


# --------------------------------------------------------------------------- lfd teach


def test_lfd_teach_defaults_to_the_human_teacher_with_feedback() -> None:
    opt = teach.teach_options(parse(["teach"]))
    c = teach.node_configs(opt)
    assert c["teacher"].model == "human" and c["teacher"].feedback is True
    assert c["sim_bridge"].video_path == ""  # no film unless asked


def test_lfd_teach_flags_reach_the_node_configs(tmp_path: Path) -> None:
    film = tmp_path / "teach.mp4"
    opt = teach.teach_options(parse(["teach", "--teacher", "human", "--no-feedback",
                                     "--video", str(film), "--demos", "2"]))
    c = teach.node_configs(opt)
    assert c["teacher"].model == "human" and c["teacher"].feedback is False
    assert c["teacher"].demos == 2
    assert c["sim_bridge"].video_path == str(film) and c["sim_bridge"].scene == "teach"


def test_lfd_teach_refuses_a_video_that_is_not_an_mp4(capsys: pytest.CaptureFixture[str]) -> None:
    args = parse(["teach", "--video", "teach.avi"])
    with pytest.raises(ValueError, match=r"--video takes an \.mp4 file, got 'teach\.avi'"):
        teach.teach_options(args)
    assert teach.cmd_teach(args) == 2
    assert "--video takes an .mp4 file" in capsys.readouterr().err


def test_lfd_teach_has_no_open_loop_flag_any_more() -> None:
    with pytest.raises(SystemExit):
        parse(["teach", "--open-loop"])


def test_lfd_teach_refuses_an_unknown_teacher() -> None:
    with pytest.raises(SystemExit):
        parse(["teach", "--teacher", "robot_inverse"])  # the flag's spelling is robot-inverse


# --------------------------------------------------------------------------- lfd demo


def test_lfd_demo_passes_the_teacher_to_the_teacher_node(tmp_path: Path) -> None:
    for flag, model in (([], "human"), (["--teacher", "robot-inverse"], "robot_inverse")):
        args = parse(["demo", "--out", str(tmp_path), *flag])
        d = Demo(DemoOptions(out=tmp_path, teacher=args.teacher.replace("-", "_")))
        c = run_config("teacher", [*d.common(), *d.teacher_args()])
        assert c.model == model
        assert c.demos == d.opt.demos + 2 and c.seed == d.opt.seed
        # The person shows the skill's range by default; the robot-inverse teacher plans the
        # robot's own A and B, so it keeps its one layout.
        assert c.layouts == ("varied" if model == "human" else "fixed")
    fixed = Demo(DemoOptions(out=tmp_path, teach_layouts=parse(
        ["demo", "--teach-layouts", "fixed"]).teach_layouts))
    assert run_config("teacher", [*fixed.common(), *fixed.teacher_args()]).layouts == "fixed"
    with pytest.raises(ValueError, match="teach_layouts must be one of"):
        DemoOptions(out=tmp_path, teach_layouts="random")


def test_lfd_demo_films_the_teaching_only_when_asked(tmp_path: Path) -> None:
    assert parse(["demo"]).teach_video is False
    plain = Demo(DemoOptions(out=tmp_path))
    assert "--video-path" not in plain.sim_args("teach", 1)
    assert plain.sim_args("assembly", 1)[-2:] == ["--video-path",
                                                  str(tmp_path / "reproduction.mp4")]
    filmed = Demo(DemoOptions(out=tmp_path, teach_video=parse(["demo", "--teach-video"]).teach_video))
    c = run_config("sim_bridge", [*filmed.common(), *filmed.sim_args("teach", 1)])
    assert c.video_path == str(tmp_path / TEACH_VIDEO) and c.scene == "teach"
