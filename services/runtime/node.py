"""The node runtime: a Zenoh session, typed async pub/sub/query, liveliness, health, shutdown.

Zenoh calls back on its own threads. Those callbacks only decode (so the asyncio
loop never sees a bad payload) and hand the message to the loop with
``loop.call_soon_threadsafe``: that is the one bridge between the two worlds.
Sensor keys land in latest-value buffers (a stale frame is worth nothing),
command and event keys in FIFO queues (none may be lost).

A subscription declared ``inline`` skips the hand-over when it can: on a
:class:`GatedEventLoop` (what ``lfd`` runs nodes on, see :func:`run_node`) the Zenoh
thread runs the handler itself while the loop sleeps in ``select``. The loop holds a
gate at every other moment, so a handler never runs while loop code does: the node's
state is touched by one thread at a time, as with the hand-over, and one thread
wake-up (about 100 us on an idle machine) is saved per message.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import inspect
import itertools
import json
import logging
import os
import resource
import signal
import socket
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import zenoh

from protocol import codec
from protocol.keys import Keys
from protocol.messages import Health, Message, NodeInfo
from services.runtime.gated_loop import GatedEventLoop
from services.runtime.session import BusConfig, open_session
from services.runtime.streams import (
    MAX_CACHED_KEYS,
    Counters,
    Delivery,
    FifoInbox,
    Inbox,
    LatestInbox,
    Publisher,
    delivery_for,
)

log = logging.getLogger("lfd")

# --------------------------------------------------------------------------- the node


@dataclass
class NodeConfig:
    """Fields every node has; a node's own config dataclass extends this."""

    name: str = ""  # instance name (defaults to the node kind); used in alive/ and health/ keys
    health_period_s: float = 1.0  # how often health/{name} is published

    def __post_init__(self) -> None:
        if self.health_period_s <= 0:
            raise ValueError("health_period_s must be positive")


@dataclass(frozen=True)
class Port:
    """A key a node reads or writes, by its template name in protocol.keys."""

    spec: str
    params: tuple[tuple[str, str], ...] = ()


Handler = Callable[[str, Any], Awaitable[None] | None]


