"""The sequencer node over real Zenoh: fake executor, fake learner and a probe drive it
only by messages; every transition must show on task/status, in order."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np
import pytest

from protocol.arrays import NDArray
from protocol.cameras import matrix_to_quat, to_camera
from protocol.kinect import JOINT_INDEX, N_JOINTS
from protocol.messages import (
    Clock,
    Demonstration,
    ExecutorGoal,
    ExecutorResult,
    Fault,
    Header,
    ObjectDetection,
    ObjectDetections,
    SegmentEvent,
    SkeletonFrame,
    SkillModel,
    TaskCommand,
    TaskStatus,
    Trajectory,
)
from services.runtime import Node
from services.runtime.config import build
from statemachine.hsm import ACTION_FOR_STATE
from statemachine.node import SequencerConfig, SequencerNode, kinect_to_base
from tests.helpers import running, until

STEPS = list(ACTION_FOR_STATE)
STEP_ACTIONS = list(ACTION_FOR_STATE.values())
JOINTS = ["s0", "s1", "e0", "e1", "w0", "w1", "w2"]

# Head camera 1.6 m in front of the robot, looking back at it (-x), y down = -z.
CAM_POS = [1.6, -0.1, 0.5]
CAM_QUAT = [float(v) for v in matrix_to_quat(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))]
A = np.array([0.7, -0.2, 0.0])
B = np.array([0.7, 0.15, 0.0])
ON_B = B + [0.0, 0.0, 0.04]


# --------------------------------------------------------------------------- fakes


class Probe(Node):
    """Operator, perception stand-in and observer; holds liveliness tokens for others."""

    kind = "probe"
    inputs = ("task_status", "task_segment", "executor_goal")
    outputs = ("task_cmd", "objects", "skeleton_smoothed", "executor_result", "trajectory", "model")

    def __init__(self, bus: Any, tokens: tuple[str, ...] = ()) -> None:
        super().__init__(bus=bus)
        self.token_names = tokens
        self.statuses: list[TaskStatus] = []  # transitions only
        self.repeats: list[TaskStatus] = []
        self.startup: list[TaskStatus] = []  # the status published once at start
        self.segments: list[SegmentEvent] = []
        self.goals: list[ExecutorGoal] = []
        self.faults: list[Fault] = []
        self.stamps: list[float] = []  # monotonic arrival time of each transition

    async def setup(self) -> None:
        k = self.keys
        self.cmd = self.publisher(k.task_cmd)
        self.objects = self.publisher(k.objects)
        self.skeleton = self.publisher(k.skeleton_smoothed)
        self.result = self.publisher(k.executor_result)
        self.traj = self.publisher(k.trajectory)
        self.model = self.publisher(k.model("assembly"))
        self.clock = self.publisher(k.clock)
        self.subscribe(k.task_status, self._on_status)
        self.subscribe(k.task_segment, lambda key, m: self.segments.append(m))
        self.subscribe(k.executor_goal, lambda key, m: self.goals.append(m))
        self.subscribe(k.fault("sequencer"), lambda key, m: self.faults.append(m))
        live = self.session.liveliness()
        self.tokens = {n: live.declare_token(k.alive(n)) for n in self.token_names}

    def _on_status(self, key: str, s: TaskStatus) -> None:
        if s.detail.get("repeat"):
            self.repeats.append(s)
        elif s.trigger == "startup":
            self.startup.append(s)
        else:
            self.statuses.append(s)
            self.stamps.append(time.monotonic())

    def drop_token(self, name: str) -> None:
        self.tokens.pop(name).undeclare()

    def send(self, verb: str, skill: str = "assembly") -> None:
        self.cmd.put(TaskCommand(command=verb, skill=skill))  # type: ignore[arg-type]

    @property
    def states(self) -> list[str]:
        return [s.state for s in self.statuses]

    async def wait_state(self, state: str, timeout: float = 3.0, after: int = 0) -> TaskStatus:
        """The first transition into ``state`` at index >= ``after``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for s in self.statuses[after:]:
                if s.state == state:
                    return s
            await asyncio.sleep(0.01)
        raise AssertionError(f"never reached {state!r}; states: {self.states}")

    async def wait_goal(self, action: str, timeout: float = 3.0, after: int = 0) -> ExecutorGoal:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for g in self.goals[after:]:
                if g.action == action:
                    return g
            await asyncio.sleep(0.01)
        raise AssertionError(f"no {action!r} goal; goals: {[g.action for g in self.goals]}")


