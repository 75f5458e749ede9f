"""kill -9 of every node during a teach and reproduce run under `lfd up` (issue #7 a).

Teaching: `lfd up --manifest deploy/manifests/single-host.toml --host local` (on a free
port, from a tmp working directory, so the learner's store is ./lfd-data there). While the
synthetic teacher demonstrates, each of the nine nodes is SIGKILLed in turn; the supervisor
must start it again (the figure is the time from the kill to the node's first health report
from its new pid). The executor is killed while the arm follows the teacher: the arm must
come to rest. After each kill the learner's store must still hold every demonstration it
held before, all readable.

Reproduction: the same manifest on the assembly table (a tmp copy: sim_bridge --scene
assembly, no teacher, the sequencer as `lfd demo` runs it), on the same store: `learn` from
the stored demonstrations, `reproduce`; the learner is killed during the
approach (the run must carry on), the executor during the descent (the arm must hold still
and the task fault). The store must end with every demonstration and the model intact.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from services.learner.store import DemoStore
from services.runtime import free_port
from services.runtime.files import TMP_SUFFIX
from tests.reliability.netns import LFD, REPO, EventLog, Processes, in_dir, time_to_still

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

MANIFEST = REPO / "deploy" / "manifests" / "single-host.toml"
DOC = tomllib.loads(MANIFEST.read_text())
NODES = list(DOC["hosts"]["local"]["nodes"])
# Teaching order, from the moment the first demonstration is stored: the learner first (it is
# back before the next demo starts), then the teacher (it starts a fresh set of demos, so
# teaching goes on through the other kills, and leads the arm to rest: the executor is killed
# while the arm moves), the sequencer last (it forgets the task state).
KILL_ORDER = ["learner", "teacher", "executor", "smoother", "mapper", "perception", "recorder",
              "sim_bridge", "sequencer"]
STILL = 0.02  # rad/s: the arm is still
MOVING = 0.1  # rad/s: the arm is moving
HOLD_LIMIT_S = 1.0  # the arm must be still this soon after its executor dies


class Bus:
    """The test's own peer on the run's bus: task commands and queries. A put reaches only
    the peers this session has a link to, so a command waits until the session has heard
    the health of the current process of each node it is meant for."""

    def __init__(self, port: int) -> None:
        from protocol.keys import Keys
        from services.runtime import BusConfig, open_session

        self.keys = Keys()
        self.session = open_session(BusConfig(port=port), take_anchor=False)
        self.heard: dict[str, int] = {}  # node -> pid of its latest health heard here
        self._sub = self.session.declare_subscriber(self.keys.pattern("health"), self._health)
        self._pub = self.session.declare_publisher(self.keys.task_cmd)
        self._closed = False

    def _health(self, sample: zenoh.Sample) -> None:
        from protocol import codec
        from protocol.messages import Health

        with contextlib.suppress(codec.DecodeError):
            msg = codec.decode(sample.payload.to_bytes(), Health, str(sample.key_expr))
            self.heard[msg.node] = msg.pid

    def command(self, verb: str, pids: dict[str, int | None], timeout: float = 30.0) -> float:
        """Put a TaskCommand once every node in ``pids`` was heard with that pid."""
        from protocol import codec
        from protocol.messages import Header, TaskCommand

        deadline = time.monotonic() + timeout
        while any(self.heard.get(n) != p for n, p in pids.items()):
            assert time.monotonic() < deadline, f"never heard {pids} directly: {self.heard}"
            time.sleep(0.1)
        sent = time.monotonic()
        self._pub.put(codec.encode(TaskCommand(command=verb, header=Header(
            stamp_ns=time.time_ns(), source="test_kill"))))  # type: ignore[arg-type]
        return sent

    def served_demos(self) -> int:
        """Demonstrations the learner serves on learner/demos/*."""
        replies = self.session.get(self.keys.pattern("demo"), timeout=5.0)
        return sum(1 for r in replies if r.ok is not None)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            self._sub.undeclare()
            self._pub.undeclare()
        self.session.close()


@dataclass
class Run:
    """One `lfd up`, a monitor on its bus and the test's own session."""

    procs: Processes
    events: EventLog
    port: int
    cwd: Path
    t0: float
    bus: Bus
    restarts: list[tuple[str, str, str, float, float]] = field(default_factory=list)
    back_after_s: float = math.inf  # the last kill: how long until the node was back (token or health)

    def say(self, text: str) -> None:
        print(f"[{time.monotonic() - self.t0:6.1f}s] {text}", flush=True)

    def poll(self) -> None:
        self.events.poll()
        self.procs.remember_trees()

    def pid(self, node: str) -> int | None:
        """The node's pid from its latest health report."""
        self.poll()
        for e in reversed(self.events.of("health")):
            if e["node"] == node:
                return e["pid"]
        return None

    def wait_running(self, nodes: list[str], timeout: float) -> list[str]:
        """Wait for a health report of each node; returns the missing ones."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            missing = [n for n in nodes if self.pid(n) is None]
            if not missing:
                return []
            time.sleep(0.2)
        return [n for n in nodes if self.pid(n) is None]

    def command(self, verb: str, *nodes: str) -> float:
        """A task command for the sequencer (and ``nodes``); returns when it was sent."""
        sent = self.bus.command(verb, {n: self.pid(n) for n in ("sequencer", *nodes)})
        self.say(f"sent {verb}")
        return sent

    def status(self, pred: Callable[[str], bool], timeout: float, since: float) -> dict | None:
        """A task status transition (not a repeat) into a state ``pred`` accepts."""
        return self.events.wait(lambda e: e.get("ev") == "status" and not e["repeat"]
                                and pred(e["state"]), timeout, since)

    def state(self) -> str:
        """The task state last reported (repeats included)."""
        self.poll()
        statuses = self.events.of("status")
        return statuses[-1]["state"] if statuses else ""

    def kill(self, node: str, phase: str, state: str = "", timeout: float = 60.0) -> float:
        """SIGKILL ``node`` (by the pid it reports, checked against /proc) and wait for the
        supervisor to bring it back; returns when it was killed."""
        pid = self.pid(node)
        assert pid is not None, f"no health from {node}"
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        assert b"run" in cmdline and node.encode() in cmdline, f"pid {pid} is not {node}"
        killed = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        back = self.events.wait(lambda e: e.get("ev") == "health" and e["node"] == node
                                and e["pid"] != pid, timeout, killed)
        token = self.events.wait(lambda e: e.get("ev") == "alive" and e["node"] == node
                                 and e["up"], 1.0, killed)
        assert back is not None, (f"{node} was not restarted within {timeout:g} s:\n"
                                  f"{self.log(node)}")
        t_token = token["t"] - killed if token else math.nan
        self.restarts.append((phase, node, state or self.state(), t_token, back["t"] - killed))
        # Back from the first sign of it: its liveliness token (declared once it is set up,
        # when the sequencer may hand it work again) often precedes its first health report
        # by up to the 1 s health period.
        self.back_after_s = min(back["t"], token["t"] if token else math.inf) - killed
        self.say(f"killed {node} (pid {pid}) in {state or '?'}: token back after "
                 f"{t_token:.1f} s, running (pid {back['pid']}) after {back['t'] - killed:.1f} s")
        return killed

    def log(self, node: str) -> str:
        path = self.cwd / "lfd-logs" / f"{node}.log"
        text = path.read_text(errors="replace") if path.exists() else "(no log)"
        return "\n".join(text.splitlines()[-15:])


@dataclass
class StoreView:
    """What the learner's store holds: raw bytes by id, and the files it refuses."""

    demos: dict[str, bytes]
    models: dict[str, bytes]
    problems: list[str]


def read_store(root: Path) -> StoreView:
    """Every demo and model the store serves (raw bytes) and every file it refuses, except
    the temp files of interrupted writes (those are never served, so nothing is lost)."""
    store = DemoStore(root)
    problems = [str(p) for p in store.problems if not p.path.name.endswith(TMP_SUFFIX)]
    demos = {i: (root / "demos" / f"{i}.msgpack").read_bytes() for i in store.list_demos()}
    models = {s: (root / "models" / f"{s}.msgpack").read_bytes() for s in store.list_models()}
    for demo_id in demos:
        store.load_demo(demo_id)  # decodes and validates
    for skill in models:
        store.load_model(skill)
    return StoreView(demos, models, problems)


def check_kept(before: StoreView, after: StoreView, what: str) -> None:
    """Nothing stored before is lost, changed or unreadable after."""
    assert not after.problems, f"{what}: the store has unreadable files: {after.problems}"
    lost = sorted(set(before.demos) - set(after.demos))
    changed = sorted(i for i in before.demos if i in after.demos
                     and after.demos[i] != before.demos[i])
    assert not lost and not changed, f"{what}: demos lost {lost}, changed {changed}"
    # A model may be refitted (rewritten whole); it must still be there (and it decoded).
    assert set(before.models) <= set(after.models), f"{what}: models lost"


def _manifest_for_reproduction(dst: Path) -> Path:
    """single-host.toml on the assembly table, without the teacher, the sequencer as
    `lfd demo` runs it (the head camera loses the carried block behind the arm)."""
    nodes = [n for n in NODES if n != "teacher"]
    args = {**{n: t.get("args", []) for n, t in DOC.get("nodes", {}).items()},
            "sim_bridge": ["--scene", "assembly"],
            "sequencer": ["--watch-object-states", ""]}
    lines = ["[hosts.local]", f"nodes = {json.dumps(nodes)}", ""]
    for node, a in args.items():
        if node in nodes:
            lines += [f"[nodes.{node}]", f"args = {json.dumps(a)}", ""]
    dst.write_text("\n".join(lines))
    tomllib.loads(dst.read_text())  # it must parse
    return dst


@pytest.fixture
def session(tmp_path: Path) -> Iterator[dict]:
    """Working directory, port and a process list; everything started is stopped by pid."""
    procs = Processes(tmp_path / "logs")
    cwd = tmp_path / "work"
    cwd.mkdir()
    buses: list[Bus] = []
    try:
        yield {"procs": procs, "cwd": cwd, "port": free_port(), "tmp": tmp_path, "buses": buses}
    finally:
        for bus in buses:
            bus.close()
        procs.stop_all()
        for mcap in cwd.rglob("*.mcap"):  # the recorder keeps camera frames: ~8 MB/s
            print(f"removed {mcap.name} ({mcap.stat().st_size / 2**20:.0f} MiB)")
            mcap.unlink()


def _start(session: dict, label: str, manifest: Path, t0: float) -> Run:
    procs: Processes = session["procs"]
    cwd: Path = session["cwd"]
    port: int = session["port"]
    events = EventLog(session["tmp"] / f"monitor-{label}.jsonl")
    procs.start(f"up-{label}", in_dir(cwd, [*LFD, "up", "--manifest", str(manifest),
                                            "--host", "local", "--port", str(port)]))
    procs.start(f"monitor-{label}", in_dir(REPO, [
        sys.executable, "-m", "tests.reliability.netns", "monitor", "--out", str(events.path),
        "--port", str(port), "--joints", "--health", "--stored"]))
    bus = Bus(port)
    session["buses"].append(bus)
    return Run(procs, events, port, cwd, t0, bus)


def test_kill_every_node_during_teach_and_reproduce(session: dict) -> None:
    t0 = time.monotonic()
    """Teach (nine kills), then learn and reproduce (two kills) on the same store."""
    store_dir = session["cwd"] / "lfd-data"  # the learner's default, from `lfd up`'s cwd
    _teach_phase(session, store_dir, t0)
    _reproduce_phase(session, store_dir, t0)


def _teach_phase(session: dict, store_dir: Path, t0: float) -> None:
    run = _start(session, "teach", MANIFEST, t0)
    # `teach` as soon as the sequencer runs: the teacher starts demonstrating on its own.
    missing = run.wait_running(["sequencer"], 180)
    assert not missing, f"the sequencer did not come up:\n{run.log('sequencer')}"
    sent = run.command("teach")
    assert run.status(lambda s: s.startswith("teach"), 20, sent), "teach not taken"
    missing = run.wait_running(NODES, 180)
    assert not missing, f"nodes did not come up: {missing}\n{run.log(missing[0])}"
    run.say(f"all {len(NODES)} nodes running under `lfd up --manifest {MANIFEST.name}`")
    first = run.events.wait(lambda e: e.get("ev") == "stored" and "/demos/" in e["key"], 90,
                            sent)
    assert first is not None, f"no demonstration stored:\n{run.log('learner')}"
    run.say(f"first demonstration stored: {first['key'].rsplit('/', 1)[-1]}")
    before = read_store(store_dir)
    for node in KILL_ORDER:
        moving = None
        if node == "executor":
            moving = run.events.wait(lambda e: e.get("ev") == "js" and e["speed"] >= MOVING,
                                     15, time.monotonic() - 0.5)
            run.say("the arm follows the teacher" if moving else
                    "the arm is not moving: killing the executor anyway")
        state = run.state()
        killed = run.kill(node, "teach", state)
        if moving:
            # In teach the sequencer re-arms follow for the restarted executor, so the arm
            # may move again once it is back: the hold is checked until then.
            _check_still(run, killed, "executor killed while following",
                         until_s=run.back_after_s)
        after = read_store(store_dir)
        check_kept(before, after, f"after killing {node}")
        before = after
    n_demos = len(before.demos)
    run.say(f"store after nine kills: {n_demos} demonstrations, all readable")
    time.sleep(1.0)  # waits on purpose: the arm must stay still through it
    run.poll()
    last = [e["speed"] for e in run.events.of("js", time.monotonic() - 1.0)]
    run.say(f"task {run.state() or '?'}; arm speed over the last second at most "
            f"{max(last, default=math.nan):.3f} rad/s")
    assert last and max(last) < STILL, "the robot does not hold still after the kills"
    assert n_demos >= 1
    served = run.bus.served_demos()
    assert served == n_demos, f"the restarted learner serves {served} of {n_demos} demos"
    run.bus.close()
    run.procs.stop("monitor-teach")
    run.procs.stop("up-teach")
    _restart_table(run)


def _reproduce_phase(session: dict, store_dir: Path, t0: float) -> None:
    manifest = _manifest_for_reproduction(session["tmp"] / "single-host-assembly.toml")
    run = _start(session, "reproduce", manifest, t0)
    nodes = [n for n in NODES if n != "teacher"]
    missing = run.wait_running(nodes, 180)
    assert not missing, f"nodes did not come up: {missing}\n{run.log(missing[0])}"
    before = read_store(store_dir)
    sent = run.command("learn", "learner")
    learned = run.status(lambda s: s == "idle", 60, sent)
    assert learned is not None and learned["trigger"] == "learned", (
        f"learning from the store failed: {learned}\n{run.log('learner')}")
    after = read_store(store_dir)
    check_kept(before, after, "after learning")
    assert after.models, "no model stored"
    run.say(f"learned from {len(after.demos)} stored demonstrations; reproducing")
    before = after
    sent = run.command("reproduce")
    approach = run.status(lambda s: s == "reproduce/pick/approach", 60, sent)
    assert approach is not None, f"no approach: {run.log('sequencer')}"
    run.kill("learner", "reproduce", run.state())
    check_kept(before, read_store(store_dir), "after killing the learner")
    descend = run.status(lambda s: not s.startswith("reproduce/pick/approach"), 60,
                         approach["t"])
    assert descend is not None and descend["state"] == "reproduce/pick/descend", (
        f"the run did not carry on past the learner's kill: {descend}")
    run.say("the reproduction carried on through the learner's kill")
    moving = run.events.wait(lambda e: e.get("ev") == "js" and e["speed"] >= MOVING, 20,
                             descend["t"])
    assert moving is not None, "the arm did not move in the descent"
    killed = run.kill("executor", "reproduce", run.state())
    _check_still(run, killed, "executor killed during the descent")
    fault = run.status(lambda s: s == "fault", 20, killed)
    assert fault is not None, "the task did not fault when the executor died"
    run.say(f"task fault: {fault['cause']}")
    check_kept(before, read_store(store_dir), "at the end")
    run.bus.close()
    run.procs.stop("monitor-reproduce")
    run.procs.stop("up-reproduce")
    _restart_table(run)


def _check_still(run: Run, killed: float, what: str, until_s: float = math.inf) -> None:
    """The arm's speed (from the robot's joint states) must settle below STILL within
    HOLD_LIMIT_S and stay there for a second, or until ``until_s`` after the kill (when the
    restarted executor may legitimately move it again), whichever comes first."""
    # The joint states through the window checked below: until one came after its end.
    run.events.wait(lambda e: e.get("ev") == "js", 30, killed + HOLD_LIMIT_S + 1.5)
    run.poll()
    # Up to 0.1 s before the restarted node was seen back: the monitor sees its token a
    # little after the sequencer may have re-armed it.
    hold_for = max(HOLD_LIMIT_S + 0.2, min(HOLD_LIMIT_S + 1.0, until_s - 0.1))
    d = time_to_still(run.events.of("js"), killed, STILL, hold_for=hold_for)
    run.say(f"{what}: arm at {d['speed_at']:.2f} rad/s, still (< {STILL} rad/s) after "
            f"{1e3 * d['reaction_s']:.0f} ms")
    print(f"HOLD_AFTER_EXECUTOR_KILL_MS {1e3 * d['reaction_s']:.0f}")
    assert d["covered"], "no joint states after the kill"
    assert d["reaction_s"] <= HOLD_LIMIT_S, f"{what}: the arm did not hold still"


def _restart_table(run: Run) -> None:
    print("restart after kill -9: phase, node, task state at the kill, token back (s), "
          "running again (s)")
    for phase, node, state, token, running in run.restarts:
        print(f"  {phase:9s} {node:10s} {state:24s} {token:5.1f} {running:5.1f}")
