"""The learner node over real Zenoh: segment events and mapped targets in; stored demos,
a SkillModel and a Trajectory out; refusals as Faults; a restart serves the store again."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from protocol.arrays import NDArray
from protocol.baxter import arm_joint_names
from protocol.messages import Header, MappedJoints, SegmentEvent, TaskCommand
from services.learner import metrics
from services.learner.node import LearnerConfig, LearnerNode
from services.learner.resample import DemoArrays, resample
from services.runtime import BusConfig, Node
from services.runtime.config import build
from tests.helpers import free_port, running

DT_NS = 33_333_333  # 30 Hz
NAMES = list(arm_joint_names("right"))
MODELLED = NAMES[:4]
MARKER = 1.5  # right_s0 of frames outside a demo: must never end up in one
THRESHOLDS = {"grasp_distance_m": 0.08, "grasp_frames": 5.0}


class Probe(Node):
    kind = "probe"
    inputs = ("demo", "model", "trajectory")
    outputs = ("mapped", "task_segment", "task_cmd")

    async def setup(self) -> None:
        self.mapped = self.publisher(self.keys.mapped("right"))
        self.segment = self.publisher(self.keys.task_segment)
        self.cmd = self.publisher(self.keys.task_cmd)
        self.demos = self.subscribe(self.keys.pattern("demo"), delivery="fifo")
        self.models = self.subscribe(self.keys.pattern("model"), delivery="fifo")
        self.trajectories = self.subscribe(self.keys.trajectory, delivery="fifo")
        self.faults = self.subscribe(self.keys.fault("learner"), delivery="fifo")


def curve(k: int, n: int) -> np.ndarray:
    """Demo k: a smooth reach of n frames over the 7 joints (wrist fixed), varied per k."""
    u = np.linspace(0.0, 1.0, n)
    s = np.sin(np.pi * u)
    q = np.zeros((n, 7))
    q[:, 0] = -0.3 + 0.6 * (3 * u**2 - 2 * u**3) + 0.03 * (k - 1) * s
    q[:, 1] = -0.5 + 0.3 * s + 0.02 * (k - 1)
    q[:, 2] = 0.1 * u + 0.01 * k
    q[:, 3] = 1.2 - 0.5 * s**2
    q[:, 4:] = (0.0, 1.0, 0.0)
    return q


def frame(stamp: int, q: np.ndarray, ok: bool = True) -> MappedJoints:
    return MappedJoints(header=Header(stamp_ns=stamp), arm="right", names=NAMES if ok else [],
                        positions=NDArray.of(q if ok else np.empty(0)), ok=ok,
                        reason="" if ok else "degenerate", hand_position=[0.5, -0.2, 1.8])


async def teach(probe: Probe, demo_id: str, q: np.ndarray, t0: int,
                gaps: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Publish 20 still frames, the demo (start reported 5 frames late), 5 frames after it
    and the end event, like the mapper and segmenter would. Returns the frames the demo
    should hold: times (s from its first sample) and the 7 joint positions."""
    rest = q[0].copy()
    rest[0] = MARKER
    stamps = t0 + DT_NS * np.arange(len(q))
    for i in range(20):
        probe.mapped.put(frame(t0 - (20 - i) * DT_NS, rest))
    for i, (stamp, row) in enumerate(zip(stamps, q, strict=True)):
        probe.mapped.put(frame(int(stamp), row, ok=i not in gaps))
        if i == min(5, len(q) - 1):
            probe.segment.put(SegmentEvent(event="start", demo_id=demo_id,
                                           start_stamp_ns=int(stamps[0]), thresholds=THRESHOLDS))
        await asyncio.sleep(0.002)
    for i in range(5):
        probe.mapped.put(frame(int(stamps[-1]) + (i + 1) * DT_NS, rest))
    probe.segment.put(SegmentEvent(event="end", demo_id=demo_id, reason="placed",
                                   start_stamp_ns=int(stamps[0]), end_stamp_ns=int(stamps[-1]),
                                   thresholds=THRESHOLDS))
    keep = np.array([i not in gaps for i in range(len(q))])
    return (stamps[keep] - stamps[0]) * 1e-9, q[keep]


