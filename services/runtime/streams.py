"""Zenoh callbacks into asyncio: latest-value and FIFO inboxes, counters and publishers."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import zenoh

from protocol import codec
from protocol.keys import Keys
from protocol.messages import Header, Message

log = logging.getLogger("lfd")

if TYPE_CHECKING:
    from services.runtime.node import Node

MAX_CACHED_KEYS = 4096  # concrete keys whose message type a node (or a counter) remembers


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
            if len(self._fold_cache) < MAX_CACHED_KEYS:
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
