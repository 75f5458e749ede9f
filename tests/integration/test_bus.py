"""Real Zenoh sessions on loopback: typed pub/sub, queryables, bad payloads, liveliness."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from protocol import codec
from protocol import messages as m
from protocol.arrays import NDArray
from protocol.keys import Keys
from services.runtime import BusConfig, Node, open_session
from tests.helpers import running, until


class Talker(Node):
    kind = "talker"
    outputs = ("task_cmd", "skeleton_raw")

    async def setup(self) -> None:
        self.cmd = self.publisher(self.keys.task_cmd)
        self.skel = self.publisher(self.keys.skeleton_raw)
        self.demos = {"d1": m.TaskStatus(state="idle")}
        self.queryable(self.keys.pattern("demo"), self._serve)

    def _serve(self, key_expr: str, params: str) -> list[tuple[str, m.Message]]:
        demo = m.Demonstration(demo_id="d1", skill="s", arm="right", joint_names=["a"],
                               times=NDArray.of([0.0, 1.0]), positions=NDArray.of([[0.0], [1.0]]))
        return [(self.keys.demo("d1"), demo)]


class Listener(Node):
    kind = "listener"
    inputs = ("task_cmd", "skeleton_raw")

    async def setup(self) -> None:
        self.commands: list[str] = []
        self.subscribe(self.keys.task_cmd, lambda k, msg: self.commands.append(msg.command))
        self.skeletons = self.subscribe(self.keys.skeleton_raw)


def _skeleton(x: float) -> m.SkeletonFrame:
    return m.SkeletonFrame(positions=NDArray.of(np.full((25, 3), x)),
                           states=NDArray.of(np.full(25, 2, np.uint8)))


async def test_typed_pub_sub_and_queryable(bus) -> None:
    listener, talker = Listener(bus=bus), Talker(bus=bus)
    async with running(listener, talker):
        for verb in ("teach", "learn", "reproduce"):
            talker.cmd.put(m.TaskCommand(command=verb))
        for x in range(20):
            talker.skel.put(_skeleton(float(x)))
        assert await until(lambda: len(listener.commands) == 3)
        assert listener.commands == ["teach", "learn", "reproduce"]  # FIFO: in order, none lost
        key, latest = await asyncio.wait_for(listener.skeletons.get(), 2)
        # Latest-value: after a burst the newest frame is what a reader gets (read until it
        # comes, however slowly the burst arrives).
        while latest.positions.numpy()[0, 0] != 19.0:
            key, latest = await asyncio.wait_for(listener.skeletons.get(), 10)
        assert latest.header.source == "talker" and latest.header.seq == 20
        replies = await listener.query(listener.keys.pattern("demo"))
        assert [k for k, _ in replies] == ["lfd/baxter/learner/demos/d1"]
        assert replies[0][1].positions.numpy()[1, 0] == 1.0


async def test_garbage_payload_counted_and_node_survives(bus) -> None:
    listener, talker = Listener(bus=bus), Talker(bus=bus)
    async with running(listener, talker):
        key = talker.keys.task_cmd
        for payload in (b"garbage", b"\x81\xa7command\x05", b""):
            talker.session.put(key, payload)
        assert await until(lambda: listener.counters.decode_errors.get(key, 0) == 3, 10)
        talker.cmd.put(m.TaskCommand(command="teach"))
        assert await until(lambda: listener.commands == ["teach"])
        assert listener.counters.decode_errors[key] == 3
        health = listener.health()
        assert health.decode_errors[key] == 3 and "TaskCommand" in health.last_error


async def test_health_published_every_second(bus) -> None:
    listener, talker = Listener(bus=bus), Talker(bus=bus)
    async with running(listener, talker):
        inbox = talker.subscribe(talker.keys.health("listener"), delivery="fifo")
        key, first = await asyncio.wait_for(inbox.get(), 2.5)
        key, second = await asyncio.wait_for(inbox.get(), 2.5)
        assert isinstance(first, m.Health) and first.node == "listener"
        assert second.header.seq == first.header.seq + 1 and listener.config.health_period_s == 1
        # speed-independent: the loop sleeps the period between two; a slow machine only adds
        assert second.uptime_s - first.uptime_s >= 0.99


def _lfd(*args: str, timeout: float = 20) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lfd.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_liveliness_in_lfd_nodes_and_gone_after_kill(port, tmp_path) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "lfd.cli", "run", "recorder", "--port",
                             str(port), "--output", str(tmp_path / "r.mcap"), "--name", "rec1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline, rows = time.monotonic() + 15, []
        while time.monotonic() < deadline:
            out = _lfd("nodes", "--json", "--port", str(port), "--wait", "1.2")
            rows = json.loads(out.stdout or "[]")
            if any(r["node"] == "rec1" and r["alive"] for r in rows):
                break
        assert any(r["node"] == "rec1" and r["alive"] and r["pid"] == proc.pid for r in rows), rows
        bus = BusConfig(port=port)
        session = open_session(bus, take_anchor=False)
        alive, gone = threading.Event(), threading.Event()
        watch = session.liveliness().declare_subscriber(
            Keys().alive("rec1"),
            lambda s: (gone if s.kind == zenoh.SampleKind.DELETE else alive).set(), history=True)
        assert alive.wait(10), "liveliness token of rec1 never seen by the watcher"
        os.kill(proc.pid, signal.SIGKILL)
        killed = time.monotonic()
        # Gone with the killed process's socket, not at the end of Zenoh's 10 s lease.
        assert gone.wait(5), "liveliness token still there 5 s after SIGKILL (lease expiry?)"
        gone_after = time.monotonic() - killed
        watch.undeclare()
        session.close()
        print(f"liveliness token gone {gone_after * 1000:.0f} ms after SIGKILL")
        proc.wait(5)
        out = _lfd("nodes", "--json", "--port", str(port), "--wait", "0.3")
        rows = json.loads(out.stdout or "[]")
        assert not any(r["node"] == "rec1" and r["alive"] for r in rows), rows
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_lfd_pub_refuses_bad_input(port) -> None:
    out = _lfd("pub", "task/cmd", "TaskCommand", "{not json", "--port", str(port), "--wait", "0")
    assert out.returncode != 0 and "invalid JSON" in out.stderr
    out = _lfd("pub", "task/cmd", "NoSuchType", "{}", "--port", str(port))
    assert out.returncode != 0 and "unknown message type 'NoSuchType'" in out.stderr
    out = _lfd("pub", "task/cmd", "TaskCommand", '{"command": "dance"}', "--port", str(port))
    assert out.returncode != 0 and "command" in out.stderr
    out = _lfd("pub", "task/cmd", "Health", '{"node": "x"}', "--port", str(port))
    assert out.returncode != 0 and "carries TaskCommand" in out.stderr


def test_decode_error_type_is_single() -> None:
    try:
        codec.decode(b"\x00", m.Health, "k")
    except codec.DecodeError as err:
        assert err.key == "k" and err.type_name == "Health"
    else:
        raise AssertionError("garbage decoded")


class FrameTalker(Node):
    kind = "frame_talker"
    outputs = ("camera_rgb", "task_cmd")

    async def setup(self) -> None:
        self.frames = self.publisher(self.keys.camera("head_camera", "rgb"))
        self.cmd = self.publisher(self.keys.task_cmd)


class FrameListener(Node):
    kind = "frame_listener"
    inputs = ("camera_rgb", "task_cmd")

    async def setup(self) -> None:
        self.frames = self.subscribe(self.keys.camera("head_camera", "rgb"), delivery="fifo")
        self.skills: list[str] = []
        self.subscribe(self.keys.task_cmd, lambda k, msg: self.skills.append(msg.skill))


def _frame(fill: int, n: int = 300 * 1024) -> m.CameraFrame:
    return m.CameraFrame(camera="head_camera", width=n // 3, height=1, encoding="rgb8",
                         step=n // 3 * 3, data=bytes([fill]) * (n // 3 * 3),
                         fx=1.0, fy=1.0, cx=0.0, cy=0.0)


async def test_large_frames_kept_by_a_handler_keep_their_content(bus) -> None:
    """Decoded frames view their payload without a copy: each must still hold its own
    bytes long after its Zenoh callback returned and later frames arrived."""
    listener, talker = FrameListener(bus=bus), FrameTalker(bus=bus)
    async with running(listener, talker):
        for fill in range(1, 6):
            talker.frames.put(_frame(fill))
            await asyncio.sleep(0.02)  # DROP congestion control: do not burst sensor frames
        got = [(await asyncio.wait_for(listener.frames.get(), 3))[1] for _ in range(5)]
        for fill in range(6, 9):  # later frames through the same buffers
            talker.frames.put(_frame(fill))
            await asyncio.wait_for(listener.frames.get(), 10)
    for fill, frame in enumerate(got, start=1):
        assert isinstance(frame.data, memoryview)
        img = np.frombuffer(frame.data, np.uint8)
        assert img.size == 300 * 1024 and (img == fill).all()
        assert frame.header.seq == fill and frame.header.source == "frame_talker"


async def test_publisher_is_safe_from_several_threads(bus) -> None:
    """The encode buffers are pooled per publisher; concurrent puts must not mix them."""
    listener, talker = FrameListener(bus=bus), FrameTalker(bus=bus)
    async with running(listener, talker):
        def burst(t: int) -> None:
            for i in range(25):
                talker.cmd.put(m.TaskCommand(command="teach", skill=f"{t}-{i}-" + "x" * (i * 40)))

        await asyncio.gather(*(asyncio.to_thread(burst, t) for t in range(4)))
        assert await until(lambda: len(listener.skills) == 100, 5)
    assert sorted(listener.skills) == sorted(f"{t}-{i}-" + "x" * (i * 40)
                                             for t in range(4) for i in range(25))
    assert talker.counters.msgs_out[talker.keys.task_cmd] == 100


class LatestHandlerListener(Node):
    kind = "latest_listener"
    inputs = ("skeleton_raw",)

    def __init__(self, bus: BusConfig, inline: bool = False) -> None:
        super().__init__(bus=bus)
        self.inline = inline

    async def setup(self) -> None:
        self.seen: list[float] = []
        self.subscribe(self.keys.skeleton_raw,
                       lambda k, msg: self.seen.append(float(msg.positions.numpy()[0, 0])),
                       inline=self.inline)


@pytest.mark.parametrize("inline", [False, True])
async def test_latest_value_handler_gets_the_newest_of_a_burst(bus, inline: bool) -> None:
    """A plain handler with latest-value delivery: frames that arrive while the loop is busy
    collapse into one call, with the newest frame; each frame after that is delivered.
    Inline too: a busy loop refuses the Zenoh thread, so the burst is handed over."""
    listener, talker = LatestHandlerListener(bus=bus, inline=inline), Talker(bus=bus)
    async with running(listener, talker):
        talker.skel.put(_skeleton(-1.0))
        assert await until(lambda: listener.seen == [-1.0])
        # The loop (both nodes share it) stays blocked while the burst goes out.
        for x in range(10):
            talker.skel.put(_skeleton(float(x)))
        # The burst is decoded and queued on the Zenoh threads meanwhile: wait (still blocking
        # the loop) until all of it reached the listener, not only a fixed 0.3 s.
        deadline = time.monotonic() + 5.0
        while (listener.counters.msgs_in.get(talker.keys.skeleton_raw, 0) < 11
               and time.monotonic() < deadline):
            time.sleep(0.01)
        time.sleep(0.3)
        assert await until(lambda: listener.seen[-1:] == [9.0])
        # In order: nothing of the burst can follow its newest frame (a repeat would show
        # below, before 42).
        assert listener.seen == [-1.0, 9.0]
        talker.skel.put(_skeleton(42.0))
        assert await until(lambda: listener.seen == [-1.0, 9.0, 42.0])


class InlineListener(Node):
    kind = "inline_listener"
    inputs = ("task_cmd",)

    async def setup(self) -> None:
        self.got: list[tuple[str, int]] = []  # (skill, thread that ran the handler)
        self.subscribe(self.keys.task_cmd, self.on_cmd, inline=True)

    def on_cmd(self, key: str, msg: m.TaskCommand) -> None:
        self.got.append((msg.skill, threading.get_ident()))


async def test_inline_fifo_keeps_order_whether_run_inline_or_handed_over(bus) -> None:
    """A FIFO handler subscribed inline, with the loop now idle, now busy: every message
    arrives once and in order, some run on Zenoh's thread and some on the loop."""
    listener, talker = InlineListener(bus=bus), Talker(bus=bus)
    n = 400
    async with running(listener, talker):
        def send() -> None:
            for i in range(n):
                talker.cmd.put(m.TaskCommand(command="teach", skill=str(i)))
                if i % 20 == 0:
                    time.sleep(0.002)

        sender = threading.Thread(target=send)
        sender.start()
        while sender.is_alive():  # the loop busy (no select) and idle by turns
            time.sleep(0.003)
            await asyncio.sleep(0.002)
        sender.join()
        assert await until(lambda: len(listener.got) >= n)
    assert [int(skill) for skill, _ in listener.got] == list(range(n))
    loop_thread = threading.get_ident()
    on_loop = sum(ident == loop_thread for _, ident in listener.got)
    assert 0 < on_loop < n, f"{on_loop} of {n} on the loop: both paths should have been taken"


def test_inline_needs_a_plain_handler(bus) -> None:
    node = InlineListener(bus=bus)

    async def handler(key: str, msg: m.Message) -> None:
        return None

    node.loop = asyncio.new_event_loop()
    try:
        with pytest.raises(ValueError, match="inline delivery needs a plain"):
            node.subscribe(node.keys.task_cmd, handler, inline=True)
    finally:
        node.loop.close()
