"""Config loading: TOML then flags, validation, and errors that name the field."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import pytest

from services.runtime import BusConfig, NodeConfig
from services.runtime import config as cfg


@dataclass
class DemoConfig(NodeConfig):
    alpha: float = 0.3  # smoothing factor
    joints: list[str] = field(default_factory=lambda: ["HandRight"])  # joints to use
    strict: bool = False  # refuse bad lines

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.alpha < 1:
            raise ValueError(f"alpha must be in (0, 1), got {self.alpha}")


def test_toml_then_flags(tmp_path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[demo]\nalpha = 0.5\njoints = ["A", "B"]\n[bus]\nport = 9000\n')
    c = cfg.load(DemoConfig, path, "demo", {"alpha": "0.25", "strict": "true"})
    assert c.alpha == 0.25 and c.joints == ["A", "B"] and c.strict is True
    c = cfg.load(DemoConfig, path, "demo", {"joints": "X,Y"})
    assert c.joints == ["X", "Y"] and c.alpha == 0.5
    assert cfg.load(DemoConfig, None, "demo").alpha == 0.3


def test_flags_generated_with_comments_as_help() -> None:
    parser = argparse.ArgumentParser()
    cfg.add_config_flags(parser, DemoConfig)
    assert "smoothing factor" in parser.format_help()
    args = parser.parse_args(["--alpha", "0.2", "--health-period-s", "2"])
    assert cfg.overrides_from_args(args) == {"alpha": "0.2", "health_period_s": "2"}


@pytest.mark.parametrize("text,overrides,match", [
    ("[demo]\nalpah = 0.5\n", {}, "unknown field 'alpah'"),
    ("[demo]\nalpha = 'x'\n", {}, "field 'alpha'"),
    ("[demo]\nalpha = 1.5\n", {}, "alpha must be in"),
    ("", {"alpha": "abc"}, "command line: field 'alpha'"),
    ("[demo\n", {}, "not valid TOML"),
    ("demo = 3\n", {}, "must be a table"),
])
def test_bad_config_is_named(tmp_path, text, overrides, match) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(cfg.ConfigError, match=match):
        cfg.load(DemoConfig, path, "demo", overrides)


def test_missing_file() -> None:
    with pytest.raises(cfg.ConfigError, match="does not exist"):
        cfg.load(DemoConfig, "/nonexistent.toml", "demo")


def test_bus_config_validation() -> None:
    with pytest.raises(ValueError, match="mode"):
        BusConfig(mode="server")
    with pytest.raises(ValueError, match="client mode"):
        BusConfig(mode="client")
    with pytest.raises(ValueError, match="robot name"):
        BusConfig(robot="a b")
    assert BusConfig().multicast is False


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class CoreConfig:
    """A pure core's settings, held once and nested in the node's config."""

    # The gain of the core; comments above a field are its help too.
    gain: float = 2.0
    limits: dict[str, float] = field(default_factory=dict)  # per-joint limits

    def __post_init__(self) -> None:
        if not self.gain > 0:
            raise ValueError(f"gain must be positive, got {self.gain}")


@dataclass
class NestedConfig(NodeConfig):
    alpha: float = 0.3  # smoothing factor
    core: CoreConfig = field(default_factory=CoreConfig)  # the core's section


def test_section_from_a_sub_table_and_dotted_flags(tmp_path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[thing]\nalpha = 0.5\n[thing.core]\ngain = 3.0\n")
    c = cfg.load(NestedConfig, path, "thing", {"core.limits": '{"s0": 1.5}'})
    assert c.alpha == 0.5 and c.core == CoreConfig(gain=3.0, limits={"s0": 1.5})
    path.write_text("[thing]\ncore.gain = 4.0\n")  # a dotted key is the same sub-table
    assert cfg.load(NestedConfig, path, "thing", {"core.gain": "5"}).core.gain == 5.0
    assert cfg.load(NestedConfig, path, "thing").core.gain == 4.0
    assert cfg.load(NestedConfig, None, "thing").core == CoreConfig()


def test_section_given_as_an_instance_or_a_dict() -> None:
    c = cfg.build(NestedConfig, {"core": CoreConfig(gain=7.0)}, {"core": {"limits": {"a": 1}}})
    assert c.core == CoreConfig(gain=7.0, limits={"a": 1.0})


def test_section_flags_are_dotted_with_help_from_the_comment_above() -> None:
    parser = argparse.ArgumentParser()
    cfg.add_config_flags(parser, NestedConfig)
    helps = {a.option_strings[0]: a.help for a in parser._actions if a.option_strings}
    assert helps["--core.gain"].startswith("The gain of the core; comments above a field")
    assert helps["--core.limits"] == "per-joint limits [default: {}]"
    assert "--core" not in helps and "[core] CoreConfig overrides" in parser.format_help()
    args = parser.parse_args(["--core.gain", "0.5", "--alpha", "0.2"])
    assert cfg.overrides_from_args(args) == {"core.gain": "0.5", "alpha": "0.2"}
    with pytest.raises(SystemExit):  # the field at a flat place is no flag
        parser.parse_args(["--gain", "0.5"])


@pytest.mark.parametrize("table,overrides,match", [
    ({"core": {"gian": 1.0}}, {}, r"f.toml \[thing\]: unknown field 'core.gian' for CoreConfig"),
    ({"gain": 1.0}, {}, "unknown field 'gain' for NestedConfig"),
    ({}, {"core.gian": "1"}, "command line: unknown field 'core.gian' for CoreConfig"),
    ({}, {"cor.gain": "1"}, "command line: unknown field 'cor.gain' for NestedConfig"),
    ({"core": 3}, {}, "'core' is a section of CoreConfig: give it a table"),
    ({"core": {"gain": "x"}}, {}, "field 'core.gain'"),
    ({"core": {"gain": -1.0}}, {}, r"CoreConfig \[core\] from f.toml \[thing\]: gain must be"),
    ({}, {"core.limits": "s0=1"}, "field 'core.limits': expected a JSON object"),
])
def test_bad_section_is_named_by_its_path(table, overrides, match) -> None:
    with pytest.raises(cfg.ConfigError, match=match):
        cfg.build(NestedConfig, table, overrides, source="f.toml [thing]")


def test_unknown_fields_walks_the_sections() -> None:
    table = {"alpha": 0.1, "gain": 1.0, "core": {"gain": 1.0, "gian": 2.0}, "core.x": 1}
    assert cfg.unknown_fields(NestedConfig, table) == ["gain", "core.gian", "core.x"]
    assert cfg.unknown_fields(NestedConfig, {"alpha": 0.1, "core": {"limits": {"a": 1}}}) == []


def test_check_tables_refuses_a_table_of_no_known_node(tmp_path) -> None:
    path = tmp_path / "s.toml"
    path.write_text("[thing]\nalpha = 0.5\n[thnig]\nalpha = 0.5\n")
    with pytest.raises(cfg.ConfigError, match=r"unknown table \[thnig\]"):
        cfg.check_tables(path, ["thing"])
    path.write_text("thing = 3\n")
    with pytest.raises(cfg.ConfigError, match=r"\[thing\] must be a table"):
        cfg.check_tables(path, ["thing"])
    path.write_text("[thing]\nalpha = 0.5\n")
    assert cfg.check_tables(path, ["thing"]) == {"thing": {"alpha": 0.5}}
