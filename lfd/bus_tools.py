"""The bus tools of `lfd`: who is there (nodes, describe), what flows (echo, stats), one
message in (pub), and recordings (record, replay, info)."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import logging
import math
import sys
import time
from pathlib import Path

from lfd.bus_flags import add_bus_flags, bus_from_args
from protocol import codec
from protocol.keys import Keys
from services.runtime import anchor_is_up, open_session, run_node
from services.runtime import config as cfg

log = logging.getLogger("lfd")

# --------------------------------------------------------------------------- inspect

def _open(args: argparse.Namespace):
    bus = bus_from_args(args)
    return bus, Keys(bus.robot), open_session(bus, take_anchor=False)


def _full_key(keys: Keys, key: str) -> str:
    """Accept keys with or without the lfd/{robot}/ prefix."""
    return key if key.startswith("lfd/") else keys.prefix + key


def cmd_echo(args: argparse.Namespace) -> int:
    import queue

    bus, keys, session = _open(args)
    expr = _full_key(keys, args.key)
    q: queue.Queue[tuple[str, bytes]] = queue.Queue()
    sub = session.declare_subscriber(expr, lambda s: q.put((str(s.key_expr), s.payload.to_bytes())))
    count, deadline = 0, time.monotonic() + args.timeout if args.timeout else None
    try:
        while not args.count or count < args.count:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                break
            try:
                key, payload = q.get(timeout=min(remaining or 0.5, 0.5))
            except queue.Empty:
                continue
            try:
                msg_type = keys.type_of(key)
                if msg_type is None:
                    continue
                msg = codec.decode(payload, msg_type, key)
                body = codec.to_json_obj(msg)
                if args.brief:
                    body = {k: v for k, v in body.items() if not isinstance(v, dict | list)
                            or k == "header"}
                line = json.dumps({"key": key, "type": msg_type.__name__, "msg": body})
            except (codec.DecodeError, LookupError) as err:
                line = json.dumps({"key": key, "error": str(err)})
            print(line, flush=True)
            count += 1
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
    return 0 if (not args.count or count >= args.count) else 1


def _local_time(ns: int) -> str:
    """A wall-clock stamp (ns) as this machine's local date and time, to the second."""
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(ns / 1e9))


def _config_lines(config: dict, indent: str = "  ", path: str = "") -> list[str]:
    """A node's config as ``name = value`` lines (values as JSON), aligned; a section (or any
    non-empty mapping, such as the sequencer's timeouts) follows as an indented
    ``[path.to.section]`` block, after the fields of its level."""
    def is_block(v: object) -> bool:
        return isinstance(v, dict) and bool(v)

    plain = {k: v for k, v in config.items() if not is_block(v)}
    w = max((len(k) for k in plain), default=0)
    lines = [f"{indent}{k:<{w}} = {json.dumps(v)}" for k, v in plain.items()]
    for k, v in config.items():
        if is_block(v):
            lines.append(f"{indent}[{path}{k}]")
            lines += _config_lines(v, indent + "  ", f"{path}{k}.")
    return lines


