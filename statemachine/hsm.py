"""The task state machine: teach, learn, reproduce (DESIGN.md §6).

States and transitions are declared as data in :data:`STATES` and
:data:`TRANSITIONS` below; :class:`TaskMachine` builds a
``transitions`` ``HierarchicalAsyncMachine`` from them and wraps it in a small
typed async API, one method per incoming event.

Division of labour with the sequencer node (which owns all I/O and all tasks):

* The machine never runs anything long. Entering a reproduction step only
  *records* an :class:`ActionRequest` (``machine.action``); the node sends the
  ExecutorGoal, owns the task that waits for the result, cancels it on
  pause/abort/fault, and reports back with ``step_done(success, cause, token)``.
* The node also owns the per-state timers (``timeout_for(state)`` says how long)
  and delivers expiry as ``timeout(token)``.
* Every transition (including internal ones) is reported to the ``on_transition``
  listener given to the constructor; the node publishes it as TaskStatus.

Invalid events are **refused**: the method raises :class:`TriggerRefused` (state
unchanged, listener not called), naming the state and what it would accept. The
exceptions are the *reports* in :data:`REPORT_EVENTS` (object seen/lost, node
lost), which arrive whenever a sensor or liveliness says so; where no row of the
table handles them they are ignored and the method returns ``None``.
Events carrying a ``token`` that does not match the current state entry (a result
or timer from a state already left) raise :class:`StaleEvent`.
"""

from __future__ import annotations

import asyncio
import copy
import inspect
import logging
import math
from collections.abc import Awaitable, Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, get_args

from transitions import MachineError
from transitions.extensions.asyncio import HierarchicalAsyncMachine, NestedAsyncState

from protocol.messages import ExecutorAction, TaskVerb

_LOG = logging.getLogger(__name__)

SEP = "/"  # state path separator, as in TaskStatus.state ("reproduce/insert/descend")

# --------------------------------------------------------------------------- the machine as data

# Nested states; a dict is a compound state whose "initial" child is entered when
# a transition targets the parent itself.
STATES: list[str | dict[str, Any]] = [
    "idle",
    {"name": "teach", "initial": "waiting", "children": [
        "waiting",  # teaching started, waiting to see the object
        "armed",  # object in view, segmenter ready for a grasp
        "recording",  # segment start seen: a demonstration is being recorded
        "placed",  # segment end seen: waiting for the learner to store the demo
    ]},
    "learn",  # the learner fits the model
    {"name": "reproduce", "initial": "pick", "children": [
        {"name": "pick", "initial": "locate",
         "children": ["locate", "approach", "descend", "grasp", "lift"]},
        {"name": "place", "initial": "transport", "children": ["transport", "align"]},
        {"name": "insert", "initial": "descend", "children": ["descend", "seated"]},
        "release",
        "retreat",
    ]},
    "done",
    "paused",  # robot holds; resume returns to the exact (nested) state paused from
    "fault",  # robot holds; reset returns to idle
]

INITIAL = "idle"

# Marker for a destination: "the state the machine was paused from". The builder
# expands a row with it into one guarded row per pausable leaf (transitions has
# no history states).
HISTORY = "<history>"

