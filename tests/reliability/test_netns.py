"""Three hosts in network namespaces, brought up exactly as deploy/README.md says (issue #7 b).

The hosts of deploy/manifests/three-hosts.toml (robot, perception, learning) are network
namespaces on one bridge, the learning host at the router address the manifest names. On the
learning host `lfd router --config deploy/router-acl.json5` runs from the repository root,
and every host runs `lfd up --manifest deploy/manifests/three-hosts.toml --host NAME`, with
its node passwords in its own /etc/lfd (see tests/reliability/netns.py). A monitor on the
robot host and one on the learning host (both as the `operator` user) write what they see.

The robot arm is moved by a real reproduction (`reproduce` from idle: locate, then the
approach move). During the approach the robot host's veth is set down:

* short cut (below the 10 s Zenoh lease): the arm must stop within 200 ms of the cut, from
  the robot's own record: the joint states the simulator stamps (sim clock) during the cut,
  which reach the monitor once the link is back. The task must end in ``fault``.
* long cut (beyond the lease): the rest of the system must see the robot nodes go, the
  task must fault, and after the restore every node must be back (liveliness and
  `lfd nodes` from each host), and a new `reproduce` must move the arm again.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.reliability.netns import (
    LFD,
    REPO,
    EventLog,
    Net,
    Processes,
    netns_unavailable,
    time_to_still,
)

pytestmark = [pytest.mark.needs_root, pytest.mark.slow, pytest.mark.timeout(480)]

MANIFEST = REPO / "deploy" / "manifests" / "three-hosts.toml"
ROUTER_CONFIG = "deploy/router-acl.json5"
DOC = tomllib.loads(MANIFEST.read_text())
ENDPOINT = DOC["router"]["endpoint"]  # tcp/10.77.0.3:7447
ROUTER_HOST = DOC["router"]["host"]
PASSWORD_DIR = Path(DOC["router"]["password_dir"])
NODES = {h: list(t["nodes"]) for h, t in DOC["hosts"].items()}
ALL_NODES = {n for nodes in NODES.values() for n in nodes}
OPERATOR = ["--mode", "client", "--connect", ENDPOINT, "--user", "operator",
            "--password-file", str(PASSWORD_DIR / "operator.password")]

SHORT_CUT_S = 3.0  # below Zenoh's 10 s lease: sessions survive, buffered data arrives later
LONG_CUT_S = 12.0  # beyond the lease: the router drops the robot host's sessions
MOVING = 0.25  # rad/s: the arm counts as moving (the cut is made at this speed or more)
STILL = 0.02  # rad/s: the arm counts as holding still
DEADMAN_S = 0.2  # the arm must hold within this long of the cut


def _addresses() -> dict[str, str]:
    """The router host at the manifest's address, the others beside it on the same /24."""
    router_ip = ENDPOINT.split("/", 1)[1].rsplit(":", 1)[0]
    net = router_ip.rsplit(".", 1)[0]
    spare = (f"{net}.{i}" for i in range(1, 255) if f"{net}.{i}" != router_ip)
    return {h: router_ip if h == ROUTER_HOST else next(spare) for h in NODES}


