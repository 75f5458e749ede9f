"""Router restart (issue #7 c): a router from deploy/router.json5 on a free port, real nodes as
its clients (teacher -> smoother -> mapper, and the sequencer). The router is SIGKILLed and
started again on the same port; the clients must reconnect by themselves: tokens visible
again, health again, skeleton -> mapped joints flowing again, and the sequencer takes the next
task (abort -> fault, reset -> idle, each answered on task/status)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from protocol import codec
from protocol.messages import MappedJoints, TaskCommand, TaskStatus
from services.executor.node import ExecutorConfig
from services.runtime import anchor_is_up, free_port
from tests.reliability.conftest import (
    DEPLOY,
    KEYS,
    Fleet,
    Probe,
    Seen,
    client_config,
    lfd,
    router_config,
    wait_for,
)

NODES = ("teacher", "smoother", "mapper", "sequencer")
ARM = ExecutorConfig().arm


def _transition(statuses: list[Seen], state: str, trigger: str, after: float) -> Seen | None:
    """The first TaskStatus reporting ``trigger`` -> ``state`` that arrived after ``after``."""
    for s in list(statuses):
        msg = s.msg
        assert isinstance(msg, TaskStatus)
        if s.at > after and msg.state == state and msg.trigger == trigger:
            return s
    return None


def _mapped_after(mapped: list[Seen], t: float) -> int:
    return sum(1 for s in list(mapped) if s.at > t and isinstance(s.msg, MappedJoints))


def _start_router(fleet: Fleet, config: Path, port: int) -> float:
    fleet.start("router", lfd("router", "--config", str(config)))
    assert wait_for(lambda: anchor_is_up(port), 20), (
        f"router did not listen on {port}:\n{fleet.log_tail('router')}")
    return time.monotonic()


def test_clients_reconnect_and_work_after_the_router_restarts(
        fleet: Fleet, probes: Callable[..., Probe], tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    config = router_config(DEPLOY / "router.json5", tmp_path / "router.json5", [endpoint])
    _start_router(fleet, config, port)
    bus = ["--mode", "client", "--connect", endpoint]
    fleet.node("teacher", "--demos", "0", "--clock-wait-s", "0", bus=bus)
    for node in NODES[1:]:
        fleet.node(node, bus=bus)
    probe = probes(client_config(endpoint, {"connect/timeout_ms": -1,
                                             "connect/exit_on_failure": False}))
    mapped = probe.collect(KEYS.mapped(ARM))
    statuses = probe.collect(KEYS.task_status)
    cmd = probe.publisher(KEYS.task_cmd)

    def command(verb: str) -> None:
        cmd.put(codec.encode(TaskCommand(command=verb)))  # type: ignore[arg-type]

    missing = probe.wait_alive(set(NODES), 90)
    logs = {n: fleet.log_tail(n, 5) for n in missing}
    assert not missing, f"nodes not up through the router: {sorted(missing)}\n{logs}"
    t = time.monotonic()
    assert wait_for(lambda: _mapped_after(mapped, t) >= 10, 20), "no mapped joints before the restart"
    t = time.monotonic()
    command("teach")
    assert wait_for(lambda: _transition(statuses, "teach/waiting", "teach", t) is not None, 10), (
        "the sequencer did not answer teach before the restart")

    fleet.kill("router")
    killed = time.monotonic()
    assert wait_for(lambda: not probe.alive(0.5), 10), "tokens still visible with the router dead"
    time.sleep(1.0)  # waits on purpose: an outage the clients must ride out
    back = _start_router(fleet, config, port)
    during_outage = _mapped_after(mapped, killed + 0.5) - _mapped_after(mapped, back)

    t_flow = t_alive = t_health = None
    deadline = back + 60
    while time.monotonic() < deadline and None in (t_flow, t_alive, t_health):
        now = time.monotonic()
        if t_flow is None and _mapped_after(mapped, back) >= 5:
            t_flow = now - back
        if t_alive is None and set(NODES) <= probe.alive(0.5):
            t_alive = time.monotonic() - back
        if t_health is None and len(probe.fresh_health(set(NODES), back, timeout=0)) == len(NODES):
            t_health = now - back
        time.sleep(0.1)

    t = time.monotonic()
    command("abort")
    fault = wait_for(lambda: _transition(statuses, "fault", "abort", t) is not None, 15)
    t_abort = time.monotonic() - t
    t = time.monotonic()
    command("reset")
    idle = wait_for(lambda: _transition(statuses, "idle", "reset", t) is not None, 15)
    dead = fleet.dead()
    figure = (f"router SIGKILLed, restarted on {endpoint} {back - killed:.1f} s later; after the "
              f"restart: mapped joints flowing {_fmt(t_flow)}, all {len(NODES)} tokens visible "
              f"{_fmt(t_alive)}, fresh health from all {_fmt(t_health)}; abort -> fault in "
              f"{t_abort:.2f} s; reset -> idle {'ok' if idle else 'MISSING'}; mapped joints "
              f"received during the outage: {during_outage}; exited: {dead or 'none'}")
    print(figure)
    assert None not in (t_flow, t_alive, t_health), f"clients did not reconnect: {figure}"
    assert fault and idle, f"the sequencer did not take the next task: {figure}"
    assert not dead, f"a process exited: {figure}"
    assert max(t_flow, t_alive, t_health) < 30, f"reconnection too slow: {figure}"


def _fmt(t: float | None) -> str:
    return "NEVER" if t is None else f"after {t:.1f} s"
