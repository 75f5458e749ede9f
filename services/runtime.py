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
import selectors
import signal
import socket
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import zenoh

from protocol import codec
from protocol.keys import DEFAULT_ROBOT, Keys
from protocol.messages import Header, Health, Message, NodeInfo

log = logging.getLogger("lfd")

DEFAULT_PORT = 7447  # the embedded default: the first node listens here, the others connect


@dataclass
class BusConfig:
    """How a node joins the Zenoh network."""

    mode: str = "peer"  # peer | client | router
    listen: list[str] = field(default_factory=list)  # endpoints to listen on; empty = embedded default
    connect: list[str] = field(default_factory=list)  # endpoints to connect to (routers, peers)
    multicast: bool = False  # multicast scouting: only for LANs, off by default
    robot: str = DEFAULT_ROBOT  # the robot name in every key: lfd/{robot}/...
    port: int = DEFAULT_PORT  # embedded default port on 127.0.0.1
    user: str = ""  # user/password authentication towards a router with access control
    password: str = ""
    zenoh_config: str = ""  # a Zenoh JSON5 config file, applied before the fields above

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"mode must be peer, client or router, got {self.mode!r}")
        if not 0 < self.port < 65536:
            raise ValueError(f"port {self.port} out of range")
        if self.mode == "client" and not self.connect:
            raise ValueError("client mode needs at least one connect endpoint")
        if bool(self.user) != bool(self.password):
            raise ValueError("user and password go together")
        Keys(self.robot)  # validates the robot name


def zenoh_config(bus: BusConfig, listen: list[str] | None = None,
                 connect: list[str] | None = None) -> zenoh.Config:
    """A zenoh.Config from a BusConfig (explicit endpoints, scouting off unless asked)."""
    conf = zenoh.Config.from_file(bus.zenoh_config) if bus.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", json.dumps(bus.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast))
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if bus.user:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(bus.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(bus.password))
    return conf


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def anchor_is_up(port: int, host: str = "127.0.0.1") -> bool:
    """Whether something listens on the embedded-default port."""
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def open_session(bus: BusConfig, *, take_anchor: bool = True) -> zenoh.Session:
    """Open a session. With no endpoints configured (the embedded default), listen on
    tcp/127.0.0.1:PORT if it is free, otherwise connect to whoever holds it.

    Short-lived tools pass ``take_anchor=False``: they only connect (Zenoh keeps retrying
    until a node comes up), since a tool that held the port and then exited would leave
    the nodes without their meeting point.
    """
    if bus.listen or bus.connect or bus.mode != "peer":
        return zenoh.open(zenoh_config(bus, bus.listen or None, bus.connect))
    anchor = f"tcp/127.0.0.1:{bus.port}"
    if take_anchor:
        try:
            return zenoh.open(zenoh_config(bus, [anchor], []))
        except zenoh.ZError as err:
            if "in use" not in str(err):
                raise
    return zenoh.open(zenoh_config(bus, ["tcp/127.0.0.1:0"], [anchor]))


# --------------------------------------------------------------------------- the gated loop

class _GatedSelector(selectors.DefaultSelector):  # type: ignore[misc,valid-type]
    """The loop's selector: opens the gate while the loop sleeps, closes it on waking."""

    def __init__(self, gate: threading.Lock) -> None:
        super().__init__()
        self._gate = gate

    def select(self, timeout: float | None = None) -> list[Any]:
        if timeout is not None and timeout <= 0:
            return super().select(timeout)  # callbacks are ready: the loop is not idle
        self._gate.release()
        try:
            return super().select(timeout)
        finally:
            self._gate.acquire()


