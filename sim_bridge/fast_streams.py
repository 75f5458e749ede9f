"""The sim thread's fast publishers (see the :mod:`sim_bridge.node` doc, "Cost"): the 100 Hz
streams and the truth are encoded from plain dicts with the messages' field names rather
than built as validated ``msgspec`` structs (construction-time validation alone cost ~130 us
per 10 ms tick, a quarter of the physics): one reused header dict, counts folded into the
health counters when they are read rather than a lock per message (a byte template rewritten
in place measured slower). Receivers validate on decode as always."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np
import zenoh

from services.runtime import Counters

if TYPE_CHECKING:
    from sim_bridge.node import SimBridgeNode


class StreamCounters(Counters):
    """Counters that also tell the node about every undecodable payload (to refuse commands),
    and that add the sim thread's :class:`RawOut` counts when read (so the 100 Hz streams
    take no lock per message)."""

    def __init__(self, on_bad: Any, fold: Callable[[str], str]) -> None:
        super().__init__(fold)
        self._on_bad = on_bad
        self._raw: list[RawOut] = []
        self._folded: dict[str, int] = {}

    def bad_payload(self, key: str, reason: str) -> None:
        super().bad_payload(key, reason)
        self._on_bad(key, reason)

    def track(self, out: RawOut) -> None:
        """Count what ``out`` sends (its ``sent`` is only written by the sim thread)."""
        self._raw.append(out)

    def snapshot(self) -> tuple[dict[str, int], dict[str, int], dict[str, int], str]:
        with self._lock:
            for out in self._raw:
                sent = out.sent  # one read: the sim thread may be incrementing it
                new = sent - self._folded.get(out.key, 0)
                if new:
                    self.msgs_out[out.key] = self.msgs_out.get(out.key, 0) + new
                    self._folded[out.key] = sent
        return super().snapshot()


_encode = msgspec.msgpack.Encoder().encode  # thread-safe (msgspec >= 0.16); sim thread only


class RawOut:
    """A publisher for the sim thread's streams (see the module doc): encodes a dict with the
    message's field names and fills the header like ``Publisher.put``. Counts in ``sent``
    (read by :meth:`StreamCounters.snapshot`)."""

    def __init__(self, node: SimBridgeNode, key: str, frame_id: str = "") -> None:
        self.key = key
        self.sent = 0
        # One header dict, restamped per message: it is encoded before the next one.
        self._header = {"stamp_ns": 0, "frame_id": frame_id, "seq": 0, "source": node.name}
        self._pub = node.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        node.counters.track(self)

    def put(self, body: dict[str, Any], stamp_ns: int) -> None:
        h = self._header
        h["stamp_ns"] = stamp_ns
        h["seq"] = seq = self.sent + 1
        body["header"] = h
        self._pub.put(_encode(body))
        self.sent = seq

    def undeclare(self) -> None:
        with contextlib.suppress(Exception):
            self._pub.undeclare()


def array_dict(a: np.ndarray) -> dict[str, Any]:
    """A float64 vector as an NDArray dict (little-endian: checked at import)."""
    return {"data": a.tobytes(), "shape": [a.shape[0]], "dtype": "<f8"}


assert sys.byteorder == "little", "the bridge's fast encoders assume a little-endian host"
