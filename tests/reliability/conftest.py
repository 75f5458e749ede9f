"""Shared fixtures for the reliability tests: real nodes as `lfd run`, `lfd up` and `lfd router`
subprocesses (always stopped by pid, also when a test fails) and a test-side probe session
(health of every node, liveliness, raw puts) on loopback with multicast scouting off."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol import codec
from protocol.keys import SPECS, Keys, KeySpec
from protocol.messages import Health, Message
from services.runtime import BusConfig, open_session
from services.runtime.supervisor import ChildProcess, ChildSpec, run_command, stop_all

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
KEYS = Keys()


def lfd(*args: str) -> list[str]:
    """The `lfd` command line, run with this interpreter (as the supervisor does)."""
    return [sys.executable, "-m", "lfd.cli", *args]


def wiring_inputs(node: str) -> list[KeySpec]:
    """The key templates ``node`` reads, from deploy/wiring.toml (liveliness and ``**`` left out)."""
    doc = tomllib.loads((DEPLOY / "wiring.toml").read_text())
    by_template = {f"lfd/{{robot}}/{s.template}": s for s in SPECS}
    return [by_template[t] for t, kind in doc[node]["inputs"] if t in by_template and kind != "liveliness"]


def concrete_key(spec: KeySpec, params: dict[str, str]) -> str:
    """``spec`` built with the parameter values its template names."""
    names = re.findall(r"\{(\w+)\}", spec.template)
    return KEYS.build(spec.name, **{n: params[n] for n in names})


def config_copy(src: Path, dst: Path, overrides: dict[str, Any]) -> Path:
    """A copy of a Zenoh JSON5 config with values replaced by path (``"listen/endpoints"``),
    written as JSON (which `lfd router --config` and ``--zenoh-config`` read)."""
    conf = zenoh.Config.from_file(str(src))
    for path, value in overrides.items():
        conf.insert_json5(path, json.dumps(value))
    dst.write_text(str(conf))
    return dst


def router_config(src: Path, dst: Path, endpoints: list[str],
                  overrides: dict[str, Any] | None = None) -> Path:
    """A copy of a deploy/ router config listening on ``endpoints`` instead (plus overrides)."""
    return config_copy(src, dst, {"listen/endpoints": endpoints, **(overrides or {})})


# --------------------------------------------------------------------------- processes

class Fleet:
    """Child processes this test started, by label; ``stop_all`` ends every one of them by pid
    (SIGTERM to its process group, SIGKILL after the grace period), and grandchildren adopted
    with ``adopt`` (nodes an `lfd up` started) are killed by pid if they outlive it."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.children: dict[str, ChildProcess] = {}
        self.adopted: dict[int, str] = {}

    def start(self, label: str, command: list[str]) -> ChildProcess:
        if label in self.children and self.children[label].running():
            raise RuntimeError(f"{label} is already running")
        child = ChildProcess(ChildSpec(label), command, self.log_dir)
        child.start()
        self.children[label] = child
        return child

    def node(self, node: str, *args: str, bus: list[str]) -> ChildProcess:
        """`lfd run NODE` with the bus flags and node arguments."""
        return self.start(node, run_command(ChildSpec(node, list(args)), bus))

    def pid(self, label: str) -> int:
        proc = self.children[label].proc
        assert proc is not None
        return proc.pid

    def kill(self, label: str) -> None:
        """SIGKILL (a crash, not a shutdown) and reap."""
        child = self.children[label]
        if child.running():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.pid(label), signal.SIGKILL)
        if child.proc is not None:
            child.proc.wait(10)

    def dead(self) -> dict[str, int | None]:
        """Children that are no longer running, with their exit codes."""
        return {label: c.proc.returncode if c.proc else None
                for label, c in self.children.items() if not c.running()}

    def adopt(self, pid: int, label: str) -> None:
        self.adopted[pid] = label

    def log_tail(self, label: str, lines: int = 15) -> str:
        path = self.log_dir / f"{label}.log"
        if not path.exists():
            return "(no log)"
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])

    def stop_all(self, grace_s: float = 8.0) -> None:
        stop_all(list(self.children.values()), grace_s)
        for pid, label in self.adopted.items():
            if _is_our_node(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
                print(f"killed leftover {label} (pid {pid})")


def _is_our_node(pid: int) -> bool:
    """Whether ``pid`` still is an `lfd` process (not a recycled pid)."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return b"lfd.cli" in cmdline


def rss_kib(pid: int) -> dict[str, int]:
    """Resident memory of a process (KiB) from /proc/PID/status: VmRSS and its parts RssAnon,
    RssFile and RssShmem (Zenoh's shared-memory pools, its own and its peers' it maps, count
    there); zeros when it is gone."""
    out = dict.fromkeys(("VmRSS", "RssAnon", "RssFile", "RssShmem"), 0)
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            name, _, value = line.partition(":")
            if name in out:
                out[name] = int(value.split()[0])
    except OSError:
        pass
    return out


_MAPPING = re.compile(r"^([0-9a-f]+)-([0-9a-f]+) \S+ \S+ \S+ \S+\s*(.*)$")


def mappings(pid: int) -> dict[int, tuple[str, int]]:
    """Resident KiB per memory mapping of a process (start address -> (what, KiB)), from
    /proc/PID/smaps: shows where memory grew (the heap, a new malloc arena, a library)."""
    out: dict[int, tuple[str, int]] = {}
    try:
        text = Path(f"/proc/{pid}/smaps").read_text()
    except OSError:
        return out
    start, what = 0, ""
    for line in text.splitlines():
        if (hdr := _MAPPING.match(line)) is not None:
            start, end = int(hdr.group(1), 16), int(hdr.group(2), 16)
            what = hdr.group(3) or f"anon {(end - start) / 2**20:.1f} MiB"
        elif line.startswith("Rss:"):
            out[start] = (what, int(line.split()[1]))
    return out


def grown_mappings(before: dict[int, tuple[str, int]], after: dict[int, tuple[str, int]],
                   top: int = 3) -> str:
    """The mappings whose resident size grew most, e.g. "[heap] +12.0 MiB"."""
    deltas = sorted(((kib - before.get(addr, ("", 0))[1], what)
                     for addr, (what, kib) in after.items()), reverse=True)[:top]
    return ", ".join(f"{Path(w).name if w.startswith('/') else w} +{d / 1024:.1f} MiB"
                     for d, w in deltas if d > 0) or "-"


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Fleet]:
    """Start processes with ``fleet.start``/``fleet.node``; all are stopped at the end."""
    f = Fleet(tmp_path / "logs")
    try:
        yield f
    finally:
        f.stop_all()


# --------------------------------------------------------------------------- the probe

@dataclass
class Seen:
    """A decoded message and when it arrived (monotonic)."""

    key: str
    msg: Message
    at: float


@dataclass
class Probe:
    """A test-side Zenoh session: the latest health of every node, liveliness, collectors for
    decoded messages and publishers for raw payloads."""

    session: zenoh.Session
    health: dict[str, Seen] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _entities: list[Any] = field(default_factory=list)

    @classmethod
    def open(cls, conf: BusConfig | zenoh.Config | zenoh.Session, take_anchor: bool = False) -> Probe:
        """A probe on a new session (or on ``conf`` when it is a session already)."""
        if isinstance(conf, zenoh.Session):
            session = conf
        elif isinstance(conf, zenoh.Config):
            session = zenoh.open(conf)
        else:
            session = open_session(conf, take_anchor=take_anchor)
        probe = cls(session)
        probe._entities.append(session.declare_subscriber(KEYS.pattern("health"), probe._on_health))
        return probe

    def _on_health(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = codec.decode(sample.payload.to_bytes(), Health, key)
        except codec.DecodeError:
            return
        name = key.rsplit("/", 1)[-1]
        if msg.node != name or msg.header.source != name:
            return  # not the node's own report (a hostile or test payload)
        with self._lock:
            self.health[name] = Seen(key, msg, time.monotonic())

    def latest_health(self, name: str) -> Seen | None:
        with self._lock:
            return self.health.get(name)

    def collect(self, key_expr: str, into: list[Seen] | None = None) -> list[Seen]:
        """Decoded messages on ``key_expr`` (undecodable ones are skipped), appended as they come."""
        out: list[Seen] = [] if into is None else into

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                msg_type = KEYS.type_of(key)
                if msg_type is not None:
                    out.append(Seen(key, codec.decode(sample.payload.to_bytes(), msg_type, key),
                                    time.monotonic()))
            except (codec.DecodeError, LookupError):
                pass

        self._entities.append(self.session.declare_subscriber(key_expr, on_sample))
        return out

    def publisher(self, key: str) -> zenoh.Publisher:
        """A reliable, blocking publisher (nothing dropped on our side)."""
        pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                             reliability=zenoh.Reliability.RELIABLE)
        self._entities.append(pub)
        return pub

    def put(self, key: str, msg: Message) -> None:
        self.session.put(key, codec.encode(msg))

    def alive(self, timeout: float = 1.0) -> set[str]:
        """Node names with a liveliness token now."""
        replies = self.session.liveliness().get(KEYS.pattern("alive"), timeout=timeout)
        return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None}

    def wait_alive(self, names: set[str], timeout: float) -> set[str]:
        """Wait until every name has a token and a health report; returns the missing ones."""
        deadline = time.monotonic() + timeout
        missing = set(names)
        while time.monotonic() < deadline:
            missing = (names - self.alive()) | {n for n in names if self.latest_health(n) is None}
            if not missing:
                return set()
            time.sleep(0.3)
        return missing

    def fresh_health(self, names: set[str], since: float, timeout: float = 10.0) -> dict[str, Health]:
        """Each node's first health report that arrived after ``since`` (monotonic)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = {n: s for n in names if (s := self.latest_health(n)) is not None and s.at > since}
            if len(got) == len(names):
                break
            time.sleep(0.2)
        return {n: s.msg for n in names if (s := self.latest_health(n)) is not None and s.at > since}

    def close(self) -> None:
        for entity in reversed(self._entities):
            with contextlib.suppress(Exception):
                entity.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()


@pytest.fixture
def probes() -> Iterator[Callable[..., Probe]]:
    """``probes(conf, take_anchor=False)`` opens a Probe; all are closed at the end."""
    opened: list[Probe] = []

    def make(conf: BusConfig | zenoh.Config, take_anchor: bool = False) -> Probe:
        p = Probe.open(conf, take_anchor)
        opened.append(p)
        return p

    try:
        yield make
    finally:
        for p in opened:
            p.close()


def wait_for(pred: Callable[[], bool], timeout: float, step: float = 0.1) -> bool:
    """Poll ``pred`` until it holds or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return pred()


def client_config(endpoint: str, overrides: dict[str, Any] | None = None) -> zenoh.Config:
    """A client session config towards one router endpoint (scouting off), plus overrides."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    for path, value in (overrides or {}).items():
        conf.insert_json5(path, json.dumps(value))
    return conf
