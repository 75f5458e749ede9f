"""The task state machine: every path of DESIGN.md §6, driven only by events."""

from __future__ import annotations

import asyncio

import pytest

from statemachine import hsm
from statemachine.hsm import (
    ACTION_FOR_STATE,
    ALL_STATES,
    LEAF_STATES,
    TRANSITIONS,
    MachineConfig,
    ReentrantTrigger,
    StaleEvent,
    TaskMachine,
    TriggerRefused,
    timeout_for,
)

STEPS = [
    "reproduce/pick/locate", "reproduce/pick/approach", "reproduce/pick/descend",
    "reproduce/pick/grasp", "reproduce/pick/lift", "reproduce/place/transport",
    "reproduce/place/align", "reproduce/insert/descend", "reproduce/insert/seated",
    "reproduce/release", "reproduce/retreat",
]


class Recorder:
    """A listener that keeps every (state, previous, trigger, cause)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str, str, str]] = []

    async def __call__(self, state: str, previous: str, trigger: str, cause: str) -> None:
        await asyncio.sleep(0)  # a real listener publishes; make sure awaiting works
        self.calls.append((state, previous, trigger, cause))

    @property
    def states(self) -> list[str]:
        return [c[0] for c in self.calls]


@pytest.fixture
def rec() -> Recorder:
    return Recorder()


@pytest.fixture
def m(rec: Recorder) -> TaskMachine:
    return TaskMachine(rec)


async def teach_one(m: TaskMachine, demo_id: str) -> None:
    await m.object_seen("red")
    await m.segment("start", "grasp")
    await m.segment("end", "placed")
    await m.demo_stored(demo_id)


async def to_step(m: TaskMachine, state: str) -> None:
    """From idle, reproduce and succeed steps until ``state`` is current."""
    await m.reproduce()
    while m.state != state:
        assert m.state in STEPS, m.state
        await m.step_done(True, token=m.token)


# --------------------------------------------------------------------------- the declared data


def test_table_only_names_declared_states() -> None:
    for trigger, src, dest, _ in TRANSITIONS:
        assert src in ALL_STATES, (trigger, src)
        assert dest is None or dest == hsm.HISTORY or dest in LEAF_STATES, (trigger, dest)


def test_every_step_has_one_executor_action() -> None:
    assert set(ACTION_FOR_STATE) == set(STEPS)
    actions = set(ACTION_FOR_STATE.values())
    assert {"locate", "approach", "descend", "grasp", "lift", "transport", "align", "insert",
            "release", "retreat"} <= actions


def test_separator_is_slash_and_local_to_this_machine() -> None:
    from transitions.extensions.nesting import NestedState
    m = TaskMachine()
    assert m._machine.state_cls.separator == "/"
    assert NestedState.separator == "_"  # we did not patch the library for everyone
    assert m.state == "idle"


def test_standing_actions() -> None:
    assert hsm.standing_action_for("teach/recording") == "follow"
    assert hsm.standing_action_for("paused") == "hold"
    assert hsm.standing_action_for("fault") == "hold"
    assert hsm.standing_action_for("reproduce/pick/grasp") is None  # a step action instead
    assert hsm.standing_action_for("idle") is None


def test_timeout_helper_is_most_specific_prefix() -> None:
    assert timeout_for("reproduce/pick/locate") == 10.0
    assert timeout_for("reproduce/place/transport") == 30.0  # from "reproduce"
    assert timeout_for("teach/waiting") is None
    assert timeout_for("idle") is None
    assert timeout_for("reproduce/pick/grasp", {"reproduce/pick": 7.0}) == 7.0


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="unknown state"):
        MachineConfig(timeouts_s={"reproduce/pick/grab": 3.0})
    with pytest.raises(ValueError, match="positive"):
        MachineConfig(timeouts_s={"learn": 0})
    with pytest.raises(ValueError):
        MachineConfig(demos_to_learn=0)
    with pytest.raises(ValueError):
        MachineConfig(grasp_retries=-1)


# --------------------------------------------------------------------------- the happy path


async def test_full_teach_learn_reproduce_done(m: TaskMachine, rec: Recorder) -> None:
    await m.teach()
    assert m.state == "teach/waiting"
    await teach_one(m, "d1")
    assert m.state == "teach/waiting"  # 1 of 3 demos: wait for the next
    await teach_one(m, "d2")
    assert m.state == "teach/waiting"
    await m.object_seen()
    assert m.state == "teach/armed"
    await m.segment("start")
    assert m.state == "teach/recording"
    await m.segment("end")
    assert m.state == "teach/placed"
    await m.demo_stored("d3")
    assert m.state == "learn"  # the third stored demo starts learning
    assert m.demo_ids == ["d1", "d2", "d3"]
    await m.learned()
    assert m.state == "idle"  # never starts moving unasked
    await m.reproduce()
    seen = []
    while m.state != "done":
        req = m.action
        assert req is not None and req.state == m.state
        assert req.action == ACTION_FOR_STATE[m.state]
        assert req.timeout_s == timeout_for(m.state)
        seen.append(m.state)
        await m.step_done(True, token=req.token)
    assert seen == STEPS
    assert m.action is None
    assert rec.states[-1] == "done"
    assert rec.calls[-1] == ("done", "reproduce/retreat", "step_succeeded", "ok")


async def test_auto_reproduce_goes_straight_from_learn(rec: Recorder) -> None:
    m = TaskMachine(rec, MachineConfig(demos_to_learn=1, auto_reproduce=True))
    await m.teach()
    await teach_one(m, "only")
    assert m.state == "learn"
    await m.learned()
    assert m.state == "reproduce/pick/locate"
    assert m.action is not None and m.action.action == "locate"


async def test_learn_early_and_learn_failure(m: TaskMachine) -> None:
    await m.teach()
    await m.learn()
    assert m.state == "learn"
    await m.learned(success=False, cause="too_few_demos")
    assert m.state == "fault"
    assert m.fault_cause == "too_few_demos"
    assert m.fault_state == "learn"


async def test_segment_abort_discards_the_demo(m: TaskMachine) -> None:
    await m.teach()
    await m.object_seen()
    await m.segment("start")
    await m.segment("abort", "lost_tracking")
    assert m.state == "teach/waiting"
    assert m.demo_ids == []


async def test_object_lost_while_armed_disarms(m: TaskMachine) -> None:
    await m.teach()
    await m.object_seen()
    await m.object_lost()
    assert m.state == "teach/waiting"


# --------------------------------------------------------------------------- failures


async def test_object_lost_during_transport_faults_with_cause(m: TaskMachine,
                                                              rec: Recorder) -> None:
    await to_step(m, "reproduce/place/transport")
    out = await m.object_lost("red")
    assert out is not None
    assert m.state == "fault"
    assert m.fault_cause == "object_lost:red"
    assert m.fault_state == "reproduce/place/transport"
    assert rec.calls[-1] == ("fault", "reproduce/place/transport", "object_lost", "object_lost:red")
    assert m.action is None


async def test_object_lost_after_release_is_harmless(m: TaskMachine, rec: Recorder) -> None:
    await to_step(m, "reproduce/release")
    n = len(rec.calls)
    await m.object_lost()
    assert m.state == "reproduce/release"  # a deeper row beats the parent's -> fault
    assert rec.calls[n:] == [("reproduce/release", "reproduce/release", "object_lost",
                              "object_lost")]


async def test_grasp_failure_then_retry_succeeds(m: TaskMachine, rec: Recorder) -> None:
    await to_step(m, "reproduce/pick/grasp")
    assert m.action is not None and m.action.attempt == 1
    await m.step_done(False, "grasp_failed", token=m.token)
    assert m.state == "reproduce/pick/approach"  # back up, from above
    assert rec.calls[-1] == ("reproduce/pick/approach", "reproduce/pick/grasp", "step_failed",
                             "grasp_failed")
    assert m.action is not None and m.action.attempt == 2
    await m.step_done(True, token=m.token)
    await m.step_done(True, token=m.token)
    assert m.state == "reproduce/pick/grasp"
    await m.step_done(True, token=m.token)
    assert m.state == "reproduce/pick/lift"


async def test_grasp_failure_twice_faults(m: TaskMachine) -> None:
    await to_step(m, "reproduce/pick/grasp")
    await m.step_done(False, "grasp_failed")
    await m.step_done(True)
    await m.step_done(True)
    assert m.state == "reproduce/pick/grasp"
    await m.step_done(False, "grasp_failed")
    assert m.state == "fault"
    assert m.fault_cause == "grasp_failed"


async def test_retry_budget_is_per_reproduction(m: TaskMachine) -> None:
    await to_step(m, "reproduce/pick/grasp")
    await m.step_done(False, "grasp_failed")
    await m.step_done(True)
    await m.step_done(True)
    while m.state != "done":
        await m.step_done(True)
    await to_step(m, "reproduce/pick/grasp")
    await m.step_done(False, "grasp_failed")  # a fresh run gets its retry again
    assert m.state == "reproduce/pick/approach"


async def test_other_grasp_failures_do_not_retry(m: TaskMachine) -> None:
    await to_step(m, "reproduce/pick/grasp")
    await m.step_done(False, "unreachable")
    assert m.state == "fault"
    assert m.fault_cause == "unreachable"


@pytest.mark.parametrize("state,cause", [
    ("reproduce/pick/locate", "object_not_found"),
    ("reproduce/pick/approach", "unreachable"),
    ("reproduce/insert/descend", "force_limit"),
    ("reproduce/place/align", ""),
])
async def test_step_failure_faults_with_cause(m: TaskMachine, rec: Recorder, state: str,
                                              cause: str) -> None:
    await to_step(m, state)
    await m.step_done(False, cause)
    assert m.state == "fault"
    want = cause or "step_failed"
    assert m.fault_cause == want
    assert rec.calls[-1] == ("fault", state, "step_failed", want)


async def test_force_abort_during_insert_faults(m: TaskMachine) -> None:
    await to_step(m, "reproduce/insert/descend")
    assert m.action is not None and m.action.action == "insert"
    await m.step_done(False, "force_limit", token=m.token)
    assert m.state == "fault"
    assert m.fault_cause == "force_limit"
    assert m.fault_state == "reproduce/insert/descend"


async def test_operator_abort_faults(m: TaskMachine, rec: Recorder) -> None:
    await to_step(m, "reproduce/place/align")
    await m.command("abort")
    assert m.state == "fault"
    assert rec.calls[-1] == ("fault", "reproduce/place/align", "abort", "aborted")


async def test_timeout_faults(m: TaskMachine, rec: Recorder) -> None:
    await to_step(m, "reproduce/pick/approach")
    await m.timeout(token=m.token)
    assert m.state == "fault"
    assert m.fault_cause == "timeout:reproduce/pick/approach"
    assert rec.calls[-1][2:] == ("timeout", "timeout:reproduce/pick/approach")


async def test_stale_timeout_and_result_are_refused(m: TaskMachine, rec: Recorder) -> None:
    await to_step(m, "reproduce/pick/approach")
    old = m.token
    await m.step_done(True, token=old)
    assert m.state == "reproduce/pick/descend"
    n = len(rec.calls)
    with pytest.raises(StaleEvent, match="stale"):
        await m.timeout(token=old)  # the approach timer fired just too late
    with pytest.raises(StaleEvent):
        await m.step_done(True, token=old)  # a duplicated result
    assert m.state == "reproduce/pick/descend"
    assert len(rec.calls) == n


async def test_recording_timeout_discards_demo(m: TaskMachine) -> None:
    await m.teach()
    await m.segment("start")
    await m.timeout()
    assert m.state == "teach/waiting"


@pytest.mark.parametrize("state", ["teach/recording", "learn", "reproduce/insert/seated",
                                   "paused"])
async def test_node_lost_faults(m: TaskMachine, rec: Recorder, state: str) -> None:
    if state == "teach/recording":
        await m.teach()
        await m.segment("start")
    elif state == "learn":
        await m.learn()
    elif state == "paused":
        await to_step(m, "reproduce/pick/lift")
        await m.pause()
    else:
        await to_step(m, state)
    await m.node_lost("executor")
    assert m.state == "fault"
    assert m.fault_cause == "node_lost:executor"
    assert rec.calls[-1][2:] == ("node_lost", "node_lost:executor")


async def test_node_lost_in_idle_is_only_a_report(m: TaskMachine, rec: Recorder) -> None:
    assert await m.node_lost("recorder") is None
    assert m.state == "idle"
    assert rec.calls == []


async def test_reset_from_fault_returns_to_idle(m: TaskMachine, rec: Recorder) -> None:
    await to_step(m, "reproduce/pick/lift")
    await m.object_lost()
    assert m.state == "fault"
    await m.reset()
    assert m.state == "idle"
    assert m.fault_cause == "" and m.fault_state == ""
    assert rec.calls[-1] == ("idle", "fault", "reset", "operator")
    await m.teach()  # and it is usable again
    assert m.state == "teach/waiting"


# --------------------------------------------------------------------------- pause / resume


@pytest.mark.parametrize("state", ["reproduce/insert/descend", "reproduce/pick/grasp",
                                   "reproduce/retreat"])
async def test_pause_resume_returns_to_the_same_nested_state(m: TaskMachine, rec: Recorder,
                                                             state: str) -> None:
    await to_step(m, state)
    before = m.action
    assert before is not None
    await m.pause()
    assert m.state == "paused"
    assert m.paused_from == state
    assert m.action is None  # nothing to run: the node cancels the step and holds
    with pytest.raises(TriggerRefused):
        await m.step_done(True)  # the cancelled step's result must not advance anything
    await m.resume()
    assert m.state == state
    assert rec.calls[-1] == (state, "paused", "resume", "operator")
    after = m.action
    assert after is not None and after.action == before.action
    assert after.token != before.token  # a fresh entry: the node restarts the step
    assert m.paused_from is None


async def test_pause_resume_keeps_grasp_retry_count(m: TaskMachine) -> None:
    await to_step(m, "reproduce/pick/grasp")
    await m.step_done(False, "grasp_failed")
    await m.step_done(True)
    await m.step_done(True)
    await m.pause()
    await m.resume()
    assert m.state == "reproduce/pick/grasp"
    assert m.action is not None and m.action.attempt == 2
    await m.step_done(False, "grasp_failed")
    assert m.state == "fault"  # the retry was already used before the pause


async def test_pause_resume_during_teaching(m: TaskMachine) -> None:
    await m.teach()
    await m.segment("start")
    await m.pause()
    await m.resume()
    assert m.state == "teach/recording"


async def test_abort_while_paused_faults_and_remembers_where(m: TaskMachine) -> None:
    await to_step(m, "reproduce/place/transport")
    await m.pause()
    await m.abort()
    assert m.state == "fault"
    assert m.fault_state == "reproduce/place/transport"
    with pytest.raises(TriggerRefused):
        await m.resume()


# --------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("setup,event", [
    ([], "learned"),  # idle: nothing is being learned
    ([], "resume"),
    ([], "reset"),
    (["teach"], "teach"),  # already teaching
    (["teach"], "reproduce"),
    (["teach"], "demo_stored"),
    (["learn"], "pause"),  # learning is not pausable
    (["reproduce"], "learn"),
    (["reproduce"], "segment_start"),
])
async def test_invalid_triggers_are_refused_with_a_clear_error(
        m: TaskMachine, rec: Recorder, setup: list[str], event: str) -> None:
    for verb in setup:
        await m.command(verb)  # type: ignore[arg-type]
    state, n = m.state, len(rec.calls)
    call = {
        "learned": lambda: m.learned(),
        "demo_stored": lambda: m.demo_stored("x"),
        "segment_start": lambda: m.segment("start"),
    }.get(event, lambda: m.command(event))  # type: ignore[arg-type]
    with pytest.raises(TriggerRefused) as info:
        await call()
    err = info.value
    assert err.state == state and err.trigger == event
    assert repr(state) in str(err) and "accepted here" in str(err)
    assert m.state == state  # nothing changed
    assert len(rec.calls) == n  # and nothing was reported as a transition


def test_allowed_lists_parent_rows_too() -> None:
    allowed = hsm.triggers_for("reproduce/pick/grasp")
    assert {"step_succeeded", "step_failed", "pause", "abort", "timeout", "object_lost",
            "node_lost"} <= set(allowed)
    assert "teach" not in allowed


async def test_unknown_command_is_a_value_error(m: TaskMachine) -> None:
    with pytest.raises(ValueError):
        await m.command("dance")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- errors surface


async def test_listener_sees_every_transition_with_cause(m: TaskMachine, rec: Recorder) -> None:
    await m.teach("ui")
    await m.segment("start", "grasp")
    await m.segment("end", "released")
    await m.demo_stored("d7")
    await m.object_seen()
    assert rec.calls == [
        ("teach/waiting", "idle", "teach", "ui"),
        ("teach/recording", "teach/waiting", "segment_start", "grasp"),
        ("teach/placed", "teach/recording", "segment_end", "released"),
        ("teach/waiting", "teach/placed", "demo_stored", "d7"),
        ("teach/armed", "teach/waiting", "object_seen", "object_seen"),
    ]
    assert all(c[3] for c in rec.calls)  # never an empty cause


async def test_error_in_listener_surfaces() -> None:
    async def boom(state: str, previous: str, trigger: str, cause: str) -> None:
        raise RuntimeError("publish failed")

    m = TaskMachine(boom)
    with pytest.raises(RuntimeError, match="publish failed"):
        await m.teach()
    assert m.state == "teach/waiting"  # the transition happened; only reporting failed


async def test_error_in_a_machine_callback_surfaces_and_faults(
        monkeypatch: pytest.MonkeyPatch, rec: Recorder) -> None:
    real = TaskMachine._on_enter_leaf

    def flaky(self: TaskMachine, event: object) -> None:
        if self._model.state == "reproduce/pick/approach":
            raise ZeroDivisionError("bug in an on_enter callback")
        real(self, event)

    monkeypatch.setattr(TaskMachine, "_on_enter_leaf", flaky)
    m = TaskMachine(rec)
    await m.reproduce()
    with pytest.raises(ZeroDivisionError, match="on_enter"):
        await m.step_done(True)
    assert m.state == "fault"  # left in a safe, known state, not half-way
    assert m.fault_cause.startswith("internal_error:ZeroDivisionError")
    assert rec.calls[-1][0] == "fault"


async def test_timeout_error_from_a_callback_is_not_swallowed(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # transitions issue #704: asyncio timeouts inside the machine can get eaten.
    def slow(self: TaskMachine, event: object) -> None:
        raise TimeoutError("callback timed out")

    monkeypatch.setattr(TaskMachine, "_on_enter_leaf", slow)
    m = TaskMachine()
    with pytest.raises(TimeoutError):
        await m.teach()


async def test_cancellation_is_not_swallowed() -> None:
    gate = asyncio.Event()

    async def slow_listener(*_: str) -> None:
        await gate.wait()

    m = TaskMachine(slow_listener)
    task = asyncio.create_task(m.teach())
    await asyncio.sleep(0.01)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert m.state == "teach/waiting"  # cancelled while reporting: the transition is whole
    # wait_for around an event must raise TimeoutError, not return quietly
    with pytest.raises(TimeoutError):
        await asyncio.wait_for(m.object_seen(), timeout=0.01)


async def test_reentrant_event_from_listener_is_an_error() -> None:
    m: TaskMachine

    async def listener(state: str, *_: str) -> None:
        if state == "teach/waiting":
            await m.object_seen()

    m = TaskMachine(listener)
    with pytest.raises(ReentrantTrigger):
        await m.teach()


async def test_concurrent_events_are_serialised(m: TaskMachine, rec: Recorder) -> None:
    await m.teach()
    # Two messages arriving together: each caller gets its own outcome.
    r1, r2 = await asyncio.gather(m.segment("start"), m.segment("start"),
                                  return_exceptions=True)
    assert sum(isinstance(r, TriggerRefused) for r in (r1, r2)) == 1
    assert m.state == "teach/recording"
    assert rec.states.count("teach/recording") == 1


async def test_cancellation_inside_transitions_is_put_back(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # transitions' process_context catches CancelledError and returns False; a
    # callback that awaits would make a cancelled caller carry on as if nothing
    # happened. The wrapper notices the pending cancel and re-raises it.
    gate = asyncio.Event()

    async def waits(self: TaskMachine, event: object) -> None:
        await gate.wait()

    monkeypatch.setattr(TaskMachine, "_on_enter_leaf", waits)
    m = TaskMachine()
    task = asyncio.create_task(m.teach())
    await asyncio.sleep(0.01)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert m.state == "fault"  # the transition may be half done: never trust it
    assert m.fault_cause == "cancelled"


async def test_cancel_while_queued_for_the_lock_changes_nothing() -> None:
    gate = asyncio.Event()

    async def slow_listener(*_: str) -> None:
        await gate.wait()

    m = TaskMachine(slow_listener)
    first = asyncio.create_task(m.teach())
    await asyncio.sleep(0.01)
    second = asyncio.create_task(m.object_seen())  # waits for the lock
    await asyncio.sleep(0.01)
    second.cancel()
    with pytest.raises(asyncio.CancelledError):
        await second
    gate.set()
    await first
    assert m.state == "teach/waiting"  # object_seen never ran, nothing faulted
