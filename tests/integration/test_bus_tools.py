"""`lfd echo`, `lfd stats` and `lfd describe` against a node on real Zenoh (loopback, a
private port)."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys

from protocol.messages import Header, NodeInfo, TaskCommand
from services.runtime import Node, NodeConfig
from tests.helpers import running, until


class Commander(Node):
    kind = "commander"
    outputs = ("task_cmd",)

    async def setup(self) -> None:
        # task/cmd is a command key: Zenoh blocks rather than drops, so every loss the
        # test sees is one it made.
        self.cmd = self.publisher(self.keys.task_cmd)


def _lfd(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "lfd.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


async def _finish(proc: subprocess.Popen[str], timeout: float = 20) -> tuple[int, str, str]:
    try:
        out, err = await asyncio.to_thread(proc.communicate, timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, out, err


async def test_lfd_echo_prints_each_message(bus) -> None:
    node = Commander(bus=bus)
    async with running(node):
        proc = _lfd("echo", "task/cmd", "--count", "2", "--timeout", "20", "--port", str(bus.port))
        try:
            assert await until(lambda: node.cmd.matched, 15), "lfd echo never subscribed"
            node.cmd.put(TaskCommand(command="teach", skill="assembly"))
            node.cmd.put(TaskCommand(command="learn", skill="assembly"))
        finally:
            rc, out, err = await _finish(proc)
    assert rc == 0, err
    lines = [json.loads(line) for line in out.splitlines()]
    assert [ln["msg"]["command"] for ln in lines] == ["teach", "learn"]
    assert all(ln["key"] == node.keys.task_cmd and ln["type"] == "TaskCommand" for ln in lines)


async def test_lfd_stats_reports_rate_and_counts_lost_messages(bus) -> None:
    node = Commander(bus=bus)
    async with running(node):
        proc = _lfd("stats", "task/cmd", "--json", "--duration", "6", "--window", "10",
                    "--port", str(bus.port))
        try:
            assert await until(lambda: node.cmd.matched, 15), "lfd stats never subscribed"
            seq = 0
            for i in range(60):  # 40 Hz for 1.5 s; three sequence numbers skipped midway
                seq += 4 if i == 30 else 1
                node.cmd.put(TaskCommand(header=Header(stamp_ns=node.now_ns(), seq=seq,
                                                       source="commander"), command="teach"),
                             restamp=False)
                await asyncio.sleep(0.025)
        finally:
            rc, out, err = await _finish(proc)
    assert rc == 0, err
    final = [r for r in map(json.loads, out.splitlines()) if r["final"]]
    assert [r["key"] for r in final] == [node.keys.task_cmd], out
    s = final[0]
    print(f"lfd stats: {s['rate_hz']:.1f} Hz, gap p50 {s['gap_p50_ms']:.1f} ms, "
          f"age p50 {s['age_p50_ms']:.2f} ms, lost {s['lost']}")
    assert s["type"] == "TaskCommand" and s["total"] == 60
    assert s["lost"] == 3 and s["out_of_order"] == 0 and s["decode_errors"] == 0
    # speed-independent: paced by asyncio.sleep, never faster (a slow machine only slows it);
    # no slower than its longest gap allows (the rate is over the arrivals' span)
    assert 1000 / s["gap_max_ms"] <= s["rate_hz"] < 45
    # speed-independent: one machine, one clock: nothing arrives before it was stamped
    assert 0 <= s["age_p50_ms"] <= s["age_max_ms"]


def test_lfd_stats_with_nothing_to_hear_exits_1(port) -> None:
    out = subprocess.run([sys.executable, "-m", "lfd.cli", "stats", "--duration", "0.5",
                          "--port", str(port)], capture_output=True, text=True, timeout=30)
    assert out.returncode == 1 and "no messages yet" in out.stdout


def test_lfd_stats_refuses_a_bad_window(port) -> None:
    out = subprocess.run([sys.executable, "-m", "lfd.cli", "stats", "--window", "0",
                          "--port", str(port)], capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "--window" in out.stderr


async def test_lfd_describe_tells_kind_process_keys_and_config(bus) -> None:
    node = Commander(NodeConfig(name="cmdr", health_period_s=0.5), bus=bus)
    async with running(node):
        # Any node can ask another what it is ...
        replies = await node.query(node.keys.info("cmdr"))
        proc = _lfd("describe", "cmdr", "--json", "--port", str(bus.port))
        rc, out, err = await _finish(proc)
    assert [type(m) for _, m in replies] == [NodeInfo]
    assert rc == 0, err
    # ... and so can a person, with the config the node really runs with.
    (info,) = json.loads(out)
    assert (info["node"], info["kind"], info["pid"]) == ("cmdr", "commander", os.getpid())
    assert info["outputs"] == ["task_cmd"] and info["inputs"] == []
    assert info["config"] == {"name": "cmdr", "health_period_s": 0.5}


def test_lfd_describe_with_nobody_there_exits_1(port) -> None:
    out = subprocess.run([sys.executable, "-m", "lfd.cli", "describe", "ghost", "--wait",
                          "0.5", "--port", str(port)], capture_output=True, text=True, timeout=30)
    assert out.returncode == 1 and "no node answered on lfd/baxter/info/ghost" in out.stderr
