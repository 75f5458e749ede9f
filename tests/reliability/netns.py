"""Helpers for the multi-host reliability tests: network namespaces as hosts, processes
stopped by pid (their whole tree, even when a supervisor is killed), and a bus monitor.

A "host" is a network namespace with a veth into a bridge that lives in its own namespace,
so the namespaces reach each other only over that bridge; cutting a host's veth cuts it
off completely. Commands run on a host through :meth:`Net.shell`, which also gives the host
private ``/etc`` and ``/var/lib`` (overlays in the mount namespace ``ip netns exec`` creates,
upper layers in the test's tmp dir), so ``/etc/lfd/NODE.password`` and ``/var/lib/lfd`` of
deploy/manifests/three-hosts.toml exist on each host and nowhere on the real machine.

``python -m tests.reliability.netns monitor ...`` is the bus monitor: it writes one JSON line
per joint state (arm speed), task status, executor result, fault and liveliness change.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import secrets
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.runtime.supervisor import ChildProcess, ChildSpec, stop_all

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
LFD = [sys.executable, "-m", "lfd.cli"]  # `lfd`, as the venv's console script runs it


def netns_unavailable() -> str:
    """Why network namespaces cannot be used here ("" when they can)."""
    if os.geteuid() != 0:
        return "network namespace tests need root"
    if shutil.which("ip") is None:
        return "network namespace tests need iproute2 (`ip`)"
    probe = f"lfdprobe{secrets.token_hex(3)}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


def credentials() -> dict[str, str]:
    """deploy/credentials.txt as {user: password}."""
    lines = (DEPLOY / "credentials.txt").read_text().split()
    return dict(line.split(":", 1) for line in lines if ":" in line)


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    res = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and res.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {res.stderr.strip()}")
    return res


@dataclass
class Host:
    """One namespace "host" and its private files."""

    name: str
    address: str  # IPv4 on the bridge, /24
    ns: str  # network namespace name
    root: Path  # this host's private files (overlay upper layers, working dir)

    @property
    def etc_lfd(self) -> Path:
        """What the host sees as /etc/lfd."""
        return self.root / "etc.upper" / "lfd"

    @property
    def var_lib(self) -> Path:
        """What the host sees as /var/lib (only what it wrote)."""
        return self.root / "var.upper"

    @property
    def cwd(self) -> Path:
        return self.root / "cwd"


@dataclass
class Net:
    """Hosts in network namespaces on one bridge. Use as a context manager, or call
    :meth:`delete` in a ``finally``: namespaces are removed even when setup fails."""

    tmp: Path
    hosts: dict[str, Host] = field(default_factory=dict)
    tag: str = field(default_factory=lambda: secrets.token_hex(3))
    _made: list[str] = field(default_factory=list)

    @property
    def bridge_ns(self) -> str:
        return f"lfd{self.tag}-br"

    def __enter__(self) -> Net:
        return self

    def __exit__(self, *exc: object) -> None:
        self.delete()

    def create(self, addresses: dict[str, str]) -> None:
        """One namespace per host plus the bridge's; host interface ``eth0``, bridge ports
        ``p-{host}``."""
        self._add_ns(self.bridge_ns)
        _ip("-n", self.bridge_ns, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.bridge_ns, "link", "set", "br0", "up")
        _ip("-n", self.bridge_ns, "link", "set", "lo", "up")
        for name, addr in addresses.items():
            host = Host(name, addr, f"lfd{self.tag}-{name}", self.tmp / "hosts" / name)
            for sub in ("etc.upper/lfd", "etc.work", "var.upper", "var.work", "cwd"):
                (host.root / sub).mkdir(parents=True, exist_ok=True)
            host.etc_lfd.chmod(0o700)
            self._add_ns(host.ns)
            port = f"p-{name}"[:15]
            _ip("link", "add", "name", "eth0", "netns", host.ns, "type", "veth",
                "peer", "name", port, "netns", self.bridge_ns)
            _ip("-n", self.bridge_ns, "link", "set", port, "master", "br0")
            _ip("-n", self.bridge_ns, "link", "set", port, "up")
            _ip("-n", host.ns, "addr", "add", f"{addr}/24", "dev", "eth0")
            _ip("-n", host.ns, "link", "set", "lo", "up")
            _ip("-n", host.ns, "link", "set", "eth0", "up")
            self.hosts[name] = host

    def _add_ns(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self._made.append(ns)

    def write_passwords(self, host: str, users: list[str]) -> None:
        """/etc/lfd/USER.password on ``host`` (mode 0600), from deploy/credentials.txt."""
        creds = credentials()
        for user in users:
            path = self.hosts[host].etc_lfd / f"{user}.password"
            path.write_text(creds[user] + "\n")
            path.chmod(0o600)

    def shell(self, host: str, argv: list[str], cwd: Path | None = None) -> list[str]:
        """``argv`` run on ``host``: in its namespace, with its /etc and /var/lib overlays,
        from ``cwd`` (default: the host's own working directory). The shell ``exec``s, so
        the pid is that of ``ip`` become the command itself."""
        h = self.hosts[host]
        r = shlex.quote(str(h.root))
        # The mounts hold a per-host lock: two processes starting on one host at once (its
        # `lfd up` and its monitor) mounting over the same work dirs failed with ENOENT
        # ("special device lfd-var does not exist") when they raced.
        script = (
            f"exec 9>{r}/mount.lock && flock 9 && "
            f"mount -t overlay lfd-etc -o lowerdir=/etc,upperdir={r}/etc.upper,"
            f"workdir={r}/etc.work /etc && "
            f"mount -t overlay lfd-var -o lowerdir=/var/lib,upperdir={r}/var.upper,"
            f"workdir={r}/var.work /var/lib && "
            f"flock -u 9 && exec 9>&- && "
            f"cd {shlex.quote(str(cwd or h.cwd))} && exec \"$@\"")
        return ["ip", "netns", "exec", h.ns, "sh", "-c", script, "sh", *argv]

    def run(self, host: str, argv: list[str], timeout: float = 60.0,
            cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
        """Run a short command on ``host`` to its end (killed after ``timeout``)."""
        return subprocess.run(self.shell(host, argv, cwd), capture_output=True, text=True,
                              timeout=timeout)

    def cut(self, host: str) -> None:
        """Set the host's veth down: it is cut off from every other host."""
        _ip("-n", self.hosts[host].ns, "link", "set", "eth0", "down")

    def restore(self, host: str) -> None:
        """Set the host's veth up again (its routes come back with it)."""
        _ip("-n", self.hosts[host].ns, "link", "set", "eth0", "up")

    def delete(self) -> None:
        """Remove every namespace made (their veths and the bridge go with them)."""
        for ns in reversed(self._made):
            _ip("netns", "del", ns, check=False)
        self._made.clear()


# --------------------------------------------------------------------------- processes

def in_dir(cwd: Path, argv: list[str]) -> list[str]:
    """``argv`` run from ``cwd`` (ChildProcess has no working directory of its own)."""
    return ["sh", "-c", 'cd "$0" && exec "$@"', str(cwd), *argv]


def _stat(pid: int) -> tuple[int, int] | None:
    """(parent pid, start time in clock ticks) of a live process."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[1]), int(fields[19])


def descendants(pid: int) -> list[tuple[int, int]]:
    """Every live descendant of ``pid`` as (pid, start time)."""
    children: dict[int, list[tuple[int, int]]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (st := _stat(int(entry))) is not None:
            children.setdefault(st[0], []).append((int(entry), st[1]))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child[0])
    return out


class Processes:
    """Processes a test starts, each stopped by pid at the end with its whole tree: SIGTERM
    (the supervisor stops its nodes), then SIGKILL for anything left, including nodes
    orphaned by a supervisor that had to be killed."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.children: dict[str, ChildProcess] = {}
        self._seen: set[tuple[int, int]] = set()

    def start(self, label: str, command: list[str]) -> ChildProcess:
        child = ChildProcess(ChildSpec(label), command, self.log_dir)
        child.start()
        self.children[label] = child
        return child

    def remember_trees(self) -> None:
        """Note every descendant now alive (called often: restarted nodes get new pids)."""
        for child in self.children.values():
            if child.running():
                assert child.proc is not None
                self._seen.update(descendants(child.proc.pid))

    def stop(self, label: str, grace_s: float = 10.0) -> None:
        child = self.children.pop(label)
        self.remember_trees()
        stop_all([child], grace_s)

    def stop_all(self, grace_s: float = 10.0) -> None:
        self.remember_trees()
        stop_all(list(self.children.values()), grace_s)
        self.children.clear()
        time.sleep(0.2)
        for pid, start in self._seen:
            st = _stat(pid)
            if st is not None and st[1] == start:  # the same process, not a reused pid
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        self._seen.clear()

    def log(self, label: str) -> str:
        path = self.log_dir / f"{label}.log"
        return path.read_text(errors="replace") if path.exists() else ""


# --------------------------------------------------------------------------- events

class EventLog:
    """The monitor's JSON lines, read incrementally (a half-written last line waits)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.events: list[dict] = []
        self._pos = 0
        self._buf = ""

    def poll(self) -> list[dict]:
        """Read what was appended; returns the new events (also kept in ``events``)."""
        try:
            with self.path.open() as f:
                f.seek(self._pos)
                chunk = f.read()
                self._pos = f.tell()
        except FileNotFoundError:
            return []
        *lines, self._buf = (self._buf + chunk).split("\n")
        new = []
        for line in lines:
            with contextlib.suppress(json.JSONDecodeError):
                new.append(json.loads(line))
        self.events += new
        return new

    def of(self, kind: str, since: float = -math.inf) -> list[dict]:
        """Events of one kind (``js``, ``status``, ...) that arrived after ``since``."""
        return [e for e in self.events if e.get("ev") == kind and e["t"] > since]

    def wait(self, pred: Callable[[dict], bool], timeout: float, since: float = -math.inf,
             poll_s: float = 0.02) -> dict | None:
        """The first event after ``since`` satisfying ``pred`` within ``timeout`` s, or None."""
        deadline = time.monotonic() + timeout
        checked = 0
        while True:
            self.poll()
            for ev in self.events[checked:]:
                if ev.get("t", 0.0) > since and pred(ev):
                    return ev
            checked = len(self.events)
            if time.monotonic() > deadline:
                return None
            time.sleep(poll_s)

    def alive(self) -> set[str]:
        """Nodes whose last liveliness event says up."""
        up: dict[str, bool] = {}
        for e in self.of("alive"):
            up[e["node"]] = e["up"]
        return {n for n, u in up.items() if u}


def sim_time_at(joint_states: list[dict], t_event: float) -> tuple[float, float]:
    """The sim time at ``t_event`` (monotonic), from the joint states received before it, and
    the sim's real-time factor. A stamp advanced at that rate by the time since its message
    arrived is a lower bound of the sim time at the event (the message took some time to
    arrive); the largest such bound is the estimate, so a delay measured from it errs long.
    """
    before = [e for e in joint_states if t_event - 2.0 < e["t"] <= t_event]
    if len(before) < 2:
        return math.nan, math.nan
    first = min(before, key=lambda e: e["t"])
    last = max(before, key=lambda e: e["stamp"])
    span = last["t"] - first["t"]
    rtf = (last["stamp"] - first["stamp"]) / span if span > 0.5 else 1.0
    rtf = min(max(rtf, 0.05), 1.05)
    recent = [e for e in before if e["t"] > t_event - 1.0] or before
    return max(e["stamp"] + rtf * (t_event - e["t"]) for e in recent), rtf


def time_to_still(joint_states: list[dict], t_event: float, still: float,
                  hold_for: float = 1.0) -> dict[str, float]:
    """From the robot's own joint states (sim stamps): how long after ``t_event``
    (monotonic) the arm was still, i.e. its speed below ``still`` rad/s from then on for
    ``hold_for`` s of sim time (the event put on the sim clock by :func:`sim_time_at`).
    Returns the event on the sim clock (``t_sim``), the real-time factor, the arm speed
    there, the time to still (``reaction_s``, inf if never), the largest stamp gap in the
    window and whether joint states cover the window (``covered``, 0 or 1).
    """
    t_sim, rtf = sim_time_at(joint_states, t_event)
    if math.isnan(t_sim):
        return {"t_sim": t_sim, "rtf": rtf, "speed_at": math.nan, "reaction_s": math.inf,
                "max_gap_s": math.inf, "covered": 0.0, "n": 0.0}
    window = sorted({e["stamp"]: e for e in joint_states
                     if t_sim - 0.05 <= e["stamp"] <= t_sim + hold_for}.values(),
                    key=lambda e: e["stamp"])
    stamps = [e["stamp"] for e in window]
    gap = max((b - a for a, b in zip(stamps, stamps[1:], strict=False)), default=math.inf)
    speed_at = max((e["speed"] for e in window if abs(e["stamp"] - t_sim) <= 0.05),
                   default=math.nan)
    still_from = math.inf
    for e in reversed(window):
        if e["speed"] >= still:
            break
        still_from = e["stamp"]
    covered = bool(window) and window[-1]["stamp"] >= t_sim + 0.9 * hold_for
    return {"t_sim": t_sim, "rtf": rtf, "speed_at": speed_at,
            "reaction_s": max(0.0, still_from - t_sim), "max_gap_s": gap,
            "covered": float(covered), "n": float(len(window))}


# --------------------------------------------------------------------------- the monitor

def monitor(args: argparse.Namespace) -> int:
    """Subscribe and write JSON lines until SIGTERM."""
    import threading

    import numpy as np
    import zenoh

    from protocol import baxter, codec
    from protocol import messages as m
    from protocol.keys import Keys
    from services.runtime import BusConfig, open_session

    password = Path(args.password_file).read_text().strip() if args.password_file else ""
    bus = BusConfig(mode=args.mode, connect=args.connect, user=args.user, password=password,
                    port=args.port)
    keys = Keys(bus.robot)
    lock = threading.Lock()
    out = open(args.out, "a", buffering=1)  # noqa: SIM115 - line buffered, closed at the end
    names = baxter.arm_joint_names(args.arm)
    index: list[int] = []

    def emit(ev: dict) -> None:
        ev["t"] = time.monotonic()
        with lock:
            out.write(json.dumps(ev) + "\n")

    def decoded(cls: type, fn: Callable[[str, Any], None]) -> Callable[[zenoh.Sample], None]:
        def cb(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                fn(key, codec.decode(sample.payload.to_bytes(), cls, key))
            except codec.DecodeError as err:
                emit({"ev": "bad", "key": key, "error": str(err)})
        return cb

    def on_joints(key: str, msg: m.JointState) -> None:
        if not index:
            index.extend(msg.names.index(n) for n in names)
        v = msg.velocity.numpy()[index]
        q = msg.position.numpy()[index]
        emit({"ev": "js", "stamp": msg.header.stamp_ns * 1e-9, "speed": float(np.abs(v).max()),
              "q": [round(float(x), 5) for x in q]})

    def on_status(key: str, msg: m.TaskStatus) -> None:
        emit({"ev": "status", "state": msg.state, "previous": msg.previous,
              "trigger": msg.trigger, "cause": msg.cause, "repeat": "repeat" in msg.detail})

    def on_result(key: str, msg: m.ExecutorResult) -> None:
        emit({"ev": "result", "goal_id": msg.goal_id, "action": msg.action,
              "success": msg.success, "cause": msg.cause, "detail": msg.detail})

    def on_fault(key: str, msg: m.Fault) -> None:
        emit({"ev": "fault", "node": msg.node, "code": msg.code, "message": msg.message,
              "stamp": msg.header.stamp_ns * 1e-9})

    def on_health(key: str, msg: m.Health) -> None:
        emit({"ev": "health", "node": msg.node, "pid": msg.pid, "uptime_s": msg.uptime_s})

    def on_stored(sample: zenoh.Sample) -> None:
        emit({"ev": "stored", "key": str(sample.key_expr)})

    def on_alive(sample: zenoh.Sample) -> None:
        emit({"ev": "alive", "node": str(sample.key_expr).rsplit("/", 1)[-1],
              "up": sample.kind == zenoh.SampleKind.PUT})

    deadline = time.monotonic() + args.connect_timeout
    while True:  # the router may not listen yet
        try:
            session = open_session(bus, take_anchor=False)
            break
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
    subs = [
        session.declare_subscriber(keys.task_status, decoded(m.TaskStatus, on_status)),
        session.declare_subscriber(keys.executor_result, decoded(m.ExecutorResult, on_result)),
        session.declare_subscriber(keys.pattern("fault"), decoded(m.Fault, on_fault)),
        session.liveliness().declare_subscriber(keys.pattern("alive"), on_alive, history=True),
    ]
    if args.joints:
        subs.append(session.declare_subscriber(keys.joint_states, decoded(m.JointState, on_joints)))
    if args.health:
        subs.append(session.declare_subscriber(keys.pattern("health"),
                                               decoded(m.Health, on_health)))
    if args.stored:  # the learner's announcements of stored demos and models
        subs += [session.declare_subscriber(keys.pattern(k), on_stored) for k in ("demo", "model")]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    emit({"ev": "monitor_up"})
    while not stop.is_set():
        stop.wait(0.2)
    for s in subs:
        with contextlib.suppress(Exception):
            s.undeclare()
    session.close()
    out.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.reliability.netns")
    sub = p.add_subparsers(dest="cmd", required=True)
    mon = sub.add_parser("monitor", help="write bus events as JSON lines")
    mon.add_argument("--out", required=True)
    mon.add_argument("--mode", default="peer")
    mon.add_argument("--connect", action="append", default=[])
    mon.add_argument("--port", type=int, default=7447)
    mon.add_argument("--user", default="")
    mon.add_argument("--password-file", default="")
    mon.add_argument("--arm", default="right")
    mon.add_argument("--joints", action="store_true", help="also joint states (arm speed)")
    mon.add_argument("--health", action="store_true", help="also health messages")
    mon.add_argument("--stored", action="store_true", help="also stored demos and models")
    mon.add_argument("--connect-timeout", type=float, default=60.0, help="retry opening this long")
    args = p.parse_args(argv)
    return monitor(args)


if __name__ == "__main__":
    sys.exit(main())