class Node:
    """Base class: subclasses set ``kind``, ``inputs``, ``outputs``, ``Config`` and implement
    ``setup`` (declare subscriptions) and optionally ``main`` (a long-running coroutine)."""

    kind: ClassVar[str] = "node"
    Config: ClassVar[type[NodeConfig]] = NodeConfig
    inputs: ClassVar[tuple[str, ...]] = ()  # key template names this node listens to
    outputs: ClassVar[tuple[str, ...]] = ()  # key template names this node publishes

    def __init__(self, config: NodeConfig | None = None, bus: BusConfig | None = None) -> None:
        self.config = config if config is not None else self.Config()
        self.bus = bus if bus is not None else BusConfig()
        self.name = self.config.name or self.kind
        self.keys = Keys(self.bus.robot)
        self.counters = Counters(self.keys.counted)
        self.log = logging.getLogger(f"lfd.{self.name}")
        self.session: zenoh.Session = None  # type: ignore[assignment]
        self.loop: asyncio.AbstractEventLoop = None  # type: ignore[assignment]
        self._declared: list[Any] = []
        self._types: dict[str, type[Message]] = {}  # key -> message type, filled as keys arrive
        self._publishers: list[Publisher] = []
        self._tasks: list[asyncio.Task[Any]] = []
        self._stop: asyncio.Event | None = None
        self._started = time.monotonic()
        self._started_ns = time.time_ns()
        self._state = "starting"

    # ------------------------------------------------------------------ time
    def now_ns(self) -> int:
        """Wall-clock time; nodes driven by sim messages stamp outputs with input stamps."""
        return time.time_ns()

    # ------------------------------------------------------------------ declaring
    # Keys every node may use without declaring them.
    _ALWAYS = frozenset({"health", "fault", "alive", "clock", "info"})

    def _check_declared(self, key_expr: str, side: str) -> None:
        """Refuse a key the node did not declare: the wiring document must stay true."""
        declared = getattr(self, side)
        if "*" in declared:
            return
        try:
            spec, _ = self.keys.parse(key_expr.replace("**", "x").replace("*", "x"))
        except LookupError:
            raise ValueError(f"{self.kind}: {key_expr!r} is not a registered key") from None
        if spec.name not in declared and spec.name not in self._ALWAYS:
            raise ValueError(f"{self.kind} uses {spec.name} ({key_expr}) but does not declare it "
                             f"in {side}; add it there and regenerate deploy/wiring.toml")

    def publisher(self, key: str, *, express: bool = False) -> Publisher:
        self._check_declared(key, "outputs")
        pub = Publisher(self, key, self.keys.type_of(key), express=express)
        self._publishers.append(pub)
        return pub

    def subscribe(self, key_expr: str, handler: Handler | None = None,
                  delivery: Delivery | None = None, maxsize: int = 10_000,
                  inline: bool = False) -> Inbox:
        """Subscribe to a key (wildcards allowed). Without a handler, decoded messages go to
        the returned inbox (``await inbox.get()``). With a handler, ``handler(key, msg)`` is
        called on the loop for each message: a plain function straight from the loop's
        callback queue (one wake-up per message, FIFO order kept; latest-value delivery
        coalesces a burst into one call per key), a coroutine function from a task the node
        owns. Either way the inbox is only fed when there is no handler.

        ``inline`` (plain handlers only): on a :class:`GatedEventLoop` the handler runs on
        the Zenoh thread when the loop is asleep, saving the hand-over; it never overlaps
        loop code, and FIFO order holds (a message is handed over while an earlier one
        still waits for the loop). For short handlers on a latency path: while one runs,
        Zenoh receives nothing else on that link."""
        self._check_declared(key_expr, "inputs")
        if delivery is None:
            delivery = delivery_for(self.keys, key_expr)
        inbox: Inbox = LatestInbox() if delivery == "latest" else FifoInbox(maxsize)
        loop = self.loop
        via_inbox = handler is None or inspect.iscoroutinefunction(handler)
        if inline and via_inbox:
            raise ValueError(f"{key_expr}: inline delivery needs a plain (not async) handler")
        # A gated loop without the asyncio internals it lends itself with (it logged which)
        # takes the plain hand-off below.
        run_idle = (loop.run_while_idle if inline and isinstance(loop, GatedEventLoop)
                    and not loop.inline_fallback else None)
        ticket: Callable[[str], int] | None = None
        queued = [0, 0]  # FIFO messages handed to the loop, and delivered of those
        if via_inbox:
            deliver: Callable[..., None] = inbox.put
            handed: Callable[..., None] = deliver
        elif delivery == "fifo":
            def deliver(key: str, msg: Message) -> None:
                self._call(handler, key, msg)

            def handed(key: str, msg: Message) -> None:
                queued[1] += 1  # on the loop, under its gate
                self._call(handler, key, msg)
        else:
            deliver, ticket = self._coalescing(handler)
            handed = deliver

        call_soon = loop.call_soon_threadsafe
        decode = self._decoding(key_expr)

        def on_sample(sample: zenoh.Sample) -> None:
            # Runs on a Zenoh thread holding the GIL, which every other Zenoh callback and
            # the loop wait for: keep it short. Decode here (so the loop never sees a bad
            # payload), hand over to the loop.
            decoded = decode(sample)
            if decoded is None:
                return
            key, msg = decoded
            if ticket is not None:
                n = ticket(key)
                if run_idle is not None and run_idle(deliver, key, msg, n):
                    return
                with contextlib.suppress(RuntimeError):  # loop closed during shutdown
                    call_soon(deliver, key, msg, n)
                return
            # Inline only with nothing of this subscription still queued for the loop: the
            # loop may be entering select (gate open) with an earlier message just queued.
            if run_idle is not None and queued[0] == queued[1] and run_idle(deliver, key, msg):
                return
            queued[0] += 1
            with contextlib.suppress(RuntimeError):  # loop closed during shutdown
                call_soon(handed, key, msg)

        self._declared.append(self.session.declare_subscriber(key_expr, on_sample))
        if handler is not None and via_inbox:
            self.spawn(self._dispatch(inbox, handler), name=f"dispatch {key_expr}")
        return inbox

    def _decoding(self, key_expr: str) -> Callable[[zenoh.Sample], tuple[str, Message] | None]:
        """A subscription's sample -> (key, message), counted; None for a bad payload (counted
        and logged). A concrete key's type, decoder and counter entry are looked up once."""
        counters = self.counters

        def bad(key: str, err: Exception) -> None:
            counters.bad_payload(key, str(err))

        # to_bytes is the one copy on receive: this zenoh build's ZBytes has no buffer
        # protocol. The result is immutable and owned by Python, so the message's binary
        # fields (views into it) stay valid after the callback returns, whatever Zenoh
        # does with the sample's own memory.
        msg_type = None if any(c in key_expr for c in "*$") else self.keys.type_of(key_expr)
        if msg_type is not None:
            key = key_expr  # a concrete key: every sample carries it
            counted = counters.counted(key)
            incoming = counters.incoming_counted
            decode_bytes = codec.decoder(msg_type, key)

            def decode_fixed(sample: zenoh.Sample) -> tuple[str, Message] | None:
                incoming(counted)
                try:
                    return key, decode_bytes(sample.payload.to_bytes())
                except codec.DecodeError as err:
                    bad(key, err)
                    return None

            return decode_fixed

        types = self._types

        def decode_any(sample: zenoh.Sample) -> tuple[str, Message] | None:
            key = str(sample.key_expr)
            counters.incoming(key)
            try:
                found = types.get(key) or self._type_of(key)
                return key, codec.decode(sample.payload.to_bytes(), found, key)
            except (codec.DecodeError, LookupError) as err:
                bad(key, err)
                return None

        return decode_any

    def _type_of(self, key: str) -> type[Message]:
        """The message type of a concrete key, remembered: parsing a key tries every
        template's regex, too slow to repeat for each message."""
        msg_type = self.keys.type_of(key)
        if msg_type is None:
            raise codec.DecodeError(key, "?", "", "key carries no message type")
        if len(self._types) < MAX_CACHED_KEYS:  # wildcards could match unboundedly many
            self._types[key] = msg_type
        return msg_type

    def _call(self, handler: Handler, key: str, msg: Message) -> None:
        try:
            handler(key, msg)
        except Exception as err:  # a handler bug must not kill the node; say it loudly
            self.counters.last_error = f"handler for {key}: {err!r}"
            self.log.exception("handler for %s failed", key)

    def _coalescing(self, handler: Handler) -> tuple[Callable[[str, Message, int], None],
                                                     Callable[[str], int]]:
        """Latest-value delivery to a plain handler: a message is skipped when a newer one on
        its key is already on its way to the loop (without an extra loop turn to find out).
        Returns the loop-side ``deliver(key, msg, ticket)`` and the Zenoh-side ``ticket(key)``,
        taken before the hand-over: the message holding the key's newest ticket is the one
        delivered, so the newest message of a burst always reaches the handler."""
        newest: dict[str, int] = {}
        tickets = itertools.count(1)  # next() is atomic under the GIL

        def ticket(key: str) -> int:
            n = next(tickets)
            newest[key] = n
            return n

        def deliver(key: str, msg: Message, n: int) -> None:
            if newest.get(key) == n:
                self._call(handler, key, msg)

        return deliver, ticket

    def subscribe_raw(self, key_expr: str, callback: Callable[[str, bytes], None]) -> None:
        """Raw payloads, called on a Zenoh thread (for tools such as the recorder)."""

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            self.counters.incoming(key)
            try:
                callback(key, sample.payload.to_bytes())
            except Exception as err:
                self.counters.bad_payload(key, f"{key}: {err}")

        self._declared.append(self.session.declare_subscriber(key_expr, on_sample))

    async def _dispatch(self, inbox: Inbox, handler: Handler) -> None:
        while True:
            key, msg = await inbox.get()
            try:
                result = handler(key, msg)
                if asyncio.iscoroutine(result):
                    await result
            except asyncio.CancelledError:
                raise
            except Exception as err:  # a handler bug must not kill the node; say it loudly
                self.counters.last_error = f"handler for {key}: {err!r}"
                self.log.exception("handler for %s failed", key)

    def queryable(self, key_expr: str,
                  handler: Callable[[str, str], list[tuple[str, Message]]]) -> None:
        """Serve ``get`` requests: ``handler(key_expr, parameters)`` returns (key, message)
        pairs. It runs on a Zenoh thread, so it must only read thread-safe state."""

        def on_query(query: zenoh.Query) -> None:
            try:
                replies = handler(str(query.key_expr), str(query.parameters))
                for key, msg in replies:
                    query.reply(key, codec.encode(msg))
                    self.counters.outgoing(key)
            except Exception as err:
                self.counters.last_error = f"queryable {key_expr}: {err!r}"
                self.log.exception("queryable %s failed", key_expr)
                with contextlib.suppress(Exception):
                    query.reply_err(str(err))

        self._declared.append(self.session.declare_queryable(key_expr, on_query))

    async def query(self, key_expr: str, timeout: float = 2.0) -> list[tuple[str, Message]]:
        """Ask queryables; returns the decoded replies (bad ones counted and dropped)."""

        def blocking() -> list[tuple[str, Message]]:
            out = []
            for reply in self.session.get(key_expr, timeout=timeout):
                if reply.ok is None:
                    continue
                key = str(reply.ok.key_expr)
                try:
                    msg_type = self.keys.type_of(key)
                    if msg_type is not None:
                        out.append((key, codec.decode(reply.ok.payload.to_bytes(), msg_type, key)))
                except (codec.DecodeError, LookupError) as err:
                    self.counters.bad_payload(key, str(err))
            return out

        return await asyncio.to_thread(blocking)

    def spawn(self, coro: Awaitable[Any], *, name: str = "") -> asyncio.Task[Any]:
        """Run a coroutine as a task the node owns: cancelled at shutdown, errors logged."""
        task = asyncio.ensure_future(coro)
        task.set_name(name or repr(coro))
        self._tasks.append(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        with contextlib.suppress(ValueError):
            self._tasks.remove(task)
        if not task.cancelled() and task.exception() is not None:
            err = task.exception()
            self.counters.last_error = f"task {task.get_name()}: {err!r}"
            self.log.error("task %s failed: %r", task.get_name(), err, exc_info=err)

    # ------------------------------------------------------------------ lifecycle hooks
    async def setup(self) -> None:
        """Declare publishers and subscriptions."""

    async def main(self) -> None:
        """The node's own long-running work; the default waits for shutdown."""
        assert self._stop is not None
        await self._stop.wait()

    async def teardown(self) -> None:
        """Release resources (the runtime closes the session afterwards)."""

    def stop(self) -> None:
        """Ask the node to shut down (thread-safe)."""
        if self._stop is not None and self.loop is not None:
            self.loop.call_soon_threadsafe(self._stop.set)

    def health(self) -> Health:
        msgs_in, msgs_out, errors, last = self.counters.snapshot()
        return Health(node=self.name, pid=os.getpid(), host=socket.gethostname(),
                      uptime_s=time.monotonic() - self._started, state=self._state,
                      msgs_in=msgs_in, msgs_out=msgs_out, decode_errors=errors,
                      last_error=last, rss_bytes=_rss_bytes())

    def describe(self) -> NodeInfo:
        """What this node is: kind, process, keys and config (served on info/{name})."""
        return NodeInfo(node=self.name, kind=self.kind, pid=os.getpid(), host=socket.gethostname(),
                        started_ns=self._started_ns, inputs=list(self.inputs),
                        outputs=list(self.outputs),
                        config_json=json.dumps(dataclasses.asdict(self.config), default=str),
                        delivery=self._delivery())

    def _delivery(self) -> str:
        """How Zenoh callbacks reach this node's loop (NodeInfo.delivery)."""
        loop = self.loop
        if not isinstance(loop, GatedEventLoop):
            return "hand-off"
        if loop.inline_fallback:
            return f"hand-off (gated loop unavailable: missing {loop.inline_fallback})"
        return "inline"

    def _serve_info(self, key_expr: str, parameters: str) -> list[tuple[str, Message]]:
        return [(self.keys.info(self.name), self.describe())]

    async def _health_loop(self, pub: Publisher) -> None:
        while True:
            pub.put(self.health())
            await asyncio.sleep(self.config.health_period_s)

    async def run(self, *, install_signals: bool = True) -> int:
        """Open the session, declare everything, run until stopped; returns an exit code."""
        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        if install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.loop.add_signal_handler(sig, self._stop.set)
        self.session = await asyncio.to_thread(open_session, self.bus)
        code = 0
        try:
            health_pub = self.publisher(self.keys.health(self.name))
            await self.setup()
            # The token says "ready": declared after the node's subscribers, so a peer that
            # reacts to it (the sequencer re-sending a goal) finds them (Zenoh delivers one
            # session's declarations in order).
            self.queryable(self.keys.info(self.name), self._serve_info)
            self._declared.append(self.session.liveliness().declare_token(self.keys.alive(self.name)))
            self._state = "running"
            self.spawn(self._health_loop(health_pub), name="health")
            main = asyncio.ensure_future(self.main())
            stop = asyncio.ensure_future(self._stop.wait())
            done, _ = await asyncio.wait({main, stop}, return_when=asyncio.FIRST_COMPLETED)
            if main in done and main.exception() is not None:
                self.log.error("main failed: %r", main.exception(), exc_info=main.exception())
                code = 1
            elif main in done:
                code = main.result() or 0
            for fut in (main, stop):
                fut.cancel()
        finally:
            self._state = "stopping"
            await self._shutdown()
        return code

    async def _shutdown(self) -> None:
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        with contextlib.suppress(Exception):
            await self.teardown()
        for pub in self._publishers:
            pub.undeclare()
        for entity in reversed(self._declared):
            with contextlib.suppress(Exception):
                entity.undeclare()
        await asyncio.to_thread(self.session.close)


def _rss_bytes() -> int:
    """Resident memory now (Linux /proc), falling back to the peak."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def config_fields(cfg: Any) -> dict[str, Any]:
    """A config dataclass as a dict (for logs and lineage)."""
    return dataclasses.asdict(cfg)
