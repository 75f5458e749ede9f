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
