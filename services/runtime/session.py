"""The Zenoh session a node opens: bus settings, endpoints and the embedded default anchor."""

from __future__ import annotations

import json
import logging
import socket
from dataclasses import dataclass, field

import zenoh

from protocol.keys import DEFAULT_ROBOT, Keys

log = logging.getLogger("lfd")


DEFAULT_PORT = 7447  # the embedded default: the first node listens here, the others connect


@dataclass
class BusConfig:
    """How a node joins the Zenoh network."""

    mode: str = "peer"  # peer | client | router
    listen: list[str] = field(default_factory=list)  # endpoints to listen on; empty = embedded default
    connect: list[str] = field(default_factory=list)  # endpoints to connect to (routers, peers)
    multicast: bool = False  # multicast scouting: only for LANs, off by default
    robot: str = DEFAULT_ROBOT  # the robot name in every key: lfd/{robot}/...
    port: int = DEFAULT_PORT  # embedded default port on 127.0.0.1
    user: str = ""  # user/password authentication towards a router with access control
    password: str = ""
    zenoh_config: str = ""  # a Zenoh JSON5 config file, applied before the fields above

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"mode must be peer, client or router, got {self.mode!r}")
        if not 0 < self.port < 65536:
            raise ValueError(f"port {self.port} out of range")
        if self.mode == "client" and not self.connect:
            raise ValueError("client mode needs at least one connect endpoint")
        if bool(self.user) != bool(self.password):
            raise ValueError("user and password go together")
        Keys(self.robot)  # validates the robot name


def zenoh_config(bus: BusConfig, listen: list[str] | None = None,
                 connect: list[str] | None = None) -> zenoh.Config:
    """A zenoh.Config from a BusConfig (explicit endpoints, scouting off unless asked)."""
    conf = zenoh.Config.from_file(bus.zenoh_config) if bus.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", json.dumps(bus.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast))
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if bus.user:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(bus.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(bus.password))
    return conf


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def anchor_is_up(port: int, host: str = "127.0.0.1") -> bool:
    """Whether something listens on the embedded-default port."""
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def open_session(bus: BusConfig, *, take_anchor: bool = True) -> zenoh.Session:
    """Open a session. With no endpoints configured (the embedded default), listen on
    tcp/127.0.0.1:PORT if it is free, otherwise connect to whoever holds it.

    Short-lived tools pass ``take_anchor=False``: they only connect (Zenoh keeps retrying
    until a node comes up), since a tool that held the port and then exited would leave
    the nodes without their meeting point.
    """
    if bus.listen or bus.connect or bus.mode != "peer":
        return zenoh.open(zenoh_config(bus, bus.listen or None, bus.connect))
    anchor = f"tcp/127.0.0.1:{bus.port}"
    if take_anchor:
        try:
            return zenoh.open(zenoh_config(bus, [anchor], []))
        except zenoh.ZError as err:
            if "in use" not in str(err):
                raise
    return zenoh.open(zenoh_config(bus, ["tcp/127.0.0.1:0"], [anchor]))