class FakeExecutor(Node):
    """Answers step goals: by script (action -> list of (success, cause) or None to
    withhold), otherwise with success. Standing goals (follow/stop/hold) get no answer."""

    kind = "fake_executor"
    inputs = ("executor_goal",)
    outputs = ("executor_result",)

    def __init__(self, bus: Any, script: dict[str, list[tuple[bool, str] | None]] | None = None):
        super().__init__(bus=bus)
        self.script = script or {}
        self.withheld: list[ExecutorGoal] = []

    async def setup(self) -> None:
        self.out = self.publisher(self.keys.executor_result)
        self.subscribe(self.keys.executor_goal, self.on_goal)

    def on_goal(self, key: str, goal: ExecutorGoal) -> None:
        if goal.action in ("follow", "stop") or (goal.action == "hold" and not goal.params):
            return
        plan = self.script.get(goal.action)
        outcome = plan.pop(0) if plan else (True, "")
        if outcome is None:
            self.withheld.append(goal)
        else:
            self.reply(goal, *outcome)

    def reply(self, goal: ExecutorGoal, success: bool = True, cause: str = "") -> None:
        self.out.put(ExecutorResult(goal_id=goal.goal_id, action=goal.action, success=success,
                                    cause=cause))


class FakeLearner(Node):
    """Stores (announces) every ended demo and answers a learn command with a trajectory."""

    kind = "fake_learner"
    inputs = ("task_segment", "task_cmd")
    outputs = ("trajectory", "demo")

    def __init__(self, bus: Any) -> None:
        super().__init__(bus=bus)
        self.commands: list[TaskCommand] = []

    async def setup(self) -> None:
        self.traj = self.publisher(self.keys.trajectory)
        self.subscribe(self.keys.task_segment, self.on_segment)
        self.subscribe(self.keys.task_cmd, self.on_cmd)

    def on_segment(self, key: str, ev: SegmentEvent) -> None:
        if ev.event == "end":
            self.publisher(self.keys.demo(ev.demo_id)).put(demo(ev.demo_id))

    def on_cmd(self, key: str, cmd: TaskCommand) -> None:
        self.commands.append(cmd)
        if cmd.command == "learn":
            self.traj.put(trajectory())


def demo(demo_id: str) -> Demonstration:
    return Demonstration(demo_id=demo_id, skill="assembly", arm="right", joint_names=JOINTS,
                         times=NDArray.of(np.linspace(0, 1, 5)),
                         positions=NDArray.of(np.zeros((5, 7))))


def trajectory(skill: str = "assembly") -> Trajectory:
    return Trajectory(skill=skill, arm="right", joint_names=JOINTS,
                      times=NDArray.of(np.linspace(0, 1, 5)), means=NDArray.of(np.zeros((5, 7))))


def model() -> SkillModel:
    return SkillModel(skill="assembly", variables=["t", *JOINTS], priors=NDArray.of(np.ones(1)),
                      means=NDArray.of(np.zeros((1, 8))),
                      covariances=NDArray.of(np.eye(8)[None]), n_states=1)


def detections(stamp: int, block: np.ndarray | None = A, target: np.ndarray = B) -> ObjectDetections:
    objs = [ObjectDetection(label="block_b", position=list(map(float, target)))]
    if block is not None:
        objs.append(ObjectDetection(label="block_a", position=list(map(float, block))))
    return ObjectDetections(header=Header(stamp_ns=stamp), camera="head_camera", objects=objs,
                            camera_position=CAM_POS, camera_orientation=CAM_QUAT)


def teach_frames() -> tuple[np.ndarray, np.ndarray]:
    """One demonstration in the base frame: hand (T,3) and block (T,3) positions."""
    def line(p: np.ndarray, q: np.ndarray, n: int) -> np.ndarray:
        return p + np.linspace(0, 1, n)[:, None] * (q - p)

    start, away = np.array([0.5, -0.5, 0.3]), np.array([0.5, 0.45, 0.3])
    reach = line(start, A, 15)
    dwell = np.repeat(A[None], 8, axis=0)
    carry = line(A, ON_B, 30)
    carry[:, 2] += 0.15 * np.sin(np.linspace(0, np.pi, 30))  # lift over, set down
    still = np.repeat(ON_B[None], 15, axis=0)
    leave = line(ON_B, away, 15)
    back = line(away, start, 10)
    hand = np.concatenate([reach, dwell, carry, still, leave, back])
    block = np.concatenate([np.repeat(A[None], 23, axis=0), carry, still,
                            np.repeat(ON_B[None], 15, axis=0), np.repeat(A[None], 10, axis=0)])
    return hand, block  # the block jumps back to A while the hand is away (the sim resets)


