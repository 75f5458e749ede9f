"""Config dataclasses: TOML first, then command-line overrides, validated on load.

Every node has one dataclass whose fields carry a comment; ``__post_init__``
validates. ``load`` reads the node's table from a TOML file, then applies
``--field value`` flags generated from the dataclass itself.

A field whose type is itself a dataclass is a *section*: the settings of a pure core the
node runs (the sequencer's ``segmenter: SegmenterConfig``), held once, in the core's own
config class. In TOML a section is a sub-table (``[sequencer.segmenter]``, or
``segmenter.grasp_distance_m = 0.1`` inside ``[sequencer]``); on the command line its fields
are dotted flags (``--segmenter.grasp-distance-m 0.1``). Unknown fields are errors at every
level, and the message names the whole path.
"""

from __future__ import annotations

import argparse
import collections.abc
import dataclasses
import inspect
import json
import re
import tomllib
import typing
from collections.abc import Iterable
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


def sections(cls: type) -> dict[str, type]:
    """The fields of config class ``cls`` that are sections (dataclass-typed), by name."""
    types = _field_types(cls)
    return {f.name: types[f.name] for f in dataclasses.fields(cls)
            if isinstance(types[f.name], type) and dataclasses.is_dataclass(types[f.name])}


def field_comments(cls: type) -> dict[str, str]:
    """Each field's comment in the class source (and its bases): the trailing ``# comment``,
    else the ``#`` lines right above the field. The comment a reader sees in the code is the
    help a user sees on the command line."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        names = {f.name for f in dataclasses.fields(klass)}
        above: list[str] = []
        for line in source.splitlines():
            stripped = line.strip()
            if stripped.startswith("#"):
                above.append(stripped.lstrip("#").strip())
                continue
            match = _FIELD_LINE.match(line)
            if match and match.group(1) in names:
                trailing = (match.group(2) or "").strip()
                out[match.group(1)] = trailing or " ".join(above)
            above = []
    return out


_FIELD_LINE = re.compile(r"^\s+(\w+)\s*:[^#\n]*(?:#\s*(.*))?$")


def _default_text(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        return str(f.default)
    if f.default_factory is not dataclasses.MISSING:
        return str(f.default_factory())
    return "(required)"


def add_config_flags(parser: argparse.ArgumentParser, cls: type, *, prefix: str = "") -> None:
    """Add one ``--field`` flag per dataclass field (strings parsed later, typed by the field);
    a section's fields get dotted flags, ``--section.field``."""
    nested = sections(cls)
    title = f"[{prefix.rstrip('.')}] {cls.__name__}" if prefix else cls.__name__
    group = parser.add_argument_group(f"{title} overrides")
    comments = field_comments(cls)
    for f in dataclasses.fields(cls):
        if f.name.startswith("_") or f.name in nested:
            continue
        group.add_argument(
            _flag(prefix + f.name), dest=f"cfg__{prefix}{f.name}", default=None, metavar="V",
            help=f"{comments.get(f.name, '')} [default: {_default_text(f)}]".strip(),
        )
    for name, sub in nested.items():
        add_config_flags(parser, sub, prefix=f"{prefix}{name}.")


def overrides_from_args(args: argparse.Namespace, *, prefix: str = "") -> dict[str, str]:
    """The ``--field`` flags the user actually gave (a section's as ``section.field``)."""
    out = {}
    for key, value in vars(args).items():
        if key.startswith(f"cfg__{prefix}") and value is not None:
            out[key[len(f"cfg__{prefix}"):]] = value
    return out


def _convert(value: Any, typ: Any, where: str) -> Any:
    origin = typing.get_origin(typ)
    if isinstance(value, str) and origin in (list, tuple):
        value = [v.strip() for v in value.split(",") if v.strip()]
    elif isinstance(value, str) and origin in (dict, collections.abc.Mapping):
        try:  # a mapping on the command line is written as JSON
            value = json.loads(value)
        except json.JSONDecodeError as err:
            raise ConfigError(f"{where}: expected a JSON object, got {value!r} ({err})") from None
    try:
        return msgspec.convert(value, typ, strict=False)
    except msgspec.ValidationError as err:
        raise ConfigError(f"{where}: {err}") from None


