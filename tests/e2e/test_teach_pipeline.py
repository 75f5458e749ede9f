"""A synthetic teaching session over real Zenoh: simulator (scene_teach), teacher, smoother,
mapper, executor in follow mode, perception and the sequencer (teaching, segmenting), as in
`lfd teach`.

Each demonstration must give exactly one start and one end, each within 3 frames of the
teacher's ground truth (start: the hand reaches the block, end: the block is set down on the
target), and the simulated robot must follow the teacher: its hand's distance from the
teacher's intended robot-hand path is measured and printed. ``lfd teach --video`` films it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from lfd import teach
from protocol.messages import EndpointState
from services.runtime import Node

DEMOS = 3
FRAME_S = 1.0 / 30.0


class ForceProbe(Node):
    """Records the wrist force: the followed arm must not hit the table."""

    kind = "force_probe"
    inputs = ("endpoint",)

    async def setup(self) -> None:
        self.forces: list[float] = []
        self.samples: list[tuple[int, float, list[float]]] = []  # (stamp, |force|, hand)
        self.subscribe(self.keys.endpoint("right"), self.on_endpoint, delivery="fifo")

    def on_endpoint(self, key: str, msg: EndpointState) -> None:
        force = float(np.linalg.norm(msg.force))
        self.forces.append(force)
        self.samples.append((msg.header.stamp_ns, force, list(msg.position)))


@pytest.mark.slow
@pytest.mark.timeout(400)
async def test_teaching_session_is_segmented_and_followed(bus) -> None:
    """The robot-inverse teacher (a test tool): its intended robot path is known, so how
    closely the robot follows it can be measured."""
    lines: list[str] = []
    opt = teach.TeachOptions(demos=DEMOS, seed=1, timeout_s=300.0, teacher="robot_inverse")
    probe = ForceProbe(bus=bus)
    probe_task = asyncio.create_task(probe.run(install_signals=False))
    try:
        code, nodes = await teach.run_session(opt, bus, printer=lines.append)
    finally:
        probe.stop()
        await probe_task
    print("\n".join(lines))
    teacher_node = nodes["teacher"]
    truth = teacher_node.teacher.truth
    segments = nodes["operator"].segments  # as received over Zenoh on task/segment
    assert code == 0, "\n".join(lines)
    assert len(truth) >= DEMOS

    starts = [s for s in segments if s.event == "start"]
    ends = [s for s in segments if s.event != "start"]
    assert [s.event for s in segments] == ["start", "end"] * DEMOS, [
        (s.event, s.reason) for s in segments]
    report = []
    for k in range(DEMOS):
        tr = truth[k]
        start = teacher_node.teacher_time(starts[k].start_stamp_ns)
        end = teacher_node.teacher_time(ends[k].end_stamp_ns)
        d_start, d_end = (start - tr.contact) / FRAME_S, (end - tr.placed) / FRAME_S
        report.append(f"demo {k}: start {d_start:+.1f} frames from contact, end {d_end:+.1f} "
                      f"frames from placed ({ends[k].reason})")
        assert abs(d_start) <= 3.0, report[-1]
        assert abs(d_end) <= 3.0, report[-1]
        assert ends[k].reason == "placed"

    # The robot follows: hand vs the teacher's intended path, during the demonstrations.
    t, err = teacher_node.teacher.feedback_log.arrays()
    during = np.array([teacher_node.teacher.active(float(x))[0] >= 0 for x in t])
    err = err[during]
    rms, p95 = math.sqrt(float(np.mean(err**2))), float(np.percentile(err, 95))
    report.append(f"robot hand tracking error: RMS {rms * 1000:.1f} mm, p95 {p95 * 1000:.1f} mm, "
                  f"max {err.max() * 1000:.1f} mm over {err.size} endpoint samples; lag "
                  f"estimated {teacher_node.teacher.lag_estimate:.2f} s, lead "
                  f"{teacher_node.teacher.lead:.2f} s")
    report.append(f"peak wrist force {max(probe.forces):.1f} N over {len(probe.forces)} samples")
    for stamp, force, hand in probe.samples:
        if force > 20.0 and teacher_node.t0_ns is not None:
            t_s = teacher_node.teacher_time(stamp)
            report.append(f"  {force:.0f} N at {t_s:.2f} s ({teacher_node.teacher.intended(t_s)[1]}), "
                          f"hand {np.round(hand, 3)}, intended "
                          f"{np.round(teacher_node.teacher.intended_hand(t_s), 3)}")
    print("\n".join(report))
    assert err.size > 500
    assert len(probe.forces) > 1000 and max(probe.forces) < 20.0, "the gripper touched something"
    assert rms < 0.05 and p95 < 0.09


@pytest.mark.slow
@pytest.mark.timeout(400)
async def test_the_default_human_teacher_is_segmented_and_accepted(bus) -> None:
    """``lfd teach`` as it runs by default: the human teacher, feedback on. Every
    demonstration it gives is segmented at its true contact and set-down, and the session
    ends with ``DEMOS`` accepted (a refused one is given again, adapted)."""
    lines: list[str] = []
    opt = teach.TeachOptions(demos=DEMOS, seed=1, timeout_s=300.0)
    assert opt.teacher == "human" and opt.feedback
    code, nodes = await teach.run_session(opt, bus, printer=lines.append)
    print("\n".join(lines))
    teacher_node, operator = nodes["teacher"], nodes["operator"]
    assert code == 0, "\n".join(lines)
    assert len(operator.accepted) == DEMOS
    truth = teacher_node.teacher.truth
    starts = [s for s in operator.segments if s.event == "start"]
    ends = [s for s in operator.segments if s.event != "start"]
    assert len(starts) == len(ends) == DEMOS + len(operator.refused) <= len(truth)
    report = []
    for k, (start_ev, end_ev) in enumerate(zip(starts, ends, strict=True)):
        tr = truth[k]
        start = teacher_node.teacher_time(start_ev.start_stamp_ns)
        end = teacher_node.teacher_time(end_ev.end_stamp_ns)
        d_start, d_end = (start - tr.contact) / FRAME_S, (end - tr.placed) / FRAME_S
        report.append(f"demo {k}: start {d_start:+.1f} frames from contact, end {d_end:+.1f} "
                      f"from placed ({end_ev.reason})")
        # The start is as sharp as with the robot-inverse teacher. The end is called when the
        # block is near its target and slow; a person's bell-shaped set-down gets there
        # before the truth's "placed", the instant the motion stops (measured 7 to 21 frames
        # early; docs/human_teacher.md). What this test holds is that the segment covers the
        # carry: it ends after the lift and before the release (when the session lasted
        # until the release).
        assert abs(d_start) <= 3.0, report[-1]
        assert end > tr.lift, report[-1]
        assert math.isnan(tr.release) or end <= tr.release + 3 * FRAME_S, report[-1]
        assert end_ev.reason == "placed", report[-1]
    print("\n".join(report))


# --------------------------------------------------------------------------- node level


class ClockAndProbe(Node):
    """Publishes a sim clock (10 ms ticks, as fast as the loop goes) and records what the
    teacher publishes."""

    kind = "clock_probe"
    inputs = ("skeleton_raw", "puppet")
    outputs = ("clock",)

    async def setup(self) -> None:
        self.clock_out = self.publisher(self.keys.clock)
        self.frames = self.subscribe(self.keys.skeleton_raw, delivery="fifo")
        self.puppets = self.subscribe(self.keys.puppet, delivery="fifo")


async def test_teacher_node_paces_and_stamps_by_the_sim_clock(bus) -> None:
    from protocol.messages import Clock, Header
    from sim_bridge.teacher_node import TeacherNode, TeacherNodeConfig
    from tests.helpers import running, until

    probe = ClockAndProbe(bus=bus)
    teacher = TeacherNode(TeacherNodeConfig(demos=1, seed=3, clock_wait_s=5.0), bus)
    t0 = 5_000_000_000
    async with running(probe, teacher, settle_s=0.1):
        for _ in range(500):  # planning first (about a second)
            if teacher.teacher.planned:
                break
            await asyncio.sleep(0.01)
        # Sim time runs 4x faster than the wall clock here: the teacher must follow it.
        for k in range(1, 301):
            probe.clock_out.put(Clock(header=Header(stamp_ns=t0 + k * 10_000_000)))
            await asyncio.sleep(0.0025)
        # The teacher at the last tick, and its frames up to it at the probe.
        key = probe.keys.skeleton_raw
        assert await until(lambda: teacher._clock_ns == t0 + 300 * 10_000_000
                           and probe.counters.msgs_in.get(key, 0) >= teacher.frames_published, 10)
    frames = []
    while not probe.frames._queue.empty():
        frames.append(probe.frames._queue.get_nowait()[1])
    assert teacher.sim_clock and t0 < teacher.t0_ns <= t0 + 100_000_000
    stamps = np.array([f.header.stamp_ns for f in frames])
    assert stamps.min() == teacher.t0_ns  # teacher time 0 is the first clock it saw
    assert stamps.max() <= t0 + 300 * 10_000_000  # never ahead of the clock
    gaps = np.diff(stamps) * 1e-9
    assert len(frames) >= 80 and np.all(gaps > 0.03) and np.all(gaps < 0.07)
    assert all(f.header.frame_id == "kinect" for f in frames)
    assert all(f.positions.numpy().shape == (25, 3) for f in frames)
    assert not probe.puppets._queue.empty()
    puppet = probe.puppets._queue.get_nowait()[1]
    assert puppet.header.frame_id == "base" and "hand_right" in puppet.names
    assert puppet.block_position is not None


class FeedProbe(Node):
    """Plays smoothed skeletons and detections into the sequencer, records segments."""

    kind = "feed_probe"
    inputs = ("task_segment", "task_status")
    outputs = ("skeleton_smoothed", "objects", "task_cmd")

    async def setup(self) -> None:
        self.skel_out = self.publisher(self.keys.skeleton_smoothed)
        self.det_out = self.publisher(self.keys.objects)
        self.cmd_out = self.publisher(self.keys.task_cmd)
        self.segments = self.subscribe(self.keys.task_segment, delivery="fifo")
        self.states: list[str] = []
        self.subscribe(self.keys.task_status, lambda key, m: self.states.append(m.state))


async def test_sequencer_pairs_frames_and_detections_by_stamp(bus) -> None:
    """Exact skeletons at 30 Hz and exact detections at 15 Hz, each detection arriving after
    the next frame (as a camera's do), plus a red decoy where Baxter's arm would be, give one
    start and one end per demonstration, within 1 frame of the contact and 2 of the placement
    (which falls between frames). The sequencer is set up as `lfd teach` sets it up."""
    from protocol.arrays import NDArray
    from protocol.messages import (
        Header,
        ObjectDetection,
        ObjectDetections,
        SkeletonFrame,
        TaskCommand,
    )
    from sim_bridge.robot_inverse_teacher import (
        HEAD_CAMERA_ORIENTATION,
        HEAD_CAMERA_POSITION,
        TEACHER_TARGET,
        Teacher,
        TeacherConfig,
    )
    from statemachine.node import SequencerNode
    from tests.helpers import running, until

    teacher = Teacher(config=TeacherConfig(noise=False, seed=2), demos=2)
    frames = teacher.frames()
    # No learner here: each end counts as stored at once.
    seq = SequencerNode(dataclasses.replace(teach.sequencer_config(teach.TeachOptions(demos=2)),
                                            wait_demo_stored=False), bus)
    probe = FeedProbe(bus=bus)
    t0 = 1_000_000_000

    def detection(stamp: int, block: np.ndarray) -> ObjectDetections:
        objs = [ObjectDetection(label="block_a", position=list(map(float, block))),
                ObjectDetection(label="block_a", position=[0.45, -0.3, 0.2]),
                ObjectDetection(label="block_b", position=list(TEACHER_TARGET))]
        return ObjectDetections(header=Header(stamp_ns=stamp), camera="head_camera",
                                objects=objs, camera_position=list(HEAD_CAMERA_POSITION),
                                camera_orientation=list(HEAD_CAMERA_ORIENTATION))

    async with running(seq, probe, settle_s=0.3):
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not any(s.startswith("teach") for s in probe.states):
            probe.cmd_out.put(TaskCommand(command="teach"))  # again until it is taken
            await asyncio.sleep(0.1)
        late: ObjectDetections | None = None  # the camera's latest, sent one frame late
        for i, f in enumerate(frames):
            stamp = t0 + int(round(f.t * 1e9))
            probe.skel_out.put(SkeletonFrame(
                header=Header(stamp_ns=stamp, frame_id="kinect"),
                positions=NDArray.of(f.positions), states=NDArray.of(f.states)))
            if late is not None:
                probe.det_out.put(late)
                late = None
            if i % 2 == 0:  # the camera at 15 Hz
                late = detection(stamp, f.block_base)
            # Paced: the sequencer's loop must keep up with both streams.
            await asyncio.sleep(0.003)
        # Every frame taken in, both demos cut, learning asked for.
        key = seq.keys.skeleton_smoothed
        assert await until(lambda: seq.counters.snapshot()[0].get(key) == len(frames)
                           and probe.segments._queue.qsize() >= 4
                           and probe.states[-1:] == ["learn"], 20)
    events = []
    while not probe.segments._queue.empty():
        events.append(probe.segments._queue.get_nowait()[1])
    assert [e.event for e in events] == ["start", "end"] * 2, [(e.event, e.reason) for e in events]
    assert seq.counters.snapshot()[0].get(seq.keys.skeleton_smoothed) == len(frames)
    for k, tr in enumerate(teacher.truth):
        start = (events[2 * k].start_stamp_ns - t0) * 1e-9
        end = (events[2 * k + 1].end_stamp_ns - t0) * 1e-9
        assert abs(start - tr.contact) <= 1.01 * FRAME_S  # both on frame stamps
        assert abs(end - tr.placed) <= 2.0 * FRAME_S, (end, tr.placed)  # placed: between frames
        assert events[2 * k + 1].reason == "placed"
    # No learner: each end counted as stored, so the second demo was taken and then learning
    # was asked for (once); nobody answers, so the sequencer waits in learn.
    assert probe.states[-1] == "learn", probe.states


async def test_the_operator_gives_up_once_the_teacher_has_finished(bus) -> None:
    """With the teacher done and ends still missing (an aborted demo), ``lfd teach`` ends
    after the grace period with exit 1 and says so, instead of waiting for its timeout."""

    finished = {"now": False}
    lines: list[str] = []
    op = teach.TeachOperator(2, timeout_s=60.0, printer=lines.append, bus=bus,
                             teacher_finished=lambda: finished["now"], grace_s=0.3)
    task = asyncio.create_task(op.run(install_signals=False))
    await asyncio.sleep(1.0)  # waits on purpose: it must not give up meanwhile
    assert not task.done(), "gave up before the teacher had finished"
    finished["now"] = True
    t0 = time.monotonic()
    code = await asyncio.wait_for(task, 10.0)  # well before its 60 s timeout
    # speed-independent: not before the grace period (a slow machine only adds)
    assert code == 1 and time.monotonic() - t0 >= 0.3
    assert lines and "the teacher has finished its demonstrations: 0 of 2 segmented" in lines[-1]


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_lfd_teach_films_the_person_and_the_robot(tmp_path, port) -> None:
    """``lfd teach --video`` writes the simulator's overview camera (the person across the
    table, the robot following) to an mp4 whose frames change as they move."""
    cv2 = pytest.importorskip("cv2")
    film = tmp_path / "film" / "teach.mp4"  # a directory that is not there yet
    r = subprocess.run([sys.executable, "-m", "lfd.cli", "teach", "--demos", "1", "--fast",
                        "--video", str(film), "--port", str(port)],
                       capture_output=True, text=True, timeout=380)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert f"filmed the teaching to {film}" in r.stdout
    assert film.stat().st_size > 10_000
    cap = cv2.VideoCapture(str(film))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    # 15 frames per sim second; the lead-in (4 s) and one demonstration last about 12 s.
    assert len(frames) >= 120, f"{len(frames)} frames"
    assert frames[0].shape[:2] == (360, 480)
    first, mid = (f.astype(np.int16) for f in (frames[0], frames[len(frames) // 2]))
    moved = np.abs(mid - first).max(axis=2) > 30
    assert moved.mean() > 0.002, "nothing moved between the first and the middle frame"