def skeleton(stamp: int, hand_base: np.ndarray) -> SkeletonFrame:
    """A Kinect-frame skeleton whose right hand is at ``hand_base``; other joints far away."""
    hand_k = to_camera(hand_base, np.array(CAM_POS), np.array(CAM_QUAT))[0] * [-1.0, -1.0, 1.0]
    pos = np.full((N_JOINTS, 3), 2.0)
    pos[JOINT_INDEX["HandRight"]] = hand_k
    return SkeletonFrame(header=Header(stamp_ns=stamp, frame_id="kinect"),
                         positions=NDArray.of(pos),
                         states=NDArray.of(np.full(N_JOINTS, 2, np.uint8)))


def cfg(**kw: Any) -> SequencerConfig:
    """A sequencer config from fields and section tables (``machine={...}``), as TOML has them."""
    kw.setdefault("required_nodes", ["executor"])
    return build(SequencerConfig, kw, source="test")


def assert_chained(statuses: list[TaskStatus]) -> None:
    """Each transition starts where the previous one ended."""
    for before, after in zip(statuses, statuses[1:], strict=False):
        assert after.previous == before.state, (before, after)



async def reproduce(probe: Probe, after: int = 0) -> None:
    probe.send("reproduce")
    await probe.wait_state("reproduce/pick/locate", after=after)


# --------------------------------------------------------------------------- pure parts


def test_kinect_to_base_inverts_the_camera_projection() -> None:
    p = np.array([[0.3, -0.4, 0.2], [1.0, 0.0, -0.1]])
    k = to_camera(p, np.array(CAM_POS), np.array(CAM_QUAT)) * [-1.0, -1.0, 1.0]
    np.testing.assert_allclose(kinect_to_base(k, CAM_POS, CAM_QUAT), p, atol=1e-12)


