"""The TP skill over real Zenoh: a learner with skill_kind = "tp" learns from stored
demonstrations, ships the demonstrated range with its trajectory, and answers the executor's
reproduce query (BusRobot.reproduce_skill) for a new layout; a bad request gets a reply
saying what was wrong; a restarted learner serves the stored TP model."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import pytest

from protocol.messages import TaskCommand, Trajectory
from services.executor import skill_plan
from services.executor.node import ExecutorConfig, ExecutorNode
from services.learner.node import LearnerConfig, LearnerNode
from services.learner.store import DemoStore
from services.runtime import Node
from tests.helpers import running
from tests.unit.test_tp_skill import BUMP, LAYOUTS, bump_demos


class Probe(Node):
    kind = "probe"
    inputs = ("trajectory",)
    outputs = ("task_cmd",)

    async def setup(self) -> None:
        self.cmd = self.publisher(self.keys.task_cmd)
        self.trajectories = self.subscribe(self.keys.trajectory, delivery="fifo")
        self.faults = self.subscribe(self.keys.fault("learner"), delivery="fifo")


async def test_learner_answers_reproduce_queries_for_its_tp_model(bus, tmp_path: Path) -> None:
    data = tmp_path / "store"
    store = DemoStore(data)
    for demo in bump_demos():
        store.save_demo(demo)
    learner = LearnerNode(LearnerConfig(data_dir=str(data), skill_kind="tp"), bus)
    executor = ExecutorNode(ExecutorConfig(), bus)
    probe = Probe(bus=bus)
    grasp, place = np.array([0.66, -0.22, 0.0]), np.array([0.66, -0.42, 0.0])
    params = skill_plan.layout_parameters(grasp, place, -math.pi / 2)
    async with running(learner, executor, probe):
        probe.cmd.put(TaskCommand(command="learn", skill="assembly"))
        _, traj = await asyncio.wait_for(probe.trajectories.get(), 30.0)
        # The joint skill as before, now with the range the demonstrations covered.
        assert traj.joint_names == list(learner.joints)
        assert traj.demo_range is not None and traj.demo_range.n_demos == len(LAYOUTS)
        spans = [np.hypot(*np.subtract(p, g)[:2]) for g, p in LAYOUTS]
        assert traj.demo_range.distance_min_m == pytest.approx(min(spans), abs=0.01)
        assert "tp_fit_ms" in learner.last_fit
        assert DemoStore(data).list_tp_models() == ["assembly"]

        reply = await executor.robot.reproduce_skill("assembly", params, 5.0)
        assert reply is not None and reply.ok, reply
        times, points = skill_plan.reply_path(reply, "right")
        assert len(times) == learner.config.n_points
        assert times[-1] == pytest.approx(traj.times.numpy()[-1])  # the demos' duration
        assert np.linalg.norm(points[0] - grasp) < 0.01
        assert np.linalg.norm(points[-1] - place) < 0.01
        assert points[len(points) // 2, 2] > 0.8 * BUMP  # over the demonstrated bump
        assert reply.path is not None and reply.path.demo_range == traj.demo_range

        bad = await executor.robot.reproduce_skill("assembly", "grasp=0.66,-0.22;place=0,0,0",
                                                   5.0)
        assert bad is not None and not bad.ok
        assert "bad reproduce request" in bad.reason and "grasp must be three" in bad.reason
        unknown = await executor.robot.reproduce_skill("other", params, 5.0)
        assert unknown is not None and not unknown.ok and "no TP model" in unknown.reason
    # A restarted learner (even one fitting joint skills only) serves the stored TP model.
    again = LearnerNode(LearnerConfig(data_dir=str(data)), bus)
    executor = ExecutorNode(ExecutorConfig(), bus)
    async with running(again, executor):
        reply = await executor.robot.reproduce_skill("assembly", params, 5.0)
        assert reply is not None and reply.ok, reply
        assert np.linalg.norm(skill_plan.reply_path(reply, "right")[1][-1] - place) < 0.01



async def test_the_trajectory_carries_the_least_clearance_the_demos_kept(bus, tmp_path: Path
                                                                          ) -> None:
    """Each demo's clearance over an obstacle (from its segment) rides on its lineage; the
    trajectory ships the least of those that passed over one, and so does the stored model
    a restarted learner replays."""
    data = tmp_path / "store"
    store = DemoStore(data)
    for demo, clearance in zip(bump_demos(), (0.052, None, 0.031, 0.044), strict=False):
        demo.lineage.obstacle_clearance_m = clearance
        store.save_demo(demo)

    async def trajectory_after(command: str) -> Trajectory:
        """The trajectory a fresh learner on the store publishes after ``command``."""
        learner, probe = LearnerNode(LearnerConfig(data_dir=str(data)), bus), Probe(bus=bus)
        async with running(learner, probe):
            probe.cmd.put(TaskCommand(command=command, skill="assembly"))
            return (await asyncio.wait_for(probe.trajectories.get(), 30.0))[1]

    assert (await trajectory_after("learn")).demo_clearance_m == pytest.approx(0.031)
    model = DemoStore(data).load_model("assembly")
    assert float(model.lineage["demo_clearance_m"]) == pytest.approx(0.031)
    # A restarted learner replays the stored model with it.
    assert (await trajectory_after("reproduce")).demo_clearance_m == pytest.approx(0.031)


class HostileLearner(Node):
    """Answers each reproduce query with a payload that is not a SkillReproduction."""

    kind = "hostile_learner"
    outputs = ("reproduce",)
    PAYLOADS = (b"\x00\xff garbage", b"\x81\xa2ok\xc3",  # random bytes; a map, not the type
                b"\x81\xa4path" + b"\x91" * 10_000 + b"\xc0")  # deep nesting

    async def setup(self) -> None:
        self.served = 0

        def serve(query) -> None:  # one payload a query: Zenoh keeps the latest reply per key
            query.reply(str(query.key_expr), self.PAYLOADS[self.served % len(self.PAYLOADS)])
            self.served += 1

        self._declared.append(self.session.declare_queryable(
            self.keys.pattern("reproduce"), serve))


async def test_hostile_reproduce_replies_are_counted_and_never_used(bus) -> None:
    """The storm in tests/reliability/test_hostile.py publishes on the keys nodes subscribe
    to; the executor reads learner/reproduce/* only as replies to its own query, so hostile
    replies are tested here: each is counted as a bad payload, none becomes a reply, and
    the transport would say "no reply" (skill_plan.reply_path on None)."""
    executor = ExecutorNode(ExecutorConfig(), bus)
    hostile = HostileLearner(bus=bus)
    params = skill_plan.layout_parameters(np.array([0.66, -0.22, 0.0]),
                                          np.array([0.66, -0.42, 0.0]), -math.pi / 2)
    async with running(executor, hostile):
        key = executor.keys.reproduce("assembly")
        for _ in HostileLearner.PAYLOADS:
            reply = await executor.robot.reproduce_skill("assembly", params, 3.0)
            assert reply is None
            assert isinstance(skill_plan.reply_path(reply, "right"), str)
        counted = executor.counters.decode_errors
        assert counted.get(executor.counters.counted(key), 0) == len(HostileLearner.PAYLOADS), \
            counted