async def next_msg(inbox, timeout: float = 5.0):
    return (await asyncio.wait_for(inbox.get(), timeout))[1]


def stored_files(data: Path) -> list[str]:
    return sorted(p.name for p in (data / "demos").glob("*.msgpack"))


def test_config_validates_and_names_joints() -> None:
    assert LearnerConfig(arm="left").joint_names() == ("left_s0", "left_s1", "left_e0", "left_e1")
    cfg = build(LearnerConfig, {}, {"joints": "s0,right_e1", "fit_after_n_demos": "3"})
    assert cfg.joint_names() == ("right_s0", "right_e1") and cfg.fit_after_n_demos == 3
    for bad in ({"joints": ["w9"]}, {"joints": ["s0", "right_s0"]}, {"arm": "middle"},
                {"skill": "../x"}, {"n_points": 1}, {"duration_s": -1.0}):
        with pytest.raises(ValueError):
            LearnerConfig(**bad)


async def test_learner_records_learns_serves_and_survives_restart(bus, tmp_path: Path) -> None:
    data = tmp_path / "store"
    learner = LearnerNode(LearnerConfig(data_dir=str(data), seed=3), bus)
    probe = Probe(bus=bus)
    sent: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    async with running(learner, probe):
        # Bad payloads on every input are counted, never fatal.
        for key in (probe.keys.task_segment, probe.keys.task_cmd, probe.keys.mapped("right")):
            probe.session.put(key, b"\x00garbage")
        t0 = 10**12
        for k, n in enumerate((60, 66, 72)):
            demo_id = f"demo-{k + 1}"
            sent[demo_id] = await teach(probe, demo_id, curve(k, n), t0, gaps=(30, 31) if k else ())
            demo = await next_msg(probe.demos)
            # Cut exactly at the segment stamps: no still frames before or after.
            assert demo.demo_id == demo_id and demo.joint_names == MODELLED
            np.testing.assert_allclose(demo.times.numpy(), sent[demo_id][0], atol=1e-9)
            np.testing.assert_allclose(demo.positions.numpy(), sent[demo_id][1][:, :4], atol=1e-12)
            assert demo.hand_track is not None
            assert demo.hand_track.shape == [demo.times.shape[0], 3]
            assert demo.lineage.segment_start_ns == t0 and demo.lineage.segmentation == THRESHOLDS
            t0 += 10 * 10**9
        assert stored_files(data) == ["demo-1.msgpack", "demo-2.msgpack", "demo-3.msgpack"]
        assert sorted(learner.counters.decode_errors.values()) == [1, 1, 1]

        probe.cmd.put(TaskCommand(command="learn"))
        model = await next_msg(probe.models, 15)
        traj = await next_msg(probe.trajectories, 5)
        assert model.skill == "assembly" and model.n_states == 5
        assert model.variables == ["t", *MODELLED] and sorted(model.demo_ids) == sorted(sent)
        assert (data / "models" / "assembly.msgpack").is_file()
        assert traj.joint_names == MODELLED and traj.covariances is not None
        durations = [t[-1] for t, _ in sent.values()]
        assert abs(traj.times.numpy()[-1] - np.mean(durations)) < 1e-9
        # The regenerated mean follows the demos: M1 close to that of their pointwise mean.
        on_grid = np.stack([resample(DemoArrays(i, t, q[:, :4], tuple(MODELLED)), 100)[:, 1:]
                            for i, (t, q) in sent.items()])
        m1 = metrics.m1(traj.means.numpy(), on_grid)
        m1_floor = metrics.m1(on_grid.mean(axis=0), on_grid)
        print(f"fit {learner.last_fit['fit_ms']:.1f} ms, M1 {m1:.4f} rad "
              f"(pointwise mean of the demos: {m1_floor:.4f} rad)")
        # 5 states (the thesis' default) bend a little off the pointwise mean.
        assert m1 < 0.03 and np.abs(traj.means.numpy() - on_grid.mean(axis=0)).max() < 0.05
        var = np.diagonal(traj.covariances.numpy(), axis1=1, axis2=2)
        assert np.all(var > 0)

        # Queryables: every demo, one demo, the model.
        replies = await probe.query(probe.keys.pattern("demo"))
        assert sorted(k.rsplit("/", 1)[1] for k, _ in replies) == sorted(sent)
        one = await probe.query(probe.keys.demo("demo-2"))
        assert len(one) == 1
        np.testing.assert_allclose(one[0][1].positions.numpy(), sent["demo-2"][1][:, :4])
        assert [k for k, _ in await probe.query(probe.keys.pattern("model"))] == [
            probe.keys.model("assembly")]

        # A too-short demo is refused with a Fault; an end without a start too; nothing is lost.
        await teach(probe, "short", curve(0, 3), t0)
        fault = await next_msg(probe.faults)
        assert fault.code == "demo_refused" and "only 3 samples" in fault.message
        probe.segment.put(SegmentEvent(event="end", demo_id="ghost", end_stamp_ns=t0))
        assert (await next_msg(probe.faults)).code == "end_without_start"
        assert "end_without_start" in learner.health().last_error
        # An aborted recording is dropped: its late end finds nothing.
        t1 = t0 + 5 * 10**9
        probe.segment.put(SegmentEvent(event="start", demo_id="dropped", start_stamp_ns=t1))
        for i, row in enumerate(curve(0, 10)):
            probe.mapped.put(frame(t1 + i * DT_NS, row))
        probe.segment.put(SegmentEvent(event="abort", demo_id="dropped", reason="lost_tracking"))
        probe.segment.put(SegmentEvent(event="end", demo_id="dropped", start_stamp_ns=t1,
                                       end_stamp_ns=t1 + 9 * DT_NS))
        assert (await next_msg(probe.faults)).code == "end_without_start"
        probe.cmd.put(TaskCommand(command="learn", skill="nothing-taught"))
        assert (await next_msg(probe.faults)).code == "learn_failed"
        assert stored_files(data) == ["demo-1.msgpack", "demo-2.msgpack", "demo-3.msgpack"]
        assert len(await probe.query(probe.keys.pattern("demo"))) == 3

    # Restart on the same store (a fresh port: no waiting for the old one to be released).
    bus2 = BusConfig(port=free_port())
    learner2 = LearnerNode(LearnerConfig(data_dir=str(data), fit_after_n_demos=4, plot=True), bus2)
    probe2 = Probe(bus=bus2)
    async with running(learner2, probe2):
        replies = dict(await probe2.query(probe2.keys.pattern("demo")))
        assert sorted(replies) == [probe2.keys.demo(i) for i in sorted(sent)]
        for demo_id, (_, q) in sent.items():
            np.testing.assert_allclose(replies[probe2.keys.demo(demo_id)].positions.numpy(),
                                       q[:, :4])
        (_, served), = await probe2.query(probe2.keys.model("assembly"))
        np.testing.assert_array_equal(served.means.numpy(), model.means.numpy())
        # A reproduce command replays the stored model's trajectory (no refit): the same one.
        probe2.cmd.put(TaskCommand(command="reproduce"))
        replayed = await next_msg(probe2.trajectories, 5)
        np.testing.assert_allclose(replayed.means.numpy(), traj.means.numpy(), atol=1e-12)
        np.testing.assert_allclose(replayed.times.numpy(), traj.times.numpy(), atol=1e-12)
        assert replayed.joint_names == traj.joint_names
        # A reused id does not overwrite; the 4th stored demo triggers a fit on its own.
        await teach(probe2, "demo-1", curve(1, 63), 5 * 10**12)
        assert (await next_msg(probe2.demos)).demo_id == "demo-1-2"
        refit = await next_msg(probe2.models, 15)
        assert len(refit.demo_ids) == 4
        await next_msg(probe2.trajectories, 5)
        assert (data / "plots" / "assembly.png").stat().st_size > 0
        assert len(stored_files(data)) == 4