@pytest.mark.parametrize("bad", [
    {"machine": {"demos_to_learn": 0}}, {"machine": {"timeouts_s": {"reproduce/nowhere": 1.0}}},
    {"machine": {"timeouts_s": {"learn": -1.0}}}, {"hand_joint": "Tail"},
    {"segmenter": {"grasp_frames": 0}}, {"segmenter": {"release_distance_m": 0.01}},
    {"object_lost_s": 0.0}, {"skill": ""},
    {"watch_object_states": ["reproduce/place/transprot"]}, {"required_nodes": [""]},
    {"pairing": {"max_wait_s": -0.1}}, {"pairing": {"target_clear_m": 0.0}},
    {"pairing": {"max_object_age_s": -1.0}},
    # unknown: a threshold at its old, flat place, and one misspelt in its section
    {"grasp_distance_m": 0.1}, {"segmenter": {"grasp_distanc_m": 0.1}},
])
def test_config_is_validated(bad: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        cfg(**bad)


def test_a_section_must_be_its_config_class() -> None:
    with pytest.raises(ValueError, match="segmenter must be a SegmenterConfig"):
        SequencerConfig(segmenter={"grasp_frames": 1})  # type: ignore[arg-type]


def test_timeouts_merge_onto_the_defaults() -> None:
    mc = cfg(machine={"timeouts_s": {"reproduce/pick/locate": 2.0}}).machine
    assert mc.timeouts_s["reproduce/pick/locate"] == 2.0 and mc.timeouts_s["learn"] == 120.0


# --------------------------------------------------------------------------- over Zenoh


async def test_teach_learn_reproduce_done_from_skeleton_and_detections(bus) -> None:
    seq = SequencerNode(cfg(machine={"demos_to_learn": 2, "auto_reproduce": True}), bus)
    probe, executor, learner = Probe(bus, ("executor",)), FakeExecutor(bus), FakeLearner(bus)
    async with running(probe, executor, learner, seq):
        probe.send("teach")
        await probe.wait_state("teach/waiting")
        hand, block = teach_frames()
        stamp = 1_000_000_000
        for _ in range(2):
            for h, b in zip(hand, block, strict=True):
                stamp += 33_333_333
                probe.objects.put(detections(stamp, b))
                probe.skeleton.put(skeleton(stamp, h))
                await asyncio.sleep(0.01)
        await probe.wait_state("done", timeout=5)
        await asyncio.sleep(0.1)  # waits on purpose: a state after done would come meanwhile
    teach = ["teach/waiting", "teach/armed", "teach/recording", "teach/placed"]
    assert probe.states == [*teach, *teach[:3], "teach/placed", "learn", *STEPS, "done"]
    assert [s.trigger for s in probe.statuses[:4]] == ["teach", "object_seen", "segment_start",
                                                       "segment_end"]
    assert probe.statuses[8].trigger == "demo_stored" and probe.statuses[9].trigger == "learned"
    assert_chained(probe.statuses)
    progress = [s.progress for s in probe.statuses]
    assert progress == sorted(progress) and progress[-1] == 1.0
    # Two demos cut from the stream, each start/end pair under one id.
    ev = probe.segments
    assert [e.event for e in ev] == ["start", "end", "start", "end"]
    assert ev[0].demo_id == ev[1].demo_id != ev[2].demo_id == ev[3].demo_id
    assert all(e.reason in ("grasp", "placed") for e in ev)
    assert ev[0].start_stamp_ns < ev[1].end_stamp_ns and ev[1].thresholds["grasp_frames"] == 5
    # The learner was told to fit (teaching ended by itself) with both demos.
    learn = [c for c in learner.commands if c.command == "learn"]
    assert len(learn) == 1 and learn[0].header.source == "sequencer"
    assert learn[0].args["demo_ids"] == f"{ev[0].demo_id},{ev[2].demo_id}"
    assert [g.action for g in probe.goals] == ["follow", "stop", *STEP_ACTIONS]
    assert len({g.goal_id for g in probe.goals}) == len(probe.goals)


async def test_grasp_failure_retries_once_then_faults(bus) -> None:
    seq = SequencerNode(cfg(), bus)
    probe = Probe(bus, ("executor",))
    executor = FakeExecutor(bus, {"grasp": [(False, "grasp_failed")]})
    async with running(probe, executor, seq):
        probe.send("learn")
        await probe.wait_state("learn")
        probe.traj.put(trajectory(skill="other"))  # someone else's skill: ignored
        await asyncio.sleep(0.2)  # waits on purpose: a state change would come meanwhile
        assert probe.states[-1] == "learn"
        probe.model.put(model())
        await probe.wait_state("idle", after=1)
        await reproduce(probe)
        await probe.wait_state("done")
        run1 = probe.states[2:]
        # Second run: both grasps fail -> fault (the retry budget is per reproduction).
        executor.script["grasp"] = [(False, "grasp_failed"), (False, "grasp_failed")]
        probe.send("reset")
        n = len(probe.statuses)
        await probe.wait_state("idle", after=n)
        await reproduce(probe, after=n)
        fault = await probe.wait_state("fault", after=n)
        await probe.wait_goal("hold", after=len(probe.goals) - 1)
    assert probe.statuses[1].trigger == "learned" and probe.statuses[1].cause == "skillmodel_ready"
    retry = ["reproduce/pick/approach", "reproduce/pick/descend", "reproduce/pick/grasp"]
    assert run1 == [*STEPS[:4], *retry, *STEPS[4:], "done"]
    assert probe.statuses[2 + 4].trigger == "step_failed"
    assert probe.statuses[2 + 4].cause == "grasp_failed"
    grasps = [g for g in probe.goals if g.action == "grasp"]
    assert [g.params["attempt"] for g in grasps] == [1.0, 2.0, 1.0, 2.0]
    assert fault.cause == "grasp_failed" and fault.detail["fault_state"] == "reproduce/pick/grasp"
    assert_chained(probe.statuses)


async def test_executor_failure_faults_with_its_cause_and_foreign_results_are_ignored(bus) -> None:
    seq = SequencerNode(cfg(), bus)
    probe = Probe(bus, ("executor",))
    executor = FakeExecutor(bus, {"locate": [None], "insert": [(False, "force_limit")]})
    async with running(probe, executor, seq):
        await reproduce(probe)
        await probe.wait_goal("locate")
        probe.result.put(ExecutorResult(goal_id="other-goal", action="locate", success=True))
        await asyncio.sleep(0.3)  # waits on purpose: a state change would come meanwhile
        assert probe.states == ["reproduce/pick/locate"]
        executor.reply(executor.withheld[0])
        fault = await probe.wait_state("fault")
        hold = await probe.wait_goal("hold", after=len(STEPS[:8]))
        probe.send("reset")
        await probe.wait_state("idle", after=1)
    assert probe.states == [*STEPS[:8], "fault", "idle"]
    assert fault.cause == "force_limit" and fault.trigger == "step_failed"
    assert fault.detail["fault_state"] == "reproduce/insert/descend"
    assert fault.progress == pytest.approx(7 / 11)
    assert [g.action for g in probe.goals] == [*STEP_ACTIONS[:8], "hold"] and not hold.params
    assert_chained(probe.statuses)


async def test_pause_holds_and_resume_restarts_the_step(bus) -> None:
    seq = SequencerNode(cfg(), bus)
    probe = Probe(bus, ("executor",))
    executor = FakeExecutor(bus, {"transport": [None]})
    async with running(probe, executor, seq):
        await reproduce(probe)
        first = await probe.wait_goal("transport")
        probe.send("pause")
        paused = await probe.wait_state("paused")
        await probe.wait_goal("hold", after=6)
        # The probe saw the transport goal; the fake executor, another subscriber, may not yet.
        assert await until(lambda: executor.withheld)
        executor.reply(executor.withheld[0])  # the cancelled step's late result
        await asyncio.sleep(0.3)  # waits on purpose: a state change would come meanwhile
        assert probe.states[-1] == "paused"
        probe.send("resume")
        resumed = await probe.wait_state("reproduce/place/transport", after=6)
        await probe.wait_state("done")
    assert paused.previous == "reproduce/place/transport"
    assert paused.detail["paused_from"] == "reproduce/place/transport"
    assert paused.progress == pytest.approx(5 / 11)
    assert resumed.trigger == "resume"
    assert probe.states == [*STEPS[:6], "paused", *STEPS[5:], "done"]
    transports = [g for g in probe.goals if g.action == "transport"]
    assert len(transports) == 2 and transports[0].goal_id == first.goal_id != transports[1].goal_id
    assert [g.action for g in probe.goals] == [*STEP_ACTIONS[:6], "hold", *STEP_ACTIONS[5:]]
    assert_chained(probe.statuses)


async def test_abort_holds_the_robot_and_discards_the_demo_being_recorded(bus) -> None:
    seq = SequencerNode(cfg(), bus)
    probe = Probe(bus, ("executor",))
    executor = FakeExecutor(bus, {"descend": [None]})
    async with running(probe, executor, seq):
        probe.send("teach")
        await probe.wait_goal("follow")
        hand, block = teach_frames()
        for i in range(35):  # reach, grasp and start carrying
            stamp = (i + 1) * 33_333_333
            probe.objects.put(detections(stamp, block[i]))
            probe.skeleton.put(skeleton(stamp, hand[i]))
            await asyncio.sleep(0.01)
        await probe.wait_state("teach/recording")
        probe.send("abort")
        await probe.wait_state("fault")
        await probe.wait_goal("hold")
        probe.send("reproduce")  # refused in fault: a Fault names why, nothing moves
        for _ in range(100):
            if probe.faults:
                break
            await asyncio.sleep(0.01)
        probe.send("reset")
        await probe.wait_state("idle")
        await reproduce(probe)
        await probe.wait_goal("descend")
        probe.send("abort")
        fault = await probe.wait_state("fault", after=5)
        await probe.wait_goal("hold", after=3)
    teach = ["teach/waiting", "teach/armed", "teach/recording"]
    assert probe.states == [*teach, "fault", "idle", *STEPS[:3], "fault"]
    assert probe.statuses[3].cause == "aborted" and fault.cause == "aborted"
    assert fault.detail["fault_state"] == "reproduce/pick/descend"
    start, abort = probe.segments
    assert (start.event, abort.event, abort.reason) == ("start", "abort", "aborted")
    assert start.demo_id == abort.demo_id and abort.header.stamp_ns == 35 * 33_333_333
    assert probe.faults and probe.faults[0].code == "command_refused"
    assert "reproduce" in probe.faults[0].message
    assert [g.action for g in probe.goals] == ["follow", "hold", *STEP_ACTIONS[:3], "hold"]


async def test_follow_ended_by_the_deadman_is_asked_for_again_only_while_teaching(bus) -> None:
    seq = SequencerNode(cfg(), bus)
    probe = Probe(bus, ("executor",))
    executor = FakeExecutor(bus)
    async with running(probe, executor, seq):
        probe.send("teach")
        first = await probe.wait_goal("follow")
        executor.reply(first, False, "deadman: teach targets stale")
        second = await probe.wait_goal("follow", after=1)
        assert second.goal_id != first.goal_id
        executor.reply(first, False, "deadman: teach targets stale")  # an old goal's: ignored
        executor.reply(second, False, "target refused: non-finite")  # a refusal is not re-armed
        await asyncio.sleep(0.3)  # waits on purpose: a new follow goal would come meanwhile
        n = len(probe.goals)
        assert [g.action for g in probe.goals] == ["follow", "follow"]
        probe.send("abort")
        await probe.wait_state("fault")
        executor.reply(second, False, "deadman: teach targets stale")  # in fault: never
        await asyncio.sleep(0.3)  # waits on purpose: a new follow goal would come meanwhile
    assert all(g.action != "follow" for g in probe.goals[n:]), [g.action for g in probe.goals]


class ExecutorToken(Node):
    """Only an ``alive/executor`` token: an executor process coming and going."""

    kind = "executor"


async def test_a_restarted_executor_is_asked_to_follow_again_while_teaching(bus) -> None:
    seq = SequencerNode(cfg(), bus)
    probe = Probe(bus)  # no executor yet: it is the one that comes back
    async with running(probe, seq):
        probe.send("teach")
        await probe.wait_goal("follow")
        async with running(ExecutorToken(bus=bus)):  # the executor (re)appears
            again = await probe.wait_goal("follow", after=1)
        assert again.goal_id != probe.goals[0].goal_id
        assert [g.action for g in probe.goals] == ["follow", "follow"]


async def test_node_lost_during_reproduction_faults_on_the_token_going(bus) -> None:
    seq = SequencerNode(SequencerConfig(), bus)  # default: executor, perception, sim_bridge
    probe = Probe(bus, ("executor", "perception", "sim_bridge"))
    executor = FakeExecutor(bus, {"transport": [None]})
    async with running(probe, executor, seq):
        await reproduce(probe)
        await probe.wait_goal("transport")
        t0 = time.monotonic()
        probe.drop_token("executor")
        fault = await probe.wait_state("fault")
        lag = probe.stamps[-1] - t0
        await probe.wait_goal("hold")
        # Still gone: a new reproduction faults at once instead of waiting for a timeout.
        probe.send("reset")
        n = len(probe.statuses)
        await probe.wait_state("idle", after=n)
        await reproduce(probe, after=n)
        again = await probe.wait_state("fault", after=n)
    # The token's loss, not a step timeout, faults it (how soon is a wall-clock figure).
    print(f"\nnode lost: fault {lag:.2f} s after the token went")
    assert fault.cause == "node_lost:executor" and fault.trigger == "node_lost"
    assert fault.detail["fault_state"] == "reproduce/place/transport"
    assert again.cause == "node_lost:executor"
    assert probe.states == [*STEPS[:6], "fault", "idle", STEPS[0], "fault"]


async def test_step_timeout_in_wall_time_and_in_sim_time(bus) -> None:
    seq = SequencerNode(cfg(machine={"timeouts_s": {"reproduce/pick/locate": 0.3,
                                                     "reproduce/pick/approach": 2.0}}), bus)
    probe = Probe(bus, ("executor",))
    executor = FakeExecutor(bus, {"locate": [None], "approach": [None]})
    async with running(probe, executor, seq):
        await reproduce(probe)
        fault = await probe.wait_state("fault")
        # By the sequencer's stamps: arrival times add delivery delays to either end.
        wall = (probe.statuses[1].header.stamp_ns - probe.statuses[0].header.stamp_ns) * 1e-9
        probe.send("reset")
        await probe.wait_state("idle")
        executor.script["locate"] = [(True, "")]
        # A sim clock at 10x real time: 2 s of sim time pass in about 0.2 s.
        stop = asyncio.Event()

        sim_ns = [0]  # the sim time last put on the clock

        async def tick() -> None:
            while not stop.is_set():
                sim_ns[0] += 100_000_000
                probe.clock.put(Clock(header=Header(stamp_ns=sim_ns[0]), real_time_factor=10.0))
                await asyncio.sleep(0.01)

        ticker = asyncio.create_task(tick())
        assert await until(lambda: seq._clock is not None, 10)  # the sequencer has sim time
        await reproduce(probe, after=3)
        await probe.wait_state("reproduce/pick/approach", after=3)
        sim_approach = sim_ns[0]
        sim_fault = await probe.wait_state("fault", after=5)
        sim_s = (sim_ns[0] - sim_approach) * 1e-9
        stop.set()
        await ticker
    assert fault.cause == "timeout:reproduce/pick/locate" and fault.trigger == "timeout"
    # speed-independent: not before its 0.3 s (a slow machine only adds)
    assert wall >= 0.25, wall
    assert goal_timeout(probe.goals, "locate") == 0.3
    assert sim_fault.cause == "timeout:reproduce/pick/approach"
    # Counted in the ticks' sim time: 2 s of it, not the ~20 s that 2 s of wall time take.
    assert 2.0 <= sim_s < 10.0, f"the 2 s timeout fired after {sim_s:.1f} s of sim time"


def goal_timeout(goals: list[ExecutorGoal], action: str) -> float:
    return next(g.timeout_s for g in goals if g.action == action)


async def test_object_lost_during_transport_faults(bus) -> None:
    # Watched only where named (by default nowhere: the head camera loses the carried block).
    seq = SequencerNode(cfg(object_lost_s=0.2, watch_object_states=["reproduce/place/transport"]),
                        bus)
    probe = Probe(bus, ("executor",))
    executor = FakeExecutor(bus, {"transport": [None]})
    async with running(probe, executor, seq):
        show, stop = True, asyncio.Event()

        async def camera() -> None:
            stamp = 0
            while not stop.is_set():
                stamp += 50_000_000
                probe.objects.put(detections(stamp, A if show else None))
                await asyncio.sleep(0.02)

        cam = asyncio.create_task(camera())
        await reproduce(probe)
        await probe.wait_goal("transport")
        await asyncio.sleep(0.2)  # waits on purpose: as long as object_lost_s, no fault then
        assert probe.states[-1] == "reproduce/place/transport"  # block seen: all well
        show = False
        fault = await probe.wait_state("fault")
        stop.set()
        await cam
    assert fault.cause == "object_lost:block_a" and fault.trigger == "object_lost"
    assert probe.states == [*STEPS[:6], "fault"]


async def test_learner_failure_faults_with_its_message(bus) -> None:
    seq = SequencerNode(cfg(), bus)
    probe = Probe(bus)
    async with running(probe, seq):
        learner_faults = probe.publisher(probe.keys.fault("learner"))
        probe.send("learn")
        await probe.wait_state("learn")
        learner_faults.put(Fault(node="learner", code="demo_superseded", message="x"))  # not fatal
        await asyncio.sleep(0.2)  # waits on purpose: a state change would come meanwhile
        assert probe.states == ["learn"]
        learner_faults.put(Fault(node="learner", code="learn_failed", message="no demos"))
        fault = await probe.wait_state("fault")
    assert fault.trigger == "learn_failed" and fault.cause == "learn_failed: no demos"


async def test_status_is_repeated_for_late_joiners_and_bad_commands_are_refused(bus) -> None:
    seq = SequencerNode(cfg(status_period_s=0.3), bus)
    early = Probe(bus)
    async with running(early, seq):
        late = Probe(bus)
        async with running(late, settle_s=0.1):
            # running() waits only for routes among its own nodes: also wait for late -> seq.
            await until(lambda: bool(late.repeats) and late.cmd.matched)
            late.send("resume")  # nothing to resume in idle
            for _ in range(100):
                if late.faults:
                    break
                await asyncio.sleep(0.01)
            late.send("teach", skill="juggling")
            # Wait for the refusal rather than a fixed 0.2 s: it may still be in flight.
            await until(lambda: len(late.faults) >= 2)
            await asyncio.sleep(0.2)  # waits on purpose: a third fault would come meanwhile
    assert late.repeats and late.repeats[0].state == "idle"
    assert late.repeats[0].trigger == "startup"
    assert [f.code for f in late.faults] == ["command_refused", "command_refused"]
    assert "juggling" in late.faults[1].message
    assert [s.state for s in early.startup] in ([], ["idle"])  # if routes were up in time
    assert early.statuses == late.statuses == []
