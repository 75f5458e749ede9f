"""The Zenoh bus flags every `lfd` command that joins the bus takes, and the BusConfig they make."""

from __future__ import annotations

import argparse
from pathlib import Path

from services.runtime import BusConfig
from services.runtime import config as cfg


def add_bus_flags(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("Zenoh bus")
    g.add_argument("--config", help="TOML file: [bus] and per-node tables, overridden by flags")
    g.add_argument("--mode", choices=["peer", "client", "router"], help="Zenoh session mode")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="connect endpoint, e.g. tcp/10.0.0.2:7447 (repeatable)")
    g.add_argument("--robot", help="robot name in keys (default baxter)")
    g.add_argument("--port", type=int, help="embedded default port on 127.0.0.1 (default 7447)")
    g.add_argument("--multicast", action="store_true", default=None,
                   help="enable multicast scouting (LANs only)")
    g.add_argument("--zenoh-config", help="a Zenoh JSON5 config file applied first")
    g.add_argument("--user", help="user name for a router with access control")
    g.add_argument("--password", help="password for a router with access control")
    g.add_argument("--password-file", help="read the password from this file (keeps it off ps)")


def bus_from_args(args: argparse.Namespace) -> BusConfig:
    overrides = {k: getattr(args, k) for k in ("mode", "listen", "connect", "robot", "port",
                                               "multicast", "zenoh_config", "user", "password")
                 if getattr(args, k, None) is not None}
    if getattr(args, "password_file", None):
        try:
            overrides["password"] = Path(args.password_file).read_text().strip()
        except OSError as err:
            raise cfg.ConfigError(f"cannot read password file {args.password_file}: {err}") from None
    doc = cfg.read_toml(getattr(args, "config", None))
    table = dict(doc.get("bus", {}))
    table.update(overrides)
    return cfg.build(BusConfig, table, source=f"{getattr(args, 'config', None) or 'defaults'} [bus]")


def bus_args(args: argparse.Namespace) -> list[str]:
    """The bus flags again, to hand to child processes."""
    out: list[str] = []
    for name in ("config", "mode", "robot", "port", "zenoh_config", "user", "password",
                 "password_file"):
        value = getattr(args, name, None)
        if value is not None:
            out += [f"--{name.replace('_', '-')}", str(value)]
    for name in ("listen", "connect"):
        for value in getattr(args, name, None) or []:
            out += [f"--{name}", value]
    if getattr(args, "multicast", None):
        out.append("--multicast")
    return out
