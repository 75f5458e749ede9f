"""The demo's watcher node over real Zenoh: every transition and force sample, commands out."""

from __future__ import annotations

import asyncio

from lfd.demo import Watcher
from protocol.messages import EndpointState, TaskCommand, TaskStatus
from services.runtime import Node
from tests.helpers import running, until


class Probe(Node):
    kind = "probe"
    inputs = ("task_cmd",)
    outputs = ("task_status", "endpoint")

    async def setup(self) -> None:
        self.status = self.publisher(self.keys.task_status)
        self.endpoint = self.publisher(self.keys.endpoint("right"))
        self.commands = self.subscribe(self.keys.task_cmd, delivery="fifo")


async def test_watcher_sees_every_transition_and_force_and_sends_commands(bus) -> None:
    probe = Probe(bus=bus)
    async with running(probe):
        watcher = await asyncio.to_thread(Watcher, bus)
        try:
            # running() did not include the watcher: wait for its routes, not a fixed 0.5 s.
            for _ in range(1000):
                if probe.status.matched and probe.endpoint.matched and watcher.cmd_pub.matched:
                    break
                await asyncio.sleep(0.01)
            probe.status.put(TaskStatus(state="idle", trigger="startup"))  # not a transition
            for state in ("teach/waiting", "teach/armed"):
                probe.status.put(TaskStatus(state=state, trigger="x"))
            probe.status.put(TaskStatus(state="teach/armed", detail={"repeat": "1"}))
            for f in (1.0, 30.0, 2.0):  # a burst: none may be coalesced away
                probe.endpoint.put(EndpointState(arm="right", position=[0, 0, 0],
                                                 orientation=[1, 0, 0, 0], force=[0, 0, -f]))
            assert await asyncio.to_thread(watcher.wait_state, {"teach/armed"}, 5.0)
            assert await until(lambda: len(watcher.force_log) >= 3, 10)  # the whole burst
            # waits on purpose: the repeated teach/armed (not a transition) would come meanwhile
            await asyncio.sleep(0.3)
            got = [watcher.status.get_nowait().state for _ in range(watcher.status.qsize())]
            assert got == ["teach/waiting", "teach/armed"]
            with watcher.lock:
                forces = [f for _, _, f in watcher.force_log]
            assert forces == [1.0, 30.0, 2.0]
            assert "probe" in watcher.alive
            watcher.command("reproduce", skill="assembly")
            _, cmd = await asyncio.wait_for(probe.commands.get(), 5.0)
            assert isinstance(cmd, TaskCommand) and cmd.command == "reproduce"
            assert cmd.header.source == "lfd_demo" and cmd.args == {"skill": "assembly"}
        finally:
            await asyncio.to_thread(watcher.close)