def _unknown(origin: str, name: str, cls: type, known: Iterable[str]) -> ConfigError:
    return ConfigError(f"{origin}: unknown field {name!r} for {cls.__name__}; "
                       f"known fields: {', '.join(sorted(known))}")


def build(cls: type[C], table: dict[str, Any], overrides: dict[str, Any] | None = None,
          *, source: str = "config", overrides_from: str = "command line") -> C:
    """Make ``cls`` from a TOML table plus overrides; unknown or ill-typed fields are errors.

    A section takes a sub-table (or an instance of its class) from ``table`` and dotted
    names (``segmenter.grasp_distance_m``) or a sub-table from ``overrides``; it is built
    the same way, so its errors name the path (``segmenter.grasp_distnce_m``)."""
    return _build(cls, table, overrides or {}, source, overrides_from, "")


def _build(cls: type[C], table: dict[str, Any], overrides: dict[str, Any], source: str,
           overrides_from: str, path: str) -> C:
    types = _field_types(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    nested = sections(cls)
    values: dict[str, Any] = {}
    parts: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {n: ({}, {}) for n in nested}
    for which, (origin, items) in enumerate(((source, table), (overrides_from, overrides))):
        for name, raw in items.items():
            head, dot, rest = name.partition(".")
            if dot:  # section.field, as a dotted flag gives it
                if head not in nested:
                    raise _unknown(origin, path + name, cls, known)
                parts[head][which][rest] = raw
            elif name not in known:
                raise _unknown(origin, path + name, cls, known)
            elif name in nested:
                if dataclasses.is_dataclass(raw) and not isinstance(raw, type):
                    raw = dataclasses.asdict(raw)
                if not isinstance(raw, dict):
                    raise ConfigError(f"{origin}: {path + name!r} is a section of "
                                      f"{nested[name].__name__}: give it a table, not {raw!r}")
                parts[name][which].update(raw)
            else:
                values[name] = _convert(raw, types[name], f"{origin}: field {path + name!r}")
    for name, (sub_table, sub_overrides) in parts.items():
        if sub_table or sub_overrides:
            values[name] = _build(nested[name], sub_table, sub_overrides, source,
                                  overrides_from, f"{path}{name}.")
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        where = f" [{path.rstrip('.')}]" if path else ""
        raise ConfigError(f"{cls.__name__}{where} from {source}: {err}") from None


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
         overrides: dict[str, Any] | None = None, *,
         overrides_from: str = "command line") -> C:
    """Read table ``[section]`` of a TOML file (if any), then apply overrides."""
    doc = read_toml(path)
    table = doc.get(section, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: [{section}] must be a table")
    return build(cls, table, overrides, source=f"{path or 'defaults'} [{section}]",
                 overrides_from=overrides_from)


def unknown_fields(cls: type, table: dict[str, Any], prefix: str = "") -> list[str]:
    """The keys of ``table`` that are no field of ``cls`` (a section's sub-table checked
    against the section's class), as dotted paths; without building anything, so a table
    that leaves required fields to the command line can be checked too."""
    names = {f.name for f in dataclasses.fields(cls)}
    nested = sections(cls)
    out = []
    for key, value in table.items():
        head, dot, rest = key.partition(".")
        if dot and head in nested:
            out += unknown_fields(nested[head], {rest: value}, f"{prefix}{head}.")
        elif key not in names:
            out.append(prefix + key)
        elif key in nested and isinstance(value, dict):
            out += unknown_fields(nested[key], value, f"{prefix}{key}.")
    return out


def check_tables(path: str | Path, known: Iterable[str]) -> dict[str, Any]:
    """The TOML document at ``path``, whose every top-level entry must be a table named in
    ``known`` (a misspelt node name would otherwise configure nothing, silently)."""
    doc = read_toml(path)
    names = set(known)
    for name, table in doc.items():
        if name not in names:
            raise ConfigError(f"{path}: unknown table [{name}]; known: {', '.join(sorted(names))}")
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [{name}] must be a table")
    return doc