# (trigger, source, dest, guard). A source that is a compound state applies to all
# its substates unless a deeper row handles the trigger first. dest None = internal
# transition (no exit/enter, still reported). Rows with the same trigger and source
# are tried in order: a guarded row first, then its unguarded fallback.
TRANSITIONS: list[tuple[str, str, str | None, str | None]] = [
    # --- operator commands (TaskCommand.command)
    ("teach", "idle", "teach/waiting", None),
    ("teach", "done", "teach/waiting", None),
    ("learn", "idle", "learn", None),  # from demos already in the store
    ("learn", "teach/waiting", "learn", None),  # stop teaching early
    ("learn", "teach/armed", "learn", None),
    ("reproduce", "idle", "reproduce/pick/locate", None),
    ("reproduce", "done", "reproduce/pick/locate", None),
    ("pause", "teach/waiting", "paused", None),
    ("pause", "teach/armed", "paused", None),
    ("pause", "teach/recording", "paused", None),
    ("pause", "reproduce", "paused", None),
    ("resume", "paused", HISTORY, None),
    ("abort", "teach", "fault", None),
    ("abort", "learn", "fault", None),
    ("abort", "reproduce", "fault", None),
    ("abort", "paused", "fault", None),
    ("reset", "fault", "idle", None),
    ("reset", "done", "idle", None),
    # --- teaching (perception and segment events)
    ("object_seen", "teach/waiting", "teach/armed", None),
    ("object_lost", "teach/armed", "teach/waiting", None),
    ("segment_start", "teach/waiting", "teach/recording", None),  # seen before object_seen
    ("segment_start", "teach/armed", "teach/recording", None),
    ("segment_end", "teach/recording", "teach/placed", None),
    ("segment_abort", "teach/recording", "teach/waiting", None),  # demo discarded
    ("timeout", "teach/recording", "teach/waiting", None),  # demo too long: discarded
    ("timeout", "teach/placed", "teach/waiting", None),  # never stored (learner lost it): on
    ("demo_stored", "teach/placed", "learn", "enough_demos"),
    ("demo_stored", "teach/placed", "teach/waiting", None),
    ("demo_refused", "teach/placed", "teach/waiting", None),  # not counted: demonstrate again
    # --- learning
    ("learned", "learn", "reproduce/pick/locate", "auto_reproduce"),
    ("learned", "learn", "idle", None),
    ("learn_failed", "learn", "fault", None),
    ("timeout", "learn", "fault", None),
    # --- reproduction: each step's success leads to the next
    ("step_succeeded", "reproduce/pick/locate", "reproduce/pick/approach", None),
    ("step_succeeded", "reproduce/pick/approach", "reproduce/pick/descend", None),
    ("step_succeeded", "reproduce/pick/descend", "reproduce/pick/grasp", None),
    ("step_succeeded", "reproduce/pick/grasp", "reproduce/pick/lift", None),
    ("step_succeeded", "reproduce/pick/lift", "reproduce/place/transport", None),
    ("step_succeeded", "reproduce/place/transport", "reproduce/place/align", None),
    ("step_succeeded", "reproduce/place/align", "reproduce/insert/descend", None),
    ("step_succeeded", "reproduce/insert/descend", "reproduce/insert/seated", None),
    ("step_succeeded", "reproduce/insert/seated", "reproduce/release", None),
    ("step_succeeded", "reproduce/release", "reproduce/retreat", None),
    ("step_succeeded", "reproduce/retreat", "done", None),
    # a failed grasp is retried once from above; everything else faults
    ("step_failed", "reproduce/pick/grasp", "reproduce/pick/approach", "grasp_retry_left"),
    ("step_failed", "reproduce", "fault", None),
    ("timeout", "reproduce", "fault", None),
    # once released, the block sits on B and may merge with it in the image
    ("object_lost", "reproduce/release", None, None),
    ("object_lost", "reproduce/retreat", None, None),
    ("object_lost", "reproduce", "fault", None),
    # --- liveliness: a lost node stops everything that moves or records
    ("node_lost", "teach", "fault", None),
    ("node_lost", "learn", "fault", None),
    ("node_lost", "reproduce", "fault", None),
    ("node_lost", "paused", "fault", None),
]

# Reports that may arrive in any state; ignored (method returns None) where no row applies.
REPORT_EVENTS: frozenset[str] = frozenset({"object_seen", "object_lost", "node_lost"})

# The executor action the node starts on entering each reproduction step. The
# result comes back as step_done(...). insert/descend is the force-guarded press;
# insert/seated dwells ("hold") at contact to confirm the part stays seated.
ACTION_FOR_STATE: dict[str, ExecutorAction] = {
    "reproduce/pick/locate": "locate",
    "reproduce/pick/approach": "approach",
    "reproduce/pick/descend": "descend",
    "reproduce/pick/grasp": "grasp",
    "reproduce/pick/lift": "lift",
    "reproduce/place/transport": "transport",
    "reproduce/place/align": "align",
    "reproduce/insert/descend": "insert",
    "reproduce/insert/seated": "hold",
    "reproduce/release": "release",
    "reproduce/retreat": "retreat",
}

# Standing executor mode for states outside reproduction (no step_done expected):
# teach forwards the mapper's targets; paused and fault hold the robot still.
STANDING_ACTION_FOR_STATE: dict[str, ExecutorAction] = {
    "teach": "follow",
    "paused": "hold",
    "fault": "hold",
}

# Per-state time limits (s); the most specific path prefix wins ("reproduce" covers
# every reproduction step not listed). States not covered have no timeout.
DEFAULT_TIMEOUTS_S: dict[str, float] = {
    "teach/recording": 120.0,
    "teach/placed": 20.0,  # the learner stores a demo in well under a second
    "learn": 120.0,
    "reproduce": 30.0,
    "reproduce/pick/locate": 10.0,
    "reproduce/pick/grasp": 10.0,
    "reproduce/insert/descend": 120.0,  # up to six guarded presses (15 s limit each, 3-5 s typical) and the moves between
    "reproduce/insert/seated": 5.0,
    "reproduce/release": 5.0,
}