class GatedEventLoop(asyncio.SelectorEventLoop):
    """An event loop another thread may borrow while it sleeps (``run_while_idle``).

    The gate is held by the loop's thread except while it waits in ``select`` with
    nothing ready to run, so whatever runs through ``run_while_idle`` never overlaps
    a callback or a task step of this loop.
    """

    def __init__(self) -> None:
        self.gate = threading.Lock()
        self.gate.acquire()  # held until the loop first sleeps
        super().__init__(selector=_GatedSelector(self.gate))

    def run_while_idle(self, fn: Callable[..., None], *args: Any) -> bool:
        """Run ``fn(*args)`` now, on the calling thread, if the loop is asleep; False (and
        nothing run) if it is busy or in debug mode. ``fn`` sees this loop as the running
        one, so it may set events and futures or create tasks; the loop is woken if it did."""
        if self.get_debug():  # asyncio's debug mode refuses loop calls from other threads
            return False
        if not self.gate.acquire(blocking=False):
            return False
        # Private, but stable since 3.4: the loop's ready queue and timer heap tell
        # whether fn scheduled anything; the loop sleeps on until woken if so.
        ready, timers = len(self._ready), len(self._scheduled)  # type: ignore[attr-defined]
        outer = asyncio.events._get_running_loop()  # the calling thread's own loop, if any
        asyncio.events._set_running_loop(self)
        try:
            fn(*args)
        finally:
            asyncio.events._set_running_loop(outer)
            if len(self._ready) != ready or len(self._scheduled) != timers:  # type: ignore[attr-defined]
                self._write_to_self()  # type: ignore[attr-defined]
            self.gate.release()
        return True


def run_node(main: Awaitable[Any]) -> Any:
    """``asyncio.run`` on a :class:`GatedEventLoop`: how ``lfd`` runs nodes."""
    with asyncio.Runner(loop_factory=GatedEventLoop) as runner:
        return runner.run(main)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- inboxes

Delivery = Literal["latest", "fifo"]


class LatestInbox:
    """Keeps only the newest message per key; ``get`` waits for one not yet taken."""

    def __init__(self) -> None:
        self._items: dict[str, Message] = {}
        self._event = asyncio.Event()
        self.overwritten = 0

    def put(self, key: str, msg: Message) -> None:
        if key in self._items:
            self.overwritten += 1
        self._items[key] = msg
        self._event.set()

    async def get(self) -> tuple[str, Message]:
        while not self._items:
            self._event.clear()
            await self._event.wait()
        key = next(iter(self._items))
        return key, self._items.pop(key)


class FifoInbox:
    """Every message in arrival order. Bounded; overflow is counted, never silent."""

    def __init__(self, maxsize: int = 10_000) -> None:
        self._queue: asyncio.Queue[tuple[str, Message]] = asyncio.Queue(maxsize)
        self.dropped = 0

    def put(self, key: str, msg: Message) -> None:
        try:
            self._queue.put_nowait((key, msg))
        except asyncio.QueueFull:
            self.dropped += 1
            log.error("FIFO inbox full on %s: dropped a message (%d so far)", key, self.dropped)

    async def get(self) -> tuple[str, Message]:
        return await self._queue.get()


Inbox = LatestInbox | FifoInbox


def delivery_for(keys: Keys, key_expr: str) -> Delivery:
    """Latest-value for sensor and status keys, FIFO for everything else (and for
    wildcards spanning several kinds, where losing nothing is the safe choice)."""
    try:
        spec, _ = keys.parse(key_expr.replace("**", "x").replace("*", "x"))
    except LookupError:
        return "fifo"
    return "latest" if spec.kind in ("sensor", "status") else "fifo"


# --------------------------------------------------------------------------- counters

class Counters:
    """Per-key message counts and decode errors, shared by Zenoh threads and the loop.

    ``fold`` maps a key to the one it is counted under (``Keys.counted``: keys with an
    open-ended parameter, such as one per demonstration, share their template's entry), so
    the counts stay bounded however long the node runs and whatever keys arrive."""

    def __init__(self, fold: Callable[[str], str] | None = None) -> None:
        self._lock = threading.Lock()
        self.msgs_in: dict[str, int] = {}
        self.msgs_out: dict[str, int] = {}
        self.decode_errors: dict[str, int] = {}
        self.last_error = ""
        self._logged_keys: set[str] = set()
        self._fold = fold
        self._fold_cache: dict[str, str] = {}  # fold's answers (parsing a key is slow), bounded

    def counted(self, key: str) -> str:
        """The key ``key`` is counted under."""
        if self._fold is None:
            return key
        folded = self._fold_cache.get(key)
        if folded is None:
            folded = self._fold(key)
            if len(self._fold_cache) < _MAX_CACHED_KEYS:
                self._fold_cache[key] = folded
        return folded

    def incoming(self, key: str) -> None:
        self.incoming_counted(self.counted(key))

    def outgoing(self, key: str) -> None:
        self.outgoing_counted(self.counted(key))

    def incoming_counted(self, counted_key: str) -> None:
        """``incoming`` for a key already folded (``counted``): a fixed key's fast path."""
        with self._lock:
            self.msgs_in[counted_key] = self.msgs_in.get(counted_key, 0) + 1

    def outgoing_counted(self, counted_key: str) -> None:
        with self._lock:
            self.msgs_out[counted_key] = self.msgs_out.get(counted_key, 0) + 1

    def bad_payload(self, key: str, reason: str) -> None:
        """Count a rejected payload; log the first one per key (a flood must not flood logs)."""
        key = self.counted(key)
        with self._lock:
            self.decode_errors[key] = self.decode_errors.get(key, 0) + 1
            self.last_error = reason
            first = key not in self._logged_keys
            self._logged_keys.add(key)
        if first:
            log.warning("dropped bad payload (further ones on this key are only counted): %s",
                        reason)

    def snapshot(self) -> tuple[dict[str, int], dict[str, int], dict[str, int], str]:
        with self._lock:
            return (dict(self.msgs_in), dict(self.msgs_out), dict(self.decode_errors),
                    self.last_error)


