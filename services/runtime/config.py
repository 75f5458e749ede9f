"""Config dataclasses: TOML first, then command-line overrides, validated on load.

Every node has one dataclass whose fields carry a comment; ``__post_init__``
validates. ``load`` reads the node's table from a TOML file, then applies
``--field value`` flags generated from the dataclass itself.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

import msgspec

C = TypeVar("C")


class ConfigError(ValueError):
    """A config file or flag that cannot be used; the message names the field."""


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def field_comments(cls: type) -> dict[str, str]:
    """The trailing ``# comment`` of each field in the class source (and its bases):
    the comment a reader sees in the code is the help a user sees on the command line."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        for match in _FIELD_COMMENT.finditer(source):
            out[match.group(1)] = match.group(2).strip()
    return out


_FIELD_COMMENT = re.compile(r"^\s+(\w+)\s*:[^#\n]*#\s*(.+)$", re.MULTILINE)


def add_config_flags(parser: argparse.ArgumentParser, cls: type, *, prefix: str = "") -> None:
    """Add one ``--field`` flag per dataclass field (strings parsed later, typed by the field)."""
    group = parser.add_argument_group(f"{cls.__name__} overrides")
    comments = field_comments(cls)
    for f in dataclasses.fields(cls):
        if f.name.startswith("_"):
            continue
        default = f.default if f.default is not dataclasses.MISSING else "(computed)"
        group.add_argument(
            _flag(prefix + f.name), dest=f"cfg__{prefix}{f.name}", default=None, metavar="V",
            help=f"{comments.get(f.name, '')} [default: {default}]".strip(),
        )


def overrides_from_args(args: argparse.Namespace, *, prefix: str = "") -> dict[str, str]:
    """The ``--field`` flags the user actually gave."""
    out = {}
    for key, value in vars(args).items():
        if key.startswith(f"cfg__{prefix}") and value is not None:
            out[key[len(f"cfg__{prefix}"):]] = value
    return out


def _convert(value: Any, typ: Any, where: str) -> Any:
    if isinstance(value, str) and typing.get_origin(typ) in (list, tuple):
        value = [v.strip() for v in value.split(",") if v.strip()]
    try:
        return msgspec.convert(value, typ, strict=False)
    except msgspec.ValidationError as err:
        raise ConfigError(f"{where}: {err}") from None


def build(cls: type[C], table: dict[str, Any], overrides: dict[str, str] | None = None,
          *, source: str = "config") -> C:
    """Make ``cls`` from a TOML table plus overrides; unknown or ill-typed fields are errors."""
    types = _field_types(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for origin, items in ((source, table), ("command line", overrides or {})):
        for name, raw in items.items():
            if name not in known:
                raise ConfigError(
                    f"{origin}: unknown field {name!r} for {cls.__name__}; "
                    f"known fields: {', '.join(sorted(known))}"
                )
            values[name] = _convert(raw, types[name], f"{origin}: field {name!r}")
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{cls.__name__} from {source}: {err}") from None


def read_toml(path: str | Path | None) -> dict[str, Any]:
    """The whole TOML document, or {} without a path; errors name the file."""
    if not path:
        return {}
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {p} does not exist") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {p} is not valid TOML: {err}") from None


def load(cls: type[C], path: str | Path | None, section: str,
         overrides: dict[str, str] | None = None) -> C:
    """Read table ``[section]`` of a TOML file (if any), then apply overrides."""
    doc = read_toml(path)
    table = doc.get(section, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: [{section}] must be a table")
    return build(cls, table, overrides, source=f"{path or 'defaults'} [{section}]")