# Cause codes the machine itself produces or acts on (others pass through verbatim).
CAUSE_GRASP_FAILED = "grasp_failed"
CAUSE_ABORTED = "aborted"


# --------------------------------------------------------------------------- pure helpers


def _paths(states: list[str | dict[str, Any]], prefix: str = "") -> Iterator[tuple[str, bool]]:
    for s in states:
        name = s if isinstance(s, str) else s["name"]
        path = prefix + name
        children = [] if isinstance(s, str) else s.get("children", [])
        yield path, not children
        yield from _paths(children, path + SEP)


ALL_STATES: tuple[str, ...] = tuple(p for p, _ in _paths(STATES))
LEAF_STATES: tuple[str, ...] = tuple(p for p, leaf in _paths(STATES) if leaf)


def ancestors(state: str) -> list[str]:
    """The path and all its parents, deepest first: a/b/c -> [a/b/c, a/b, a]."""
    parts = state.split(SEP)
    return [SEP.join(parts[:i]) for i in range(len(parts), 0, -1)]


def timeout_for(state: str, timeouts: Mapping[str, float] = DEFAULT_TIMEOUTS_S) -> float | None:
    """Seconds the node should allow in ``state`` before sending ``timeout``, or None."""
    for path in ancestors(state):
        if path in timeouts:
            return float(timeouts[path])
    return None


def standing_action_for(state: str) -> ExecutorAction | None:
    """The standing executor mode of a state outside reproduction steps, or None."""
    for path in ancestors(state):
        if path in STANDING_ACTION_FOR_STATE:
            return STANDING_ACTION_FOR_STATE[path]
    return None


def triggers_for(state: str) -> list[str]:
    """Triggers the table accepts in ``state`` (own rows and its parents'), sorted."""
    anc = set(ancestors(state))
    return sorted({t for t, src, _, _ in TRANSITIONS if src in anc})


def _pausable_leaves() -> list[str]:
    sources = [src for t, src, _, _ in TRANSITIONS if t == "pause"]
    return [leaf for leaf in LEAF_STATES if any(a in sources for a in ancestors(leaf))]


# --------------------------------------------------------------------------- config and records


@dataclass(frozen=True)
class MachineConfig:
    """Settings of the task machine."""

    # Demonstrations stored in one teach session before learning starts by itself.
    demos_to_learn: int = 3
    # How often a failed grasp is retried from the approach pose (the brief: once).
    grasp_retries: int = 1
    # After learning, go straight to reproduction (False: back to idle and wait for
    # a reproduce command, so the robot never starts moving unasked).
    auto_reproduce: bool = False
    # Per-state timeouts (s), merged onto DEFAULT_TIMEOUTS_S: a state given here gets its
    # own limit, every other keeps the default one. Keys must be state paths.
    timeouts_s: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_TIMEOUTS_S))

    def __post_init__(self) -> None:
        # Frozen: the merged mapping is set once, here (the one the machine and `lfd
        # describe` see); merging again is a no-op.
        object.__setattr__(self, "timeouts_s", {**DEFAULT_TIMEOUTS_S, **self.timeouts_s})
        if not (isinstance(self.demos_to_learn, int) and self.demos_to_learn >= 1):
            raise ValueError(f"demos_to_learn must be an integer >= 1, got {self.demos_to_learn!r}")
        if not (isinstance(self.grasp_retries, int) and self.grasp_retries >= 0):
            raise ValueError(f"grasp_retries must be an integer >= 0, got {self.grasp_retries!r}")
        for path, secs in self.timeouts_s.items():
            if path not in ALL_STATES:  # a typo would silently disable a timeout
                raise ValueError(f"timeouts_s has unknown state {path!r}")
            if not (isinstance(secs, int | float) and math.isfinite(secs) and secs > 0):
                raise ValueError(f"timeout for {path!r} must be a positive number, got {secs!r}")


@dataclass(frozen=True)
class ActionRequest:
    """What the node must run on entering a reproduction step."""

    state: str  # e.g. "reproduce/pick/grasp"
    action: ExecutorAction
    token: int  # echo it in step_done/timeout so late results are recognised as stale
    attempt: int  # 1, or 2 on the grasp retry (the node may pick the next-best grasp)
    timeout_s: float | None


