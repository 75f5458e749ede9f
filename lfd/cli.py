"""The `lfd` command: run nodes (run, up, router); the bus tools are in bus_tools.py, the
sessions and offline tools in the modules of COMMAND_MODULES."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import time
from pathlib import Path

from lfd import bus_tools
from lfd.bus_flags import add_bus_flags, bus_args, bus_from_args
from services.runtime import config as cfg
from services.runtime import run_node

log = logging.getLogger("lfd")

# Modules that add their own subcommands through `register(subparsers)`.
COMMAND_MODULES = (
    "lfd.smoother_commands",
    "lfd.mapper_commands",
    "lfd.learner_commands",
    "lfd.sim_commands",
    "lfd.teach",
    "lfd.teach_study",
    "lfd.demo",
    "lfd.eval",
    "services.runtime.wiring",
    "lfd.grasp",
    "lfd.follow",
)


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")
    if not verbose:
        # transitions logs every state callback at INFO; the sequencer logs the transitions
        # themselves (with their causes), which is what people read.
        logging.getLogger("transitions").setLevel(logging.WARNING)
        # PyOpenGL (under MuJoCo's EGL renderer) says at INFO that an optional speed-up is
        # not installed: noise on every rendering command.
        logging.getLogger("OpenGL").setLevel(logging.WARNING)


# --------------------------------------------------------------------------- run / up / router

def cmd_run(args: argparse.Namespace) -> int:
    from services.runtime.registry import UnknownNodeError, node_class, node_names

    if args.node == "list":
        print("\n".join(node_names()))
        return 0
    try:
        cls = node_class(args.node)
    except UnknownNodeError as err:
        print(f"lfd run: {err}", file=sys.stderr)
        return 2
    parser = argparse.ArgumentParser(prog=f"lfd run {args.node}",
                                     description=(cls.__doc__ or "").strip())
    add_bus_flags(parser)
    cfg.add_config_flags(parser, cls.Config)
    node_args = parser.parse_args(args.node_args)
    try:
        bus = bus_from_args(node_args)
        node_cfg = cfg.load(cls.Config, node_args.config, args.node,
                            cfg.overrides_from_args(node_args))
    except cfg.ConfigError as err:
        print(f"lfd run {args.node}: {err}", file=sys.stderr)
        return 2
    return run_node(cls(node_cfg, bus).run())


def manifest_specs(path: str, host: str) -> tuple[list, list[str]]:
    """The child specs and common bus flags for one host of a launch manifest."""
    from services.runtime.supervisor import ChildSpec

    doc = cfg.read_toml(path)
    hosts = doc.get("hosts", {})
    if host not in hosts:
        raise cfg.ConfigError(f"{path}: no host {host!r}; hosts: {', '.join(sorted(hosts))}")
    common: list[str] = []
    bus = {**doc.get("bus", {}), **hosts[host].get("bus", {})}
    for key, value in bus.items():
        flag = "--" + key.replace("_", "-")
        for item in value if isinstance(value, list) else [value]:
            common += [flag, str(item)]
    specs = []
    for node in hosts[host].get("nodes", []):
        extra = [str(a) for a in doc.get("nodes", {}).get(node, {}).get("args", [])]
        router = doc.get("router", {})
        if router:  # behind an access-controlled router every node has its identity
            extra += ["--user", node]
            if router.get("password_dir"):
                extra += ["--password-file", str(Path(router["password_dir"]) / f"{node}.password")]
        specs.append(ChildSpec(node, extra))
    return specs, common


def cmd_up(args: argparse.Namespace) -> int:
    from services.runtime.registry import node_names
    from services.runtime.supervisor import ChildSpec, RestartPolicy, Supervisor

    try:
        bus = bus_from_args(args)
        if args.manifest:
            if not args.host:
                raise cfg.ConfigError("--manifest needs --host NAME")
            specs, common = manifest_specs(args.manifest, args.host)
            common += bus_args(args)
        else:
            names = [n for part in (args.nodes or []) for n in part.split(",") if n] or [
                n for n in node_names() if n not in ("replay", "skeleton_replay", "recorder")]
            specs, common = [ChildSpec(n) for n in names], bus_args(args)
        policy = RestartPolicy(max_restarts=args.max_restarts, hang_timeout_s=args.hang_timeout)
    except (cfg.ConfigError, ValueError) as err:
        print(f"lfd up: {err}", file=sys.stderr)
        return 2
    print(f"lfd up: starting {', '.join(s.label for s in specs)}; logs in {args.log_dir}", flush=True)
    sup = Supervisor(specs, common_args=common, bus=bus, policy=policy,
                     log_dir=Path(args.log_dir) if args.log_dir else None,
                     hold_anchor=not (bus.listen or bus.connect or "--connect" in common))
    return sup.run(duration_s=args.duration)


def cmd_router(args: argparse.Namespace) -> int:
    import signal

    import zenoh

    try:
        conf = zenoh.Config.from_file(args.router_config)
    except Exception as err:
        print(f"lfd router: cannot read {args.router_config}: {err}", file=sys.stderr)
        return 2
    conf.insert_json5("mode", '"router"')
    session = zenoh.open(conf)
    print(f"lfd router: running as {session.zid()} (Ctrl-C stops)", flush=True)
    stopping = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.append(1))
    while not stopping:
        time.sleep(0.1)
    session.close()
    return 0


# --------------------------------------------------------------------------- parser

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lfd",
        description="lfd-assembly: teach a (simulated) Baxter assembly skills from human "
                    "demonstration. Nodes talk over Zenoh on lfd/{robot}/... keys.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("run", help="run one node as a long-lived daemon",
                       description="Run one node until SIGINT/SIGTERM. `lfd run NODE --help` "
                                   "lists the node's config fields; `lfd run list` the nodes.")
    p.add_argument("node", help="node name, or `list`")
    p.add_argument("node_args", nargs=argparse.REMAINDER, help="bus flags and config overrides")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("up", help="run a set of nodes here, each its own process, restarted on crash",
                       description="Start nodes as child processes; a crashed node is restarted "
                                   "with back-off. Ctrl-C stops them all.")
    p.add_argument("--nodes", action="append", help="comma-separated node names (default: all built)")
    p.add_argument("--log-dir", default="lfd-logs", help="one log file per node here")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0 = never)")
    p.add_argument("--manifest", help="launch manifest (TOML): which nodes run on which host")
    p.add_argument("--host", help="this host's name in the manifest")
    p.add_argument("--max-restarts", type=int, default=20, help="give up on a node after N quick restarts")
    p.add_argument("--hang-timeout", type=float, default=15.0, metavar="S",
                   help="kill and restart a running node that published no health for S "
                        "seconds (0: never)")
    add_bus_flags(p)
    p.set_defaults(func=cmd_up)

    bus_tools.register(sub)

    p = sub.add_parser("router", help="run a Zenoh router from a JSON5 config",
                       description="Open a Zenoh session in router mode (see deploy/).")
    p.add_argument("--config", dest="router_config", required=True, help="JSON5 router config")
    p.set_defaults(func=cmd_router)

    for module_name in COMMAND_MODULES:  # an import error here names the module: none is skipped
        importlib.import_module(module_name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _setup_logging(args.verbose)
    try:
        return int(args.func(args) or 0)
    except cfg.ConfigError as err:
        print(f"lfd {args.command}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