def cmd_describe(args: argparse.Namespace) -> int:
    bus, keys, session = _open(args)
    expr = keys.info(args.node) if args.node else keys.pattern("info")
    infos, errors = [], []
    try:
        deadline = time.monotonic() + args.wait
        # A node that just came up may not be reachable yet: ask again until one answers.
        while not infos and time.monotonic() < deadline:
            for reply in session.get(expr, timeout=max(0.2, deadline - time.monotonic())):
                if reply.ok is None:
                    errors.append(reply.err.payload.to_string() if reply.err else "error")
                    continue
                key = str(reply.ok.key_expr)
                try:
                    infos.append(codec.decode(reply.ok.payload.to_bytes(), keys.type_of(key), key))
                except (codec.DecodeError, LookupError) as err:
                    errors.append(str(err))
            if not infos and args.node:
                time.sleep(0.1)
    finally:
        session.close()
    infos.sort(key=lambda i: i.node)
    rows = []
    for info in infos:
        row = codec.to_json_obj(info)
        row["config"] = json.loads(row.pop("config_json") or "{}")
        rows.append(row)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        for info, row in zip(infos, rows, strict=True):
            print(f"{info.node} ({info.kind}) on {info.host}, pid {info.pid}, "
                  f"since {_local_time(info.started_ns)}")
            print(f"  inputs:  {', '.join(info.inputs) or '-'}")
            print(f"  outputs: {', '.join(info.outputs) or '-'}")
            print(f"  delivery: {info.delivery or '-'}")
            for line in _config_lines(row["config"]):
                print(line)
    for err in errors:
        print(f"lfd describe: a reply failed: {err}", file=sys.stderr)
    if not infos:
        print(f"lfd describe: no node answered on {expr}", file=sys.stderr)
        return 1
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    import queue

    from lfd.bus_stats import BusStats, format_table

    try:
        stats = BusStats(args.window)
    except ValueError as err:
        print(f"lfd stats: --window: {err}", file=sys.stderr)
        return 2
    if not args.every > 0:
        print(f"lfd stats: --every must be a positive number of seconds, got {args.every}",
              file=sys.stderr)
        return 2
    bus, keys, session = _open(args)
    expr = _full_key(keys, args.key)
    # Zenoh's thread only stamps and queues; decoding happens here, so a slow decode delays
    # a report, not the arrival times it is computed from.
    q: queue.Queue[tuple[float, int, str, bytes]] = queue.Queue()
    sub = session.declare_subscriber(expr, lambda s: q.put(
        (time.monotonic(), time.time_ns(), str(s.key_expr), s.payload.to_bytes())))

    def report(final: bool = False) -> None:
        summaries = stats.summaries(time.monotonic())
        if args.json:
            for key, s in summaries.items():
                print(json.dumps({"key": key, "final": final, **s}), flush=True)
        else:
            print(format_table(summaries, keys) if summaries else "no messages yet",
                  end="\n\n", flush=True)

    start = time.monotonic()
    deadline = start + args.duration if args.duration else math.inf
    next_report = start + args.every
    try:
        while (now := time.monotonic()) < deadline:
            with contextlib.suppress(queue.Empty):
                stats.take(keys, *q.get(timeout=max(0.0, min(next_report, deadline) - now)))
            if next_report <= time.monotonic() < deadline:  # the end has its own report
                report()
                next_report += args.every
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
    while True:  # what arrived before the end still counts
        try:
            stats.take(keys, *q.get_nowait())
        except queue.Empty:
            break
    report(final=True)
    return 0 if stats.streams else 1


PUB_SETTLE_S = 0.5  # s `lfd pub` waits after the first subscriber matches


def cmd_pub(args: argparse.Namespace) -> int:
    try:
        msg_type = codec.message_type(args.type)
    except ValueError as err:
        print(f"lfd pub: {err}", file=sys.stderr)
        return 2
    bus = bus_from_args(args)
    keys = Keys(bus.robot)
    key = _full_key(keys, args.key)
    try:
        expected = keys.type_of(key)
    except LookupError as err:
        print(f"lfd pub: {err}", file=sys.stderr)
        return 2
    if expected is not msg_type:
        print(f"lfd pub: key {key} carries {expected.__name__ if expected else 'no messages'},"
              f" not {args.type}", file=sys.stderr)
        return 2
    try:
        msg = codec.from_json(args.json, msg_type, key)
    except codec.DecodeError as err:
        print(f"lfd pub: {err}", file=sys.stderr)
        return 2
    msg.header.stamp_ns = msg.header.stamp_ns or time.time_ns()
    msg.header.source = msg.header.source or "lfd-pub"
    session = open_session(bus, take_anchor=False)
    try:
        pub = session.declare_publisher(key)
        # Wait briefly for a subscriber so a one-shot put is not lost to route setup.
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline and not pub.matching_status.matching:
            time.sleep(0.02)
        if pub.matching_status.matching:
            # One route is up; in peer mode the links to the other peers come from gossip a
            # moment later, and a one-shot put would reach only the first subscriber.
            time.sleep(min(PUB_SETTLE_S, max(0.0, deadline - time.monotonic())))
        for _ in range(args.repeat):
            pub.put(codec.encode(msg))
        time.sleep(0.1)
        pub.undeclare()
    finally:
        session.close()
    print(f"published {args.type} on {key}")
    return 0


