"""Soak (issue #7 f): `lfd up` runs the nodes of the default set (sim_bridge on the teaching
table, teacher, smoother, mapper, perception, executor, learner, sequencer) for LFD_SOAK_S
seconds (120 in CI, `make soak` 1200) while the test drives teach -> learn cycles over and
over (the teacher has no loop option: it is given enough demonstrations for the whole run).

Checked: no node dies (same pid, token present); each node's resident memory (from
/proc/PID/status: VmRSS less RssShmem, i.e. without Zenoh's shared-memory pools, which are
bounded and show up in VmRSS as their pages get used) grows less than 10 % between a baseline
taken once warm (the teacher has planned and is publishing, and two teach/learn cycles are
over: the learner's first fits and Zenoh's pools still allocate) and the end (VmRSS growth
is printed too); and no message is lost on the
command and event keys: with the robot quiet at the end, every count a node's health gives
for what it sent equals the count its receivers give (cmd/** executor -> sim_bridge, goals,
results, segments, task commands), and the executor's cmd/** sequence numbers seen by the
test have no gaps."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from protocol import codec
from protocol import messages as m
from services.executor.node import ExecutorConfig
from services.runtime import BusConfig, free_port
from services.runtime.registry import node_names
from tests.reliability.conftest import (
    KEYS,
    Fleet,
    Probe,
    Seen,
    grown_mappings,
    lfd,
    mappings,
    rss_kib,
    wait_for,
)

SOAK_S = float(os.environ.get("LFD_SOAK_S", "120"))
MAX_GROWTH = 0.10
WARM_CYCLES = 2  # teach/learn cycles before the memory baseline (at the latest: half-way)
ARM = ExecutorConfig().arm
NODES = tuple(n for n in node_names() if n not in ("replay", "skeleton_replay", "recorder"))
DEMO_S = 11.0  # one synthetic demonstration plus the pause after it (about 9 + 2 s)
# What each node sends that another must receive: (key, sender, receivers).
LINKS = (
    (KEYS.cmd_joints(ARM), "executor", ("sim_bridge",)),
    (KEYS.cmd_gripper(ARM), "executor", ("sim_bridge",)),
    (KEYS.executor_goal, "sequencer", ("executor",)),
    (KEYS.executor_result, "executor", ("sequencer",)),
    (KEYS.task_segment, "sequencer", ("learner",)),
)


def _manifest(tmp: Path) -> Path:
    demos = math.ceil(SOAK_S / DEMO_S) + 8  # spares: discarded demos, the wind-down
    args = {
        "sim_bridge": ["--scene", "teach"],
        # The robot-inverse test tool: its demonstrations are never refused and take DEMO_S
        # each, so the cycles per minute (and the memory figures) compare across soaks.
        "teacher": ["--model", "robot_inverse", "--demos", str(demos)],
        "learner": ["--data-dir", str(tmp / "data"), "--duration-s", "8"],
        # As `lfd demo` runs it: its defaults (see deploy/sessions/demo.toml).
        "sequencer": ["--machine.demos-to-learn", "3"],
    }
    lines = ["[hosts.local]", f"nodes = {list(NODES)!r}".replace("'", '"'), ""]
    for node, a in args.items():
        lines += [f"[nodes.{node}]", "args = [" + ", ".join(f'"{x}"' for x in a) + "]", ""]
    path = tmp / "soak.toml"
    path.write_text("\n".join(lines))
    return path


class Driver:
    """Keeps the sequencer teaching: teach from idle, reset from fault; counts what happens."""

    def __init__(self, probe: Probe) -> None:
        self.statuses = probe.collect(KEYS.task_status)
        self.pub = probe.publisher(KEYS.task_cmd)
        self.sent = 0
        self.seen = 0
        self.state = ""
        self.learned = 0  # learn -> idle
        self.stored = 0  # demonstrations stored (teach/placed -> ...)
        self.faults: list[str] = []
        self._asked = 0.0

    def command(self, verb: str) -> None:
        msg = m.TaskCommand(command=verb)  # type: ignore[arg-type]
        msg.header = m.Header(stamp_ns=time.time_ns(), source="soak", seq=self.sent + 1)
        self.pub.put(codec.encode(msg))
        self.sent += 1
        self._asked = time.monotonic()

    def poll(self, keep_teaching: bool) -> None:
        for s in self.statuses[self.seen:]:
            st = s.msg
            assert isinstance(st, m.TaskStatus)
            if st.detail.get("repeat") != "1":  # a transition, not the periodic repeat
                if st.previous == "learn" and st.state == "idle":
                    self.learned += 1
                if st.previous == "teach/placed":
                    self.stored += 1
                if st.state == "fault":
                    self.faults.append(f"{st.trigger}: {st.cause}")
            self.state = st.state
        self.seen = len(self.statuses)
        if time.monotonic() - self._asked < 3.0:
            return  # an answer is on its way
        if self.state == "fault":
            self.command("reset")
        elif keep_teaching and self.state in ("idle", "done", ""):
            self.command("teach")
        elif not keep_teaching and self.state in ("teach/waiting", "teach/armed"):
            self.command("learn")  # wind down: stop teaching, the executor stops commanding


def _node_pids(probe: Probe, supervisor: int) -> dict[str, int]:
    out = {}
    for node in NODES:
        s = probe.latest_health(node)
        if s is None:
            continue
        try:
            ppid = int(Path(f"/proc/{s.msg.pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError, AttributeError):
            continue
        if ppid == supervisor:
            out[node] = s.msg.pid  # type: ignore[attr-defined]
    return out


def _private(rss: dict[str, int]) -> int:
    """Resident KiB of the process's own (anonymous and file) pages: VmRSS without the Zenoh
    shared-memory pools, which are bounded (16 MiB each) and fill as their pages get used."""
    return rss.get("VmRSS", 0) - rss.get("RssShmem", 0)


def _seq_gaps(cmds: list[Seen]) -> tuple[int, int]:
    """(messages, missing sequence numbers) of the executor's commands seen by the test."""
    seqs = sorted({s.msg.header.seq for s in cmds if s.msg.header.source == "executor"})
    if not seqs:
        return 0, 0
    return len(seqs), (seqs[-1] - seqs[0] + 1) - len(seqs)