@dataclass(frozen=True)
class TransitionRecord:
    """One transition, as given to the listener and returned by the event methods."""

    state: str
    previous: str
    trigger: str
    cause: str


class TriggerRefused(MachineError):
    """The event is not valid in the current state; nothing changed."""

    def __init__(self, trigger: str, state: str, reason: str = "") -> None:
        self.trigger, self.state = trigger, state
        self.allowed = triggers_for(state)
        why = reason or f"not valid in state {state!r} (accepted here: {', '.join(self.allowed)})"
        super().__init__(f"event {trigger!r} refused: {why}")


class StaleEvent(TriggerRefused):
    """A result or timer for a state entry that is no longer current."""


class ReentrantTrigger(RuntimeError):
    """An event was sent from inside the listener; schedule it as a task instead."""


Listener = Callable[[str, str, str, str], Awaitable[None] | None]


class _State(NestedAsyncState):
    # transitions reads the separator from the state class; a subclass keeps the
    # '/' local to this machine instead of patching NestedState for the process.
    separator = SEP


class _Machine(HierarchicalAsyncMachine):
    state_cls = _State


class _Model:
    """The object whose ``state`` attribute transitions manages."""

    state: str


# --------------------------------------------------------------------------- the machine


class TaskMachine:
    """The task state machine; every public coroutine is one incoming event."""

    def __init__(self, on_transition: Listener | None = None,
                 config: MachineConfig | None = None) -> None:
        self.config = config or MachineConfig()
        self._listener = on_transition
        self._model = _Model()
        self._lock = asyncio.Lock()  # one event at a time, each caller gets its own errors
        self._dispatching: asyncio.Task[Any] | None = None
        self._token = 0
        self._action: ActionRequest | None = None
        self._history: str | None = None  # state paused from
        self._grasp_attempt = 1
        self.demo_ids: list[str] = []  # demos stored in this teach session
        self.fault_cause = ""
        self.fault_state = ""  # where the fault happened
        self._machine = _Machine(
            model=self._model,
            states=self._build_states(),
            transitions=self._build_transitions(),
            initial=INITIAL,
            send_event=True,  # callbacks get EventData (trigger name, cause)
            auto_transitions=False,  # no to_<state>(): only the table moves the machine
            ignore_invalid_triggers=False,
            queued=False,  # our lock serialises events; see README for why not queued
            before_state_change=[self._before],
        )

    # ------------------------------------------------------------------ building

    def _build_states(self) -> list[Any]:
        def annotate(items: list[Any]) -> list[Any]:
            out = []
            for s in items:
                if isinstance(s, str):
                    out.append({"name": s, "on_enter": [self._on_enter_leaf]})
                else:
                    d = dict(s)
                    d["children"] = annotate(s["children"])
                    out.append(d)
            return out
        return annotate(copy.deepcopy(STATES))

    def _build_transitions(self) -> list[dict[str, Any]]:
        guards = {"enough_demos": self._enough_demos, "auto_reproduce": self._auto_reproduce,
                  "grasp_retry_left": self._grasp_retry_left}
        rows: list[dict[str, Any]] = []
        for trigger, source, dest, guard in TRANSITIONS:
            if dest == HISTORY:
                for leaf in _pausable_leaves():
                    rows.append({"trigger": trigger, "source": source, "dest": leaf,
                                 "conditions": [self._history_is(leaf)]})
                continue
            row: dict[str, Any] = {"trigger": trigger, "source": source, "dest": dest}
            if guard is not None:
                row["conditions"] = [guards[guard]]
            rows.append(row)
        return rows

    # ------------------------------------------------------------------ guards and hooks

    def _enough_demos(self, event: Any) -> bool:
        return len(self.demo_ids) + 1 >= self.config.demos_to_learn

    def _auto_reproduce(self, event: Any) -> bool:
        return self.config.auto_reproduce

    def _grasp_retry_left(self, event: Any) -> bool:
        cause = event.kwargs.get("cause", "")
        return cause == CAUSE_GRASP_FAILED and self._grasp_attempt <= self.config.grasp_retries

    def _history_is(self, leaf: str) -> Callable[[Any], bool]:
        return lambda event: self._history == leaf

    def _before(self, event: Any) -> None:
        """Side effects of a transition that is about to happen (guards have passed)."""
        trigger = event.event.name
        dest = event.transition.dest
        cause = event.kwargs.get("cause", "")
        if trigger == "teach":
            self.demo_ids = []  # a new teach session
        elif trigger == "demo_stored":
            self.demo_ids.append(cause)
        elif trigger in ("reproduce", "learned") and dest and dest.startswith("reproduce"):
            self._grasp_attempt = 1
        elif trigger == "step_failed" and dest == "reproduce/pick/approach":
            self._grasp_attempt += 1
        elif trigger == "pause":
            self._history = self._model.state
        elif trigger == "resume":
            self._history = None
        if dest == "fault":
            # Faulting from paused: the interesting place is where the pause happened.
            self.fault_cause = cause
            self.fault_state = self._history or self._model.state
            self._history = None  # a fault is never resumed, only reset
        elif trigger == "reset":
            self.fault_cause = self.fault_state = ""

    def _on_enter_leaf(self, event: Any) -> None:
        """Record the new state entry; never runs anything (the node does)."""
        state = self._model.state
        self._token += 1
        action = ACTION_FOR_STATE.get(state)
        self._action = None if action is None else ActionRequest(
            state=state, action=action, token=self._token, attempt=self._grasp_attempt,
            timeout_s=timeout_for(state, self.config.timeouts_s))

    # ------------------------------------------------------------------ introspection

    @property
    def state(self) -> str:
        """Current state path, e.g. ``reproduce/insert/descend``."""
        return self._model.state

    @property
    def token(self) -> int:
        """Counts state entries; changes whenever a (leaf) state is (re-)entered."""
        return self._token

    @property
    def action(self) -> ActionRequest | None:
        """The executor action requested by the current state, if any."""
        return self._action

    @property
    def paused_from(self) -> str | None:
        """Where resume will return to, while paused."""
        return self._history

    @property
    def timeout_s(self) -> float | None:
        """The time limit of the current state (None: no limit)."""
        return timeout_for(self.state, self.config.timeouts_s)

    def allowed(self) -> list[str]:
        """Triggers accepted in the current state."""
        return triggers_for(self.state)

    # ------------------------------------------------------------------ events

    async def command(self, verb: TaskVerb, cause: str = "operator") -> TransitionRecord:
        """A TaskCommand verb (teach, learn, reproduce, pause, resume, abort, reset)."""
        if verb not in get_args(TaskVerb):
            raise ValueError(f"unknown command {verb!r}")
        if verb == "abort" and cause == "operator":
            cause = CAUSE_ABORTED
        rec = await self._fire(verb, cause)
        assert rec is not None
        return rec

    async def teach(self, cause: str = "operator") -> TransitionRecord:
        return await self.command("teach", cause)

    async def learn(self, cause: str = "operator") -> TransitionRecord:
        return await self.command("learn", cause)

    async def reproduce(self, cause: str = "operator") -> TransitionRecord:
        return await self.command("reproduce", cause)

    async def pause(self, cause: str = "operator") -> TransitionRecord:
        return await self.command("pause", cause)

    async def resume(self, cause: str = "operator") -> TransitionRecord:
        return await self.command("resume", cause)

    async def abort(self, cause: str = CAUSE_ABORTED) -> TransitionRecord:
        return await self.command("abort", cause)

    async def reset(self, cause: str = "operator") -> TransitionRecord:
        return await self.command("reset", cause)

    async def segment(self, kind: str, reason: str = "") -> TransitionRecord:
        """A SegmentEvent: "start" -> recording, "end" -> placed, "abort" -> waiting."""
        if kind not in ("start", "end", "abort"):
            raise ValueError(f"unknown segment event {kind!r}")
        rec = await self._fire(f"segment_{kind}", reason or kind)
        assert rec is not None
        return rec

    async def demo_stored(self, demo_id: str) -> TransitionRecord:
        """The learner stored a demonstration; learning starts once enough are stored."""
        rec = await self._fire("demo_stored", demo_id)
        assert rec is not None
        return rec

    async def demo_refused(self, reasons: str) -> TransitionRecord:
        """The learner refused the demonstration (``reasons``: why, for the teacher); it does
        not count towards ``demos_to_learn``, and teaching waits for another one."""
        rec = await self._fire("demo_refused", reasons or "demo_refused")
        assert rec is not None
        return rec

    async def learned(self, success: bool = True, cause: str = "") -> TransitionRecord:
        """The learner finished fitting (or failed, with a cause)."""
        trigger = "learned" if success else "learn_failed"
        rec = await self._fire(trigger, cause or ("model_ready" if success else "learn_failed"))
        assert rec is not None
        return rec

    async def step_done(self, success: bool, cause: str = "",
                        token: int | None = None) -> TransitionRecord:
        """The executor finished the current step's action (ExecutorResult)."""
        trigger = "step_succeeded" if success else "step_failed"
        self._check_token(trigger, token)
        rec = await self._fire(trigger, cause or ("ok" if success else "step_failed"), token)
        assert rec is not None
        return rec

    async def timeout(self, token: int | None = None) -> TransitionRecord:
        """The node's timer for the current state expired."""
        self._check_token("timeout", token)
        rec = await self._fire("timeout", f"timeout:{self.state}", token)
        assert rec is not None
        return rec

    async def object_seen(self, label: str = "") -> TransitionRecord | None:
        """Perception sees the object (report: ignored where irrelevant)."""
        return await self._fire("object_seen", f"object_seen:{label}" if label else "object_seen")

    async def object_lost(self, label: str = "") -> TransitionRecord | None:
        """Perception lost the object (report: faults during pick/place/insert)."""
        return await self._fire("object_lost", f"object_lost:{label}" if label else "object_lost")

    async def node_lost(self, name: str) -> TransitionRecord | None:
        """Liveliness says a node is gone (report: faults whenever anything is active)."""
        return await self._fire("node_lost", f"node_lost:{name}")

    # ------------------------------------------------------------------ core

    def _check_token(self, trigger: str, token: int | None) -> None:
        if token is not None and token != self._token:
            raise StaleEvent(trigger, self.state,
                             f"token {token} is stale (state {self.state!r} has token {self._token})")

    async def _fire(self, trigger: str, cause: str,
                    token: int | None = None) -> TransitionRecord | None:
        me = asyncio.current_task()
        if self._dispatching is not None and self._dispatching is me:
            # Awaiting our own lock here would deadlock the listener.
            raise ReentrantTrigger(f"{trigger!r} sent from inside a transition; "
                                   "use asyncio.create_task() in the listener")
        async with self._lock:
            self._dispatching = me
            try:
                return await self._fire_locked(trigger, cause, token)
            finally:
                self._dispatching = None

    async def _fire_locked(self, trigger: str, cause: str,
                           token: int | None) -> TransitionRecord | None:
        # Re-check under the lock: another event may have moved the state meanwhile.
        self._check_token(trigger, token)
        previous = self.state
        if trigger not in triggers_for(previous):
            if trigger in REPORT_EVENTS:
                _LOG.debug("ignored %s (%s) in %s", trigger, cause, previous)
                return None
            raise TriggerRefused(trigger, previous)
        try:
            ok = await self._model.trigger(trigger, cause=cause)  # type: ignore[attr-defined]
        except asyncio.CancelledError:
            await self._force_fault(previous, trigger, "cancelled")
            raise
        except MachineError as err:
            # Our table said yes but transitions said no: a bug in the table or builder.
            raise TriggerRefused(trigger, previous, f"transitions refused it: {err}") from err
        except BaseException as err:
            await self._force_fault(previous, trigger, f"internal_error:{type(err).__name__}: {err}")
            raise
        if not ok:
            task = asyncio.current_task()
            if task is not None and task.cancelling():
                # transitions swallows CancelledError and returns False. Its callbacks
                # run under asyncio.gather, so the cancel may have landed half-way
                # through the transition: fault (safe, known) and put the cancel back.
                await self._force_fault(previous, trigger, "cancelled")
                raise asyncio.CancelledError()
            # Every guarded row has an unguarded fallback, so this means a broken table.
            raise RuntimeError(f"{trigger!r} matched no transition in {previous!r} (guards failed)")
        rec = TransitionRecord(self.state, previous, trigger, cause)
        await self._notify(rec)
        return rec

    async def _force_fault(self, previous: str, trigger: str, cause: str) -> None:
        """A callback raised mid-transition: leave the machine in a safe, known state."""
        self._machine.set_state("fault", self._model)
        self._action = None
        self._token += 1
        self.fault_cause, self.fault_state = cause, previous
        try:
            await self._notify(TransitionRecord("fault", previous, trigger, cause))
        except Exception:  # the original error is the one to raise
            _LOG.exception("listener failed while reporting an internal error")

    async def _notify(self, rec: TransitionRecord) -> None:
        _LOG.info("%s -> %s on %s (%s)", rec.previous, rec.state, rec.trigger, rec.cause)
        if self._listener is None:
            return
        res = self._listener(rec.state, rec.previous, rec.trigger, rec.cause)
        if inspect.isawaitable(res):
            await res