@dataclass
class Site:
    """The three hosts, their processes and the monitors' event logs."""

    net: Net
    procs: Processes
    robot: EventLog  # the monitor on the robot host (with joint states)
    learning: EventLog  # the monitor on the learning host (with health)
    perception: EventLog  # the monitor on the perception host (with health)
    t0: float

    def say(self, text: str) -> None:
        print(f"[{time.monotonic() - self.t0:6.1f}s] {text}", flush=True)

    def monitor(self, host: str) -> EventLog:
        return {"robot": self.robot, ROUTER_HOST: self.learning,
                "perception": self.perception}[host]

    def poll(self) -> None:
        for log in (self.robot, self.learning, self.perception):
            log.poll()
        self.procs.remember_trees()

    def command(self, verb: str, host: str = ROUTER_HOST) -> float:
        """`lfd pub task/cmd` as the operator on ``host``; returns when it was started."""
        started = time.monotonic()
        self.finish(self.command_start(verb, host))
        return started

    def command_start(self, verb: str, host: str = ROUTER_HOST) -> subprocess.Popen[str]:
        """Start `lfd pub task/cmd` (to watch the bus meanwhile); :meth:`finish` it."""
        return subprocess.Popen(self.net.shell(host, [*LFD, "pub", "task/cmd", "TaskCommand",
                                                      json.dumps({"command": verb}), *OPERATOR]),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    @staticmethod
    def finish(pub: subprocess.Popen[str]) -> None:
        """Wait for an `lfd pub` (killed after 60 s) and check it succeeded."""
        try:
            out, _ = pub.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            pub.kill()
            out, _ = pub.communicate()
        assert pub.returncode == 0, f"lfd pub failed: {out}"

    def nodes_seen_from(self, host: str) -> dict[str, bool]:
        """`lfd nodes --json` run on ``host``, as deploy/README.md shows it."""
        res = self.net.run(host, [*LFD, "nodes", "--json", "--wait", "2", *OPERATOR])
        assert res.returncode == 0, f"lfd nodes on {host} failed: {res.stderr}"
        return {row["node"]: row["alive"] for row in json.loads(res.stdout or "[]")}

    def logs(self) -> str:
        """The tail of every log (for failure messages)."""
        parts = []
        for host in NODES:
            for node in NODES[host]:
                path = self.net.hosts[host].cwd / "lfd-logs" / f"{node}.log"
                if path.exists():
                    tail = path.read_text(errors="replace").splitlines()[-6:]
                    parts.append(f"--- {host}/{node}\n" + "\n".join(tail))
        for label in self.procs.children:
            parts.append(f"--- {label}\n" + "\n".join(self.procs.log(label).splitlines()[-6:]))
        return "\n".join(parts)


@pytest.fixture
def site(tmp_path: Path) -> Iterator[Site]:
    """The router, three `lfd up` hosts and a monitor on each host, all stopped (and the
    namespaces deleted) at the end, also when the test or the setup fails. Each `lfd up`
    runs from its host's own directory (its lfd-logs/ stay apart), given the manifest's
    absolute path."""
    why = netns_unavailable()
    if why:
        print(f"skipped: {why}")
        pytest.skip(why)
    net = Net(tmp_path)
    procs = Processes(tmp_path / "logs")
    t0 = time.monotonic()
    try:
        net.create(_addresses())
        for host, nodes in NODES.items():
            net.write_passwords(host, [*nodes, "operator"])
        # deploy/README.md: on the learning host, the router first (from the repository root).
        procs.start("router", net.shell(ROUTER_HOST, [*LFD, "router", "--config", ROUTER_CONFIG],
                                        cwd=REPO))
        deadline = time.monotonic() + 60
        while "running as" not in procs.log("router"):
            assert procs.children["router"].running(), f"router exited:\n{procs.log('router')}"
            assert time.monotonic() < deadline, f"router did not start:\n{procs.log('router')}"
            time.sleep(0.1)
        for host in (ROUTER_HOST, *(h for h in NODES if h != ROUTER_HOST)):
            procs.start(f"up-{host}", net.shell(host, [*LFD, "up", "--manifest", str(MANIFEST),
                                                       "--host", host]))
        logs = {}
        for host, extra in (("robot", ["--joints"]), (ROUTER_HOST, ["--health"]),
                            ("perception", ["--health"])):
            logs[host] = EventLog(tmp_path / f"monitor-{host}.jsonl")
            procs.start(f"monitor-{host}", net.shell(host, [
                sys.executable, "-m", "tests.reliability.netns", "monitor",
                "--out", str(logs[host].path), *OPERATOR, *extra], cwd=REPO))
        yield Site(net, procs, logs["robot"], logs[ROUTER_HOST], logs["perception"], t0)
    finally:
        procs.stop_all()
        net.delete()
        for host in net.hosts.values():  # the recorder writes ~8 MB/s of camera frames
            for mcap in host.var_lib.rglob("*.mcap"):
                print(f"removed {mcap.name} ({mcap.stat().st_size / 2**20:.0f} MiB) of {host.name}")
                mcap.unlink()


def _wait_all_alive(site: Site, timeout: float, since: float = -math.inf) -> float | None:
    """Wait until both monitors see every node's token (after ``since``); returns when."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        site.poll()
        if site.robot.alive() >= ALL_NODES and site.learning.alive() >= ALL_NODES:
            ups = [e["t"] for log in (site.robot, site.learning) for e in log.of("alive", since)
                   if e["up"]]
            return max(ups) if ups else time.monotonic()
        time.sleep(0.2)
    return None


def _status(log: EventLog, state: str, timeout: float, since: float) -> dict | None:
    """A transition into ``state`` (or a state under it) after ``since``."""
    return log.wait(lambda e: e.get("ev") == "status" and not e["repeat"]
                    and (e["state"] == state or e["state"].startswith(state + "/")),
                    timeout, since)


def _cut_while_moving(site: Site, duration: float) -> tuple[float, float]:
    """Start a reproduction, cut the robot host off during the approach move, wait
    ``duration`` s and restore it; returns (cut, restore) times (monotonic)."""
    sent = time.monotonic()
    pub = site.command_start("reproduce")
    try:
        approach = _status(site.robot, "reproduce/pick/approach", 60, sent)
        assert approach is not None, f"no approach in the reproduction:\n{site.logs()}"
        moving = site.robot.wait(lambda e: e.get("ev") == "js" and e["speed"] >= MOVING, 30,
                                 approach["t"])
        assert moving is not None, "the arm did not move in the approach"
        site.net.cut("robot")
        cut = time.monotonic()
    finally:
        site.finish(pub)
    site.say(f"cut the robot host's link at arm speed {moving['speed']:.2f} rad/s "
             f"(seen {1e3 * (cut - moving['t']):.0f} ms earlier) for {duration:g} s")
    while time.monotonic() < cut + duration:
        site.poll()
        time.sleep(0.1)
    site.net.restore("robot")
    restored = time.monotonic()
    site.say("restored the link")
    return cut, restored


def _longest_silence(log: EventLog, start: float, end: float) -> tuple[str, float, float]:
    """The node off the robot host whose health (every 1 s) was missing longest in
    [start, end] as seen by ``log``: (node, gap, when the gap began after ``start``)."""
    worst = ("-", 0.0, 0.0)
    for node in ALL_NODES - set(NODES["robot"]):
        times = [start] + [e["t"] for e in log.of("health", start)
                           if e["node"] == node and e["t"] <= end] + [end]
        gap, began = max((b - a, a) for a, b in zip(times, times[1:], strict=False))
        if gap > worst[1]:
            worst = (node, gap, began - start)
    return worst


def test_three_hosts_robot_link_cut(site: Site) -> None:
    """deploy/README.md's three-host layout comes up; a cut robot link holds the arm within
    200 ms and faults the task; after a cut beyond the lease every node comes back."""
    t_up = _wait_all_alive(site, 180)
    assert t_up is not None, (f"not all nodes came up (robot monitor sees "
                              f"{sorted(site.robot.alive())}):\n{site.logs()}")
    site.say(f"all {len(ALL_NODES)} nodes alive on three hosts behind the ACL router "
             f"(`lfd up --manifest {MANIFEST.relative_to(REPO)} --host NAME` on each)")

    # --- short cut: the arm holds, the task faults
    cut, restored = _cut_while_moving(site, SHORT_CUT_S)
    fault = _status(site.learning, "fault", 30, cut)
    assert fault is not None, f"the task did not fault after the cut:\n{site.logs()}"
    site.say(f"task fault {fault['t'] - cut:.2f} s after the cut: {fault['cause']}")
    # Joint states from the cut reach the monitor once the link is back.
    assert site.robot.wait(lambda e: e.get("ev") == "js", 20, restored) is not None
    time.sleep(1.0)
    site.poll()
    # Still for half a second from then on: the joint states of the cut come from the bridge's
    # send queue once the link is back, and how much of it survives the cut varies (~0.9 s).
    d = time_to_still(site.robot.of("js"), cut, STILL, hold_for=0.5)
    site.say(f"deadman reaction (robot's sim clock): arm at {d['speed_at']:.2f} rad/s at "
             f"the cut, below {STILL} rad/s after {1e3 * d['reaction_s']:.0f} ms "
             f"({d['n']:.0f} joint states, largest stamp gap {1e3 * d['max_gap_s']:.0f} ms)")
    print(f"DEADMAN_REACTION_MS {1e3 * d['reaction_s']:.0f}")
    assert d["covered"] and d["max_gap_s"] <= 0.05, (
        "the robot's joint states from the cut did not arrive whole: cannot tell when it held")
    assert d["speed_at"] >= MOVING * 0.5, "the arm was not moving at the cut"
    assert d["reaction_s"] <= DEADMAN_S, (
        f"the arm took {d['reaction_s']:.3f} s to hold after the cut (limit {DEADMAN_S} s)")
    sent = site.command("reset")
    idle = _status(site.learning, "idle", 20, sent)
    assert idle is not None, "reset did not return the task to idle"

    # --- long cut: the robot host drops off the bus and comes back
    cut, restored = _cut_while_moving(site, LONG_CUT_S)
    fault = _status(site.learning, "fault", 20, cut)
    assert fault is not None, "the task did not fault after the long cut"
    site.say(f"task fault {fault['t'] - cut:.2f} s after the cut: {fault['cause']}")
    back = _wait_all_alive(site, 60, restored)
    assert back is not None, (f"not every node came back (robot monitor: "
                              f"{sorted(site.robot.alive())}, learning monitor: "
                              f"{sorted(site.learning.alive())}):\n{site.logs()}")
    gone: dict[str, float] = {}
    for e in site.learning.of("alive", cut):
        if not e["up"] and e["t"] <= back:
            gone.setdefault(e["node"], e["t"] - cut)
    site.say("seen gone from the learning host: " + (", ".join(
        f"{n} {s:.1f} s after the cut" for n, s in sorted(gone.items())) or "nothing"))
    assert set(gone) & set(NODES["robot"]), "the learning host never saw the robot host go"
    site.say(f"every node alive again {back - restored:.1f} s after the restore")
    print(f"RECONNECT_S {back - restored:.1f}")
    for host in (ROUTER_HOST, "perception"):
        # Printed, not asserted: the other hosts should not notice, but a Zenoh router stall
        # after it expires the vanished host's sessions makes them (seen 3-10 s).
        node, silence, began = _longest_silence(site.monitor(host), cut, back)
        site.say(f"while the robot host was cut off, {host} heard nothing from {node} (not on "
                 f"the robot host) for {silence:.1f} s from {began:.1f} s after the cut"
                 + ("  <-- the rest of the bus stalled" if silence > 3.5 else ""))
    for host in NODES:
        seen = site.nodes_seen_from(host)
        site.say(f"lfd nodes on {host}: {sum(seen.values())} alive")
        assert {n for n, up in seen.items() if up} >= ALL_NODES, f"from {host}: {seen}"

    # --- and the task takes commands again: reset, then a reproduction moves the arm
    sent = site.command("reset")
    assert _status(site.learning, "idle", 20, sent) is not None, "no reset after the cut"
    sent = site.command("reproduce")
    ok = site.learning.wait(lambda e: e.get("ev") == "result" and e["action"] == "approach"
                            and e["t"] > sent, 60)
    assert ok is not None and ok["success"], f"no approach after the reconnect: {ok}"
    site.say(f"after the reconnect the approach ran again: {ok['detail'].get('move_s')} s move")
    assert not [n for n in site.procs.children if not site.procs.children[n].running()], (
        f"a process exited:\n{site.logs()}")