@pytest.mark.slow
@pytest.mark.timeout(SOAK_S + 420)
def test_soak_memory_and_command_delivery(fleet: Fleet, probes: Callable[..., Probe],
                                          tmp_path: Path) -> None:
    port = free_port()
    sup = fleet.start("up", lfd("up", "--manifest", str(_manifest(tmp_path)), "--host", "local",
                                "--port", str(port), "--log-dir", str(tmp_path / "logs"),
                                "--max-restarts", "0"))
    assert sup.proc is not None
    probe = probes(BusConfig(port=port))
    cmds = probe.collect(KEYS.cmd_joints(ARM))
    missing = probe.wait_alive(set(NODES), 150)
    assert not missing, f"not up: {sorted(missing)}\n{fleet.log_tail('up', 30)}"
    pids = _node_pids(probe, sup.proc.pid)
    for node, pid in pids.items():
        fleet.adopt(pid, node)
    assert set(pids) == set(NODES), f"node pids not found under lfd up: {pids}"

    driver = Driver(probe)
    t0 = time.monotonic()
    baseline: dict[str, dict[str, int]] = {}
    t_base = math.nan
    series: dict[str, list[int]] = {n: [] for n in NODES}  # private KiB
    maps0 = {n: mappings(p) for n, p in pids.items()}  # where memory grew, for the figure
    maps_base: dict[str, dict[int, tuple[str, int]]] = {}
    next_sample = t0
    while time.monotonic() - t0 < SOAK_S:
        driver.poll(keep_teaching=True)
        now = time.monotonic()
        teacher = probe.latest_health("teacher")
        warm = (teacher is not None and teacher.msg.msgs_out.get(KEYS.skeleton_raw, 0) > 0  # type: ignore[attr-defined]
                and driver.learned >= WARM_CYCLES) or now - t0 > SOAK_S / 2
        if warm and not baseline:
            baseline, t_base = {n: rss_kib(p) for n, p in pids.items()}, now - t0
            maps_base = {n: mappings(p) for n, p in pids.items()}
        if now >= next_sample:
            for n, p in pids.items():
                series[n].append(_private(rss_kib(p)))
            next_sample += max(SOAK_S / 12, 5.0)
        time.sleep(0.2)
    end_rss = {n: rss_kib(p) for n, p in pids.items()}
    maps_end = {n: mappings(p) for n, p in pids.items()}
    soaked = time.monotonic() - t0

    # Wind down until nothing commands the robot, then compare both ends of every link.
    quiet = wait_for(lambda: (driver.poll(keep_teaching=False), driver.state in ("idle", "learn"))[1],
                     120, step=0.3)
    time.sleep(2.0)
    h1 = probe.fresh_health(set(NODES), time.monotonic())
    time.sleep(1.2)
    h2 = probe.fresh_health(set(NODES), time.monotonic())
    alive = probe.alive()
    dead = fleet.dead()

    problems: list[str] = []
    rows: list[str] = []
    where: list[str] = []  # the mappings that grew, for nodes that grew by more than 5 MiB
    for node in NODES:
        b, e = baseline.get(node, {}), end_rss.get(node, {})
        base, end = _private(b), _private(e)
        growth = (end - base) / base if base else math.inf
        vm = (e.get("VmRSS", 0) - b.get("VmRSS", 0)) / b["VmRSS"] if b.get("VmRSS") else math.inf
        same_pid = node in h2 and h2[node].pid == pids.get(node)
        rows.append(f"{node:11s} {base / 1024:8.1f} {end / 1024:8.1f} {growth * 100:+6.1f} % "
                    f"{e.get('VmRSS', 0) / 1024:7.1f} {vm * 100:+6.1f} % "
                    f"{e.get('RssShmem', 0) / 1024:6.1f}  "
                    f"{'yes' if node in alive and same_pid else 'NO':5s} "
                    + " ".join(f"{v / 1024:.0f}" for v in series[node]))
        if e.get("VmRSS", 0) - (series[node] or [0])[0] > 5 * 1024:
            where.append(f"{node}: since start {grown_mappings(maps0[node], maps_end[node])}; "
                         f"since baseline {grown_mappings(maps_base.get(node, {}), maps_end[node])}")
        if growth >= MAX_GROWTH:
            problems.append(f"{node}: RSS grew {growth * 100:.1f} % (limit {MAX_GROWTH * 100:.0f} %)")
        if node not in alive or not same_pid:
            problems.append(f"{node} died or restarted: {fleet.log_tail('up', 10)}")
    links = []
    for key, sender, receivers in LINKS:
        out = [h.get(sender) for h in (h1, h2)]
        sent = [x.msgs_out.get(key, 0) if x else -1 for x in out]
        for rx in receivers:
            got = [h.get(rx).msgs_in.get(key, 0) if h.get(rx) else -1 for h in (h1, h2)]
            links.append(f"{key.removeprefix(KEYS.prefix)} {sender}->{rx}: sent {sent[1]}, "
                         f"received {got[1]}")
            if sent[0] != sent[1] or sent[1] != got[1]:
                problems.append(f"{key} {sender}->{rx}: sent {sent}, received {got} (two reports)")
    task_in = h2["learner"].msgs_in.get(KEYS.task_cmd, 0) if "learner" in h2 else -1
    task_out = driver.sent + (h2["sequencer"].msgs_out.get(KEYS.task_cmd, 0) if "sequencer" in h2 else 0)
    links.append(f"task/cmd test+sequencer->learner: sent {task_out}, received {task_in}")
    if task_in != task_out:
        problems.append(f"task/cmd: {task_out} sent, learner received {task_in}")
    n_cmds, gaps = _seq_gaps(cmds)
    if gaps:
        problems.append(f"{gaps} executor commands missing from the sequence seen by the test")
    if not quiet:
        problems.append(f"the robot did not go quiet at the end (state {driver.state})")
    if driver.learned < 1 or n_cmds == 0:
        problems.append(f"the soak did little: {driver.learned} learn cycles, {n_cmds} commands")
    figure = "\n".join([
        f"soak {soaked:.0f} s (baseline at {t_base:.0f} s): {driver.learned} teach/learn cycles, "
        f"{driver.stored} demonstrations stored, {driver.sent} task commands, "
        f"{len(driver.faults)} faults {driver.faults[:3]}; end state {driver.state}",
        "node        private MiB: base      end  growth   VmRSS  growth  shmem  alive  private MiB "
        f"every {max(SOAK_S / 12, 5.0):.0f} s",
        *rows,
        "grown mappings: " + ("; ".join(where) or "none"),
        *links,
        f"executor cmd/{ARM}/joints seen by the test: {n_cmds}, sequence gaps {gaps}; "
        f"exited: {dead or 'none'}",
    ])
    print(figure)
    assert not problems, "\n".join(problems) + "\n" + figure
