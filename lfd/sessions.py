"""Session files: ``deploy/sessions/{session}.toml`` holds what the nodes of ``lfd demo``
(and ``lfd eval``), ``lfd teach`` and ``lfd follow`` run with beyond their defaults, one table
per node by registry name, read through the one config loader."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from services.runtime import NodeConfig
from services.runtime import config as cfg
from services.runtime.registry import node_class

SESSIONS_DIR = Path(__file__).resolve().parents[1] / "deploy" / "sessions"


def session_file(session: str) -> Path:
    """``deploy/sessions/{session}.toml``: what a session's nodes run with beyond their
    defaults, one table per node (by registry name), read by the one config loader."""
    return SESSIONS_DIR / f"{session}.toml"


def check_session(path: Path, nodes: Iterable[str]) -> dict[str, Any]:
    """The session file, checked before anything starts: every table names one of ``nodes``
    and sets only fields of that node's config (else a ConfigError naming them). The values
    are checked when each config is made, with the command's options."""
    doc = cfg.check_tables(path, nodes)
    for name, table in doc.items():
        unknown = cfg.unknown_fields(node_class(name).Config, table)
        if unknown:
            raise cfg.ConfigError(f"{path} [{name}]: unknown fields {unknown} for "
                                  f"{node_class(name).Config.__name__}")
    return doc


def make_config(session: Path | None, name: str, **values: Any) -> NodeConfig:
    """Node ``name``'s config: its table in the ``session`` file, then ``values`` (the
    command's options; a section as a dict). A field the config does not have is a
    ConfigError that names it: a renamed field must not silently fall back to a default."""
    return cfg.load(node_class(name).Config, session, name, values,
                    overrides_from=f"{Path(session).stem if session else 'session'} options")
