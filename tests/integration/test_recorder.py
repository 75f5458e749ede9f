"""MCAP record and replay over real Zenoh: equal messages back, Foxglove-readable channels,
and a recorder killed with SIGKILL leaves a file that reads back."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
from mcap.reader import make_reader

from protocol.arrays import NDArray
from protocol.keys import Keys
from protocol.messages import CameraFrame, Header, SkeletonFrame, TaskCommand
from services.recorder.mcap_io import McapRecorder, read_recording
from services.recorder.node import RecorderConfig, RecorderNode, ReplayConfig, ReplayNode
from services.runtime import Node
from tests.helpers import running, until, until_sync

bus_keys = Keys()


class Source(Node):
    kind = "source"
    outputs = ("task_cmd", "skeleton_raw", "camera_rgb")

    async def setup(self) -> None:
        self.cmd = self.publisher(self.keys.task_cmd)
        self.skel = self.publisher(self.keys.skeleton_raw)
        self.rgb = self.publisher(self.keys.camera("head_camera", "rgb"))


class Sink(Node):
    kind = "sink"
    inputs = ("task_cmd", "skeleton_raw", "camera_rgb")

    async def setup(self) -> None:
        self.got: list[tuple[str, object]] = []
        for key in (self.keys.task_cmd, self.keys.skeleton_raw, self.keys.camera("head_camera", "rgb")):
            self.subscribe(key, lambda k, m: self.got.append((k, m)), delivery="fifo")


def _messages() -> list[tuple[str, object]]:
    rng = np.random.default_rng(1)
    out = []
    for i in range(5):
        out.append(("cmd", TaskCommand(command="teach", skill=f"s{i}")))
        out.append(("skel", SkeletonFrame(positions=NDArray.of(rng.normal(size=(25, 3))),
                                          states=NDArray.of(np.full(25, 2, np.uint8)))))
    img = rng.integers(0, 255, (4, 6, 3), dtype=np.uint8)
    out.append(("rgb", CameraFrame(camera="head_camera", width=6, height=4, encoding="rgb8", step=18,
                                   data=img.tobytes(), fx=1.0, fy=1.0, cx=2.5, cy=1.5)))
    return out


async def test_record_then_replay_gives_equal_messages(bus, tmp_path) -> None:
    path = tmp_path / "s.mcap"
    recorder = RecorderNode(RecorderConfig(output=str(path), camera_rate_hz=0), bus)  # every frame
    source = Source(bus=bus)
    outgoing = _messages()
    async with running(recorder, source):
        for kind, msg in outgoing:
            getattr(source, kind).put(msg)  # stamps the header in place
            await asyncio.sleep(0.01)
        k = source.keys
        keys = (k.task_cmd, k.skeleton_raw, k.camera("head_camera", "rgb"))
        # All 11 at the recorder and written before stopping it.
        await until(lambda: sum(recorder.counters.msgs_in.get(k, 0) for k in keys) >= 11, 10)
        assert await until(lambda: _all_written(recorder), 10)
    recorded = [r for r in read_recording(path) if "/health/" not in r.key]
    assert len(recorded) == 11
    sent = [m for _, m in outgoing]
    assert all(m.header.seq > 0 and m.header.source == "source" for m in sent)
    assert [r.message for r in recorded] == sent  # headers (seq, stamps) included

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert channels["lfd/baxter/task/cmd"].name == "lfd.TaskCommand"
    assert channels["lfd/baxter/sensors/camera/head_camera/rgb"].name == "foxglove.RawImage"
    schema = json.loads(channels["lfd/baxter/task/cmd"].data)
    assert "command" in schema["$defs"]["TaskCommand"]["properties"]

    replay = ReplayNode(ReplayConfig(input=str(path), fast=True), bus)
    sink = Sink(bus=bus)
    async with running(sink):
        code = await replay.run(install_signals=False)
        await until(lambda: len(sink.got) >= len(sent))  # not a fixed 0.3 s: some may be in flight
        await asyncio.sleep(0.1)  # waits on purpose: a duplicate would arrive meanwhile
    assert code == 0
    # Order holds per key (each key has its own subscriber); compare key by key.
    for key in {r.key for r in recorded}:
        assert [m for k, m in sink.got if k == key] == [r.message for r in recorded if r.key == key]
    assert len(sink.got) == len(sent)


async def test_replay_keeps_relative_timing(bus, tmp_path) -> None:
    path = tmp_path / "t.mcap"
    recorder = RecorderNode(RecorderConfig(output=str(path), keys="lfd/baxter/task/**"), bus)
    source = Source(bus=bus)
    async with running(recorder, source):
        for i in range(3):
            source.cmd.put(TaskCommand(command="teach", skill=str(i)))
            await asyncio.sleep(0.4)  # waits on purpose: the spacing the replay must keep
    sink = Sink(bus=bus)
    arrivals = []
    async with running(sink):
        sink.got = _Stamping(arrivals)  # type: ignore[assignment]
        await ReplayNode(ReplayConfig(input=str(path), speed=2.0), bus).run(install_signals=False)
        await until(lambda: len(arrivals) >= 3)  # not a fixed 0.2 s: the last may be in flight
        await asyncio.sleep(0.1)  # waits on purpose: a duplicate would arrive meanwhile
    gaps = np.diff(arrivals)
    assert len(arrivals) == 3
    # About 0.4 s apart as recorded (receive times, load included), replayed at speed 2.
    recorded = np.diff([r.log_time_ns for r in read_recording(path)]) * 1e-9
    assert np.all(np.abs(recorded - 0.4) < 0.2), recorded
    np.testing.assert_allclose(gaps, recorded / 2, atol=0.08)


async def test_replay_only_some_keys_and_a_time_window(bus, tmp_path) -> None:
    path = tmp_path / "w.mcap"
    rec = McapRecorder(path)
    t0 = 1_700_000_000_000_000_000
    frame = _messages()[1][1]
    for i in range(20):  # 2 s: a command and a skeleton frame every 0.1 s
        rec.write(bus_keys.task_cmd, TaskCommand(command="teach", skill=str(i)),
                  log_time_ns=t0 + i * 100_000_000)
        rec.write(bus_keys.skeleton_raw, frame, log_time_ns=t0 + i * 100_000_000)
    rec.close()
    sink = Sink(bus=bus)
    cfg = ReplayConfig(input=str(path), fast=True, keys=["lfd/baxter/task/*"], start_s=0.5,
                       end_s=1.0)
    async with running(sink):
        assert await ReplayNode(cfg, bus).run(install_signals=False) == 0
        await until(lambda: len(sink.got) >= 6)
        await asyncio.sleep(0.2)  # waits on purpose: anything else would arrive meanwhile
    assert [(k, m.skill) for k, m in sink.got] == [(bus_keys.task_cmd, str(i)) for i in range(5, 11)]


class _Stamping(list):
    def __init__(self, sink: list[float]) -> None:
        super().__init__()
        self.sink = sink

    def append(self, item) -> None:
        self.sink.append(time.monotonic())


def _all_written(recorder: RecorderNode) -> bool:
    """Every payload the recorder received is in the file or left out by camera_rate_hz: its
    Zenoh callback counts a payload before it writes it."""
    received = sum(recorder.counters.msgs_in.values())
    return recorder.recorder.count + recorder.camera_skipped >= received


def _commands_in(path) -> int:
    return sum(r.key.endswith("task/cmd") for r in read_recording(path)) if path.exists() else 0


def test_sigkilled_recorder_leaves_readable_file(port, tmp_path) -> None:
    path = tmp_path / "k.mcap"
    rec = subprocess.Popen([sys.executable, "-m", "lfd.cli", "run", "recorder", "--port", str(port),
                            "--output", str(path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pub = None
    try:
        # --wait 30: publish once the recorder subscribes (a loaded machine starts it slowly).
        pub = subprocess.Popen([sys.executable, "-m", "lfd.cli", "pub", "task/cmd", "TaskCommand",
                                '{"command": "teach"}', "--port", str(port), "--repeat", "50",
                                "--wait", "30"])
        pub.wait(60)
        # Killed once its periodic flush has put all 50 on disk.
        assert until_sync(lambda: _commands_in(path) >= 50, 30), _commands_in(path)
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(5)
    finally:
        for p in (rec, pub):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    commands = [r for r in read_recording(path) if r.key.endswith("task/cmd")]
    assert len(commands) == 50, f"read back {len(commands)} of 50 after SIGKILL"


async def test_camera_frames_are_thinned_by_stamp_everything_else_kept(bus, tmp_path) -> None:
    path = tmp_path / "c.mcap"
    recorder = RecorderNode(RecorderConfig(output=str(path), camera_rate_hz=2.0), bus)
    source = Source(bus=bus)
    async with running(recorder, source):
        for i in range(30):  # 2 s of a 15 Hz camera, by stamp
            stamp = 10**9 + i * 66_666_667
            source.rgb.put(CameraFrame(header=Header(stamp_ns=stamp), camera="head_camera",
                                       width=2, height=1, encoding="rgb8", step=6,
                                       data=bytes(6), fx=1, fy=1, cx=0, cy=0))
            source.cmd.put(TaskCommand(command="teach", skill=str(i)))
            await asyncio.sleep(0.005)
        # All 60 at the recorder before counting, not a fixed 0.3 s: some may be in flight.
        rgb_key, cmd_key = source.keys.camera("head_camera", "rgb"), source.keys.task_cmd
        await until(lambda: recorder.counters.msgs_in.get(rgb_key, 0) >= 30
                     and recorder.counters.msgs_in.get(cmd_key, 0) >= 30, 10)
        assert await until(lambda: _all_written(recorder), 10)
        skipped = recorder.camera_skipped
    rec = list(read_recording(path))
    frames = [r for r in rec if isinstance(r.message, CameraFrame)]
    assert len([r for r in rec if isinstance(r.message, TaskCommand)]) == 30
    assert len(frames) == 4 and skipped == 26, (len(frames), skipped)  # at 0, 0.53, 1.07, 1.6 s