def cmd_nodes(args: argparse.Namespace) -> int:
    bus, keys, session = _open(args)
    health: dict[str, dict] = {}

    def on_health(sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = codec.decode(sample.payload.to_bytes(), keys.type_of(key), key)
            health[msg.node] = codec.to_json_obj(msg)
        except (codec.DecodeError, LookupError):
            pass

    sub = session.declare_subscriber(keys.pattern("health"), on_health)
    time.sleep(args.wait)  # health arrives every second; routes need a moment too
    alive = sorted(str(r.ok.key_expr).rsplit("/", 1)[-1]
                   for r in session.liveliness().get(keys.pattern("alive"), timeout=1.0)
                   if r.ok is not None)
    sub.undeclare()
    session.close()
    rows = []
    for name in sorted(set(alive) | set(health)):
        h = health.get(name, {})
        rows.append({"node": name, "alive": name in alive, "host": h.get("host", ""),
                     "pid": h.get("pid", ""), "uptime_s": round(h.get("uptime_s", 0.0), 1),
                     "in": sum(h.get("msgs_in", {}).values()),
                     "out": sum(h.get("msgs_out", {}).values()),
                     "decode_errors": sum(h.get("decode_errors", {}).values()),
                     "rss_mb": round(h.get("rss_bytes", 0) / 2**20, 1),
                     "last_error": h.get("last_error", "")})
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    if not rows:
        where = "" if bus.listen or bus.connect or anchor_is_up(bus.port) else (
            f" (nothing listens on 127.0.0.1:{bus.port})")
        print(f"no nodes alive{where}")
        return 0
    cols = ["node", "alive", "host", "pid", "uptime_s", "in", "out", "decode_errors", "rss_mb",
            "last_error"]
    widths = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in cols}
    print("  ".join(c.ljust(widths[c]) for c in cols))
    for r in rows:
        print("  ".join(str(r[c]).ljust(widths[c]) for c in cols))
    return 0


# --------------------------------------------------------------------------- record / replay

def _run_node(node_kind: str, table: dict, args: argparse.Namespace) -> int:
    from services.runtime.registry import node_class

    cls = node_class(node_kind)
    try:
        bus = bus_from_args(args)
        node_cfg = cfg.build(cls.Config, table, source=f"lfd {node_kind}")
    except cfg.ConfigError as err:
        print(f"lfd {node_kind}: {err}", file=sys.stderr)
        return 2
    return run_node(cls(node_cfg, bus).run())


def cmd_record(args: argparse.Namespace) -> int:
    table = {"output": args.output, "duration_s": args.duration, "name": f"record-{time.time_ns() % 100000}"}
    if args.keys:
        keys = Keys(args.robot or "baxter")
        table["keys"] = _full_key(keys, args.keys)
    code = _run_node("recorder", table, args)
    print(f"wrote {args.output}")
    return code


def cmd_replay(args: argparse.Namespace) -> int:
    from services.recorder.mcap_io import check_mcap

    if not Path(args.input).is_file():
        print(f"lfd replay: no such file {args.input}", file=sys.stderr)
        return 2
    try:
        check_mcap(args.input)
    except ValueError as err:
        print(f"lfd replay: {err}", file=sys.stderr)
        return 2
    table = {"input": args.input, "speed": args.speed, "fast": args.fast,
             "start_s": args.start, "end_s": args.end,
             "name": f"replay-{time.time_ns() % 100000}"}
    if args.keys:
        keys = Keys(bus_from_args(args).robot)
        table["keys"] = [_full_key(keys, k) for k in args.keys]
    return _run_node("replay", table, args)