# --------------------------------------------------------------------------- publishers

# A publisher keeps its encode buffers up to this size (a depth frame is ~1.2 MB); a rare
# bigger message (a demonstration, a model) gets a buffer that is dropped after the put.
_KEEP_BUFFER_BYTES = 4 * 1024 * 1024


class Publisher:
    """A typed publisher: stamps the header (seq, source, time) and counts what it sends."""

    def __init__(self, node: Node, key: str, msg_type: type[Message] | None,
                 express: bool = False) -> None:
        self.key = key
        self.type = msg_type
        self._node = node
        self._seq = itertools.count(1)  # next() is atomic under the GIL: safe from any thread
        # Encode buffers reused across puts: a large message is encoded into memory that is
        # already allocated (and warm) instead of a fresh bytes object each time. A pool, not
        # one buffer, because put may be called from several threads at once.
        self._buffers: list[bytearray] = []
        self._counted = node.counters.counted(key)
        # Bound once: put runs per message, often on a CPU that has just woken up cold.
        self._source = node.name
        self._encode_into = codec.encoder().encode_into
        self._count_out = node.counters.outgoing_counted
        self._pub = node.session.declare_publisher(
            key, express=express,
            congestion_control=zenoh.CongestionControl.BLOCK if node.keys.parse(key)[0].kind
            in ("command", "event") else zenoh.CongestionControl.DROP,
        )
        self._put = self._pub.put

    @property
    def matched(self) -> bool:
        """Some subscriber is reachable (Zenoh's matching status): a put now is delivered."""
        return bool(self._pub.matching_status.matching)

    def put(self, msg: Message, *, restamp: bool = True) -> None:
        """Publish; ``restamp=False`` keeps the header as it is (replay)."""
        if self.type is not None and not isinstance(msg, self.type):
            raise TypeError(f"{self.key} carries {self.type.__name__}, not {type(msg).__name__}")
        if restamp:
            h = msg.header
            msg.header = Header(stamp_ns=h.stamp_ns or self._node.now_ns(),
                                frame_id=h.frame_id, seq=next(self._seq), source=self._source)
        buffers = self._buffers
        try:
            buf = buffers.pop()  # list.pop is atomic under the GIL
        except IndexError:
            buf = bytearray()
        try:
            self._encode_into(msg, buf)
            # Zenoh copies the payload into its own buffer while converting the argument,
            # before put releases the GIL, so buf is free again as soon as put returns.
            self._put(buf)
        finally:
            if len(buf) <= _KEEP_BUFFER_BYTES:
                buffers.append(buf)
        self._count_out(self._counted)

    def undeclare(self) -> None:
        with contextlib.suppress(Exception):
            self._pub.undeclare()


# --------------------------------------------------------------------------- the node

_MAX_CACHED_KEYS = 4096  # concrete keys whose message type a node remembers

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
        run_idle = loop.run_while_idle if inline and isinstance(loop, GatedEventLoop) else None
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
        if len(self._types) < _MAX_CACHED_KEYS:  # wildcards could match unboundedly many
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
                        config_json=json.dumps(dataclasses.asdict(self.config), default=str))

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