def cmd_info(args: argparse.Namespace) -> int:
    from services.recorder.mcap_io import recording_info

    try:
        info = recording_info(args.input)
    except OSError as err:
        print(f"lfd info: {err.strerror or err}: {args.input}", file=sys.stderr)
        return 2
    except ValueError as err:
        print(f"lfd info: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({**dataclasses.asdict(info), "duration_s": info.duration_s,
                          "channels": [{**dataclasses.asdict(c), "rate_hz": c.rate_hz}
                                       for c in info.channels]}, indent=1))
        return 0
    start = _local_time(info.start_ns) if info.start_ns is not None else "-"
    print(f"{info.path}: {info.file_bytes / 1e6:.1f} MB, {info.messages} messages on "
          f"{len(info.channels)} keys, {info.duration_s:.1f} s from {start}"
          + ("" if info.complete else " (cut short: read up to its last complete chunk)"))
    if info.channels:
        short = [Keys().relative(c.key) for c in info.channels]
        w = max(len("key"), *map(len, short))
        print(f"{'key':<{w}} {'type':<18} {'messages':>9} {'Hz':>8} {'MB':>8} {'first s':>8} {'last s':>8}")
        for name, c in zip(short, info.channels, strict=True):
            rate = f"{c.rate_hz:8.1f}" if c.rate_hz is not None else f"{'-':>8}"
            print(f"{name:<{w}} {c.type_name[:18]:<18} {c.count:>9} {rate} {c.nbytes / 1e6:>8.2f} "
                  f"{(c.first_ns - info.start_ns) / 1e9:>8.1f} {(c.last_ns - info.start_ns) / 1e9:>8.1f}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the bus tools to the ``lfd`` command line."""
    p = sub.add_parser("nodes", help="who is alive, with their health",
                       description="List nodes by liveliness token, with their last health report.")
    p.add_argument("--wait", type=float, default=1.5, help="seconds to listen for health")
    p.add_argument("--json", action="store_true", help="print JSON")
    add_bus_flags(p)
    p.set_defaults(func=cmd_nodes)

    p = sub.add_parser("describe", help="what a running node is: host, pid, keys, config",
                       description="Ask running nodes (one by name, or all) what they are: "
                                   "kind, host, pid, start time, the key templates they read "
                                   "and write, and every field of the config they run with.")
    p.add_argument("node", nargs="?", help="node (instance) name; all nodes if left out")
    p.add_argument("--wait", type=float, default=2.0, help="seconds to wait for answers")
    p.add_argument("--json", action="store_true", help="print JSON")
    add_bus_flags(p)
    p.set_defaults(func=cmd_describe)

    p = sub.add_parser("echo", help="print decoded messages on a key, one JSON line each",
                       description="Subscribe to KEY (wildcards allowed, prefix lfd/{robot}/ "
                                   "optional) and print each decoded message on one line.")
    p.add_argument("key", nargs="?", default="**")
    p.add_argument("--count", type=int, default=0, help="stop after N messages")
    p.add_argument("--timeout", type=float, default=0.0, help="stop after S seconds")
    p.add_argument("--brief", action="store_true", help="leave out arrays and nested fields")
    add_bus_flags(p)
    p.set_defaults(func=cmd_echo)

    p = sub.add_parser(
        "stats", help="rate, gaps, size, losses and stamp age per key",
        description="Subscribe to KEY (wildcards allowed, prefix lfd/{robot}/ optional) and "
                    "report per key, every --every seconds over the last --window seconds: "
                    "message rate, gaps between arrivals (median, longest), mean size, "
                    "bandwidth, stamp age (wall clock minus header stamp; blank for sim-clock "
                    "stamps), messages lost by the publishers' sequence numbers (since the "
                    "start) and decode errors. Exit status 1 if nothing arrived.")
    p.add_argument("key", nargs="?", default="**", help="key expression (default: everything)")
    p.add_argument("--window", type=float, default=5.0, help="seconds the rates and gaps cover")
    p.add_argument("--every", type=float, default=1.0, help="seconds between reports")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: never)")
    p.add_argument("--json", action="store_true", help="one JSON line per key and report")
    add_bus_flags(p)
    p.set_defaults(func=cmd_stats)

    p = sub.add_parser("pub", help="publish one message given as JSON",
                       description="Publish one TYPE message on KEY, e.g. "
                                   "lfd pub lfd/baxter/task/cmd TaskCommand '{\"command\": \"teach\"}'")
    p.add_argument("key")
    p.add_argument("type", help="message type name, e.g. TaskCommand")
    p.add_argument("json", help="the message as JSON (header optional)")
    p.add_argument("--wait", type=float, default=1.0, help="seconds to wait for a subscriber")
    p.add_argument("--repeat", type=int, default=1, help=argparse.SUPPRESS)
    add_bus_flags(p)
    p.set_defaults(func=cmd_pub)

    p = sub.add_parser("record", help="record messages to an MCAP file",
                       description="Write every message on the keys to FILE.mcap, one JSON channel "
                                   "per key with its schema (opens in Foxglove).")
    p.add_argument("-o", "--output", required=True, help="the MCAP file")
    p.add_argument("--keys", help="key expression (default: lfd/{robot}/**)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds")
    add_bus_flags(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="republish an MCAP recording",
                       description="Play FILE.mcap back onto the bus with its original timing.")
    p.add_argument("input", help="the MCAP file")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    g.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--keys", action="append", metavar="EXPR",
                   help="only keys matching this key expression, e.g. 'sensors/skeleton/**' "
                        "(repeatable; prefix lfd/{robot}/ optional)")
    p.add_argument("--start", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the recording")
    p.add_argument("--end", type=float, default=0.0, metavar="S",
                   help="stop at S seconds into the recording (0: to the end)")
    add_bus_flags(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("info", help="what an MCAP recording holds, per key",
                       description="Read FILE.mcap once and print its duration and, per key, "
                                   "the message type, count, rate, size and first and last "
                                   "time (seconds from the start). A file cut short is read "
                                   "up to its last complete chunk and says so.")
    p.add_argument("input", help="the MCAP file")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_info)
