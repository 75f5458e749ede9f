"""Rate, jitter, size, losses and stamp age of the messages on some keys (`lfd stats KEY`).

What a person running the daemons asks first: is the skeleton arriving at 30 Hz, do joint
states come every 10 ms or in bursts, did anything get lost between a publisher and here,
how old is a message when it arrives. This module is the pure part (arrival times and payloads
in, figures out); ``lfd stats`` in lfd/bus_tools.py subscribes and prints.

Losses come from the headers: every typed publisher numbers its messages (``header.seq``,
1, 2, 3, ... per publisher), so a jump from 41 to 44 means two messages never arrived here
(dropped by a sensor stream's congestion control, or by this subscriber falling behind). A
publisher that restarts begins again at 1, which is counted as a restart, not a loss.

Stamp age is the wall clock at arrival minus ``header.stamp_ns``: the latency from the
stamp to here when both are on one machine's clock (or on synchronised clocks). Messages
stamped with the simulator's clock are not comparable with the wall clock; when a stream's
ages are over :data:`WALL_CLOCK_TOLERANCE_S` the age is reported as absent.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from protocol import codec
from protocol.keys import Keys

# Stamps further than this from the wall clock are taken to be from another clock (the
# simulator's): their age would be meaningless.
WALL_CLOCK_TOLERANCE_S = 60.0
# Distinct keys tracked one by one; further keys are counted together (a wildcard over keys
# with one segment per demonstration must not grow without bound).
MAX_KEYS = 512
OTHER_KEYS = "(other keys)"
# Distinct sources (publishers) whose sequence numbers are followed per key.
MAX_SOURCES = 64


@dataclass
class _Arrival:
    t: float  # s, monotonic clock at arrival
    nbytes: int
    age_s: float | None  # wall clock at arrival minus the header stamp


@dataclass
class StreamStats:
    """One key's messages over a sliding window of ``window_s`` seconds, plus totals since the
    first message (count, bytes, losses by sequence number, decode errors)."""

    window_s: float = 5.0
    type_name: str = ""
    total: int = 0
    total_bytes: int = 0
    lost: int = 0  # messages skipped by a publisher's sequence numbers
    out_of_order: int = 0  # a sequence number at or below one already seen (not a restart)
    restarts: int = 0  # a publisher began again at seq 1
    decode_errors: int = 0
    last_error: str = ""
    _recent: deque[_Arrival] = field(default_factory=deque, repr=False)
    _last_seq: dict[str, int] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not self.window_s > 0 or not math.isfinite(self.window_s):
            raise ValueError(f"window_s must be a positive number of seconds, got {self.window_s!r}")

    def add(self, t: float, nbytes: int, *, seq: int = 0, source: str = "",
            age_s: float | None = None, type_name: str = "") -> None:
        """A message of ``nbytes`` arrived at monotonic time ``t`` with header ``seq`` and
        ``source`` (seq 0: not numbered); ``age_s`` is its stamp's age if known."""
        self.total += 1
        self.total_bytes += nbytes
        if type_name:
            self.type_name = type_name
        self._recent.append(_Arrival(t, nbytes, age_s))
        self._expire(t)
        if seq > 0:
            self._follow_seq(source, seq)

    def add_error(self, t: float, nbytes: int, error: str) -> None:
        """A payload that did not decode: it counts as traffic and as an error."""
        self.decode_errors += 1
        self.last_error = error
        self.add(t, nbytes)

    def _follow_seq(self, source: str, seq: int) -> None:
        last = self._last_seq.get(source)
        if last is None:
            if len(self._last_seq) >= MAX_SOURCES:
                return
        elif seq == 1 and last > 1:
            self.restarts += 1
        elif seq > last + 1:
            self.lost += seq - last - 1
        elif seq <= last:
            self.out_of_order += 1
            return  # keep the highest number seen
        self._last_seq[source] = seq

    def _expire(self, now: float) -> None:
        recent = self._recent
        while recent and recent[0].t < now - self.window_s:
            recent.popleft()

    def summary(self, now: float) -> dict[str, float | int | str | None]:
        """Figures over the window ending at ``now`` (rates need two messages in it)."""
        self._expire(now)
        recent = list(self._recent)
        n = len(recent)
        out: dict[str, float | int | str | None] = {
            "type": self.type_name, "n_window": n, "rate_hz": None, "gap_p50_ms": None,
            "gap_max_ms": None, "bytes_mean": None, "bandwidth_kb_s": None,
            "age_p50_ms": None, "age_max_ms": None, "total": self.total, "lost": self.lost,
            "out_of_order": self.out_of_order, "restarts": self.restarts,
            "decode_errors": self.decode_errors, "last_error": self.last_error,
        }
        if n == 0:
            return out
        sizes = [a.nbytes for a in recent]
        out["bytes_mean"] = float(np.mean(sizes))
        if n >= 2:
            times = np.array([a.t for a in recent])
            span = float(times[-1] - times[0])
            if span > 0:
                out["rate_hz"] = (n - 1) / span
                # Bytes after the first arrival, over the time they took to arrive.
                out["bandwidth_kb_s"] = sum(sizes[1:]) / span / 1000.0
            gaps = np.diff(times) * 1000.0
            out["gap_p50_ms"] = float(np.median(gaps))
            out["gap_max_ms"] = float(gaps.max())
        ages = [a.age_s for a in recent if a.age_s is not None]
        if ages and float(np.median(np.abs(ages))) <= WALL_CLOCK_TOLERANCE_S:
            out["age_p50_ms"] = float(np.median(ages)) * 1000.0
            out["age_max_ms"] = float(max(ages)) * 1000.0
        return out


class BusStats:
    """``StreamStats`` per key, at most :data:`MAX_KEYS` of them (the rest are pooled)."""

    def __init__(self, window_s: float = 5.0) -> None:
        StreamStats(window_s)  # validates the window
        self.window_s = window_s
        self.streams: dict[str, StreamStats] = {}

    def stream(self, key: str) -> StreamStats:
        s = self.streams.get(key)
        if s is None:
            if len(self.streams) >= MAX_KEYS:
                key = OTHER_KEYS
                s = self.streams.get(key)
            if s is None:
                s = self.streams[key] = StreamStats(self.window_s)
        return s

    def take(self, keys: Keys, t: float, wall_ns: int, key: str, payload: bytes) -> None:
        """A payload that arrived on ``key`` at monotonic ``t`` (wall clock ``wall_ns``)."""
        stream = self.stream(key)
        try:
            msg_type = keys.type_of(key)
        except LookupError as err:
            stream.add_error(t, len(payload), str(err))
            return
        if msg_type is None:  # alive/{node}: liveliness tokens, no typed payload
            stream.add(t, len(payload))
            return
        try:
            msg = codec.decode(payload, msg_type, key)
        except codec.DecodeError as err:
            stream.add_error(t, len(payload), str(err))
            return
        h = msg.header
        age = (wall_ns - h.stamp_ns) / 1e9 if h.stamp_ns else None
        stream.add(t, len(payload), seq=h.seq, source=h.source, age_s=age,
                   type_name=msg_type.__name__)

    def summaries(self, now: float) -> dict[str, dict[str, float | int | str | None]]:
        return {key: self.streams[key].summary(now) for key in sorted(self.streams)}


def _fmt(v: float | int | str | None, spec: str) -> str:
    """``v`` formatted by ``spec``, or a dash right-aligned in the same width."""
    return format(v, spec) if v is not None else "-".rjust(int(spec.split(".")[0] or 0))


def format_table(summaries: dict[str, dict[str, float | int | str | None]],
                 keys: Keys | None = None) -> str:
    """A table a person reads: one line per key (relative to ``keys``' robot if given)."""
    short = {key: keys.relative(key) if keys else key for key in summaries}
    w = max([len("key"), *map(len, short.values())])
    head = (f"{'key':<{w}} {'type':<16} {'Hz':>7} {'gap p50':>8} {'gap max':>8} {'bytes':>8} "
            f"{'kB/s':>8} {'age p50':>8} {'lost':>5} {'errors':>6}")
    lines = [head, "-" * len(head)]
    for key, s in summaries.items():
        lines.append(
            f"{short[key]:<{w}} {str(s['type'])[:16]:<16} {_fmt(s['rate_hz'], '7.1f')} "
            f"{_fmt(s['gap_p50_ms'], '8.1f')} {_fmt(s['gap_max_ms'], '8.1f')} "
            f"{_fmt(s['bytes_mean'], '8.0f')} {_fmt(s['bandwidth_kb_s'], '8.1f')} "
            f"{_fmt(s['age_p50_ms'], '8.2f')} {s['lost']:>5} {s['decode_errors']:>6}")
    return "\n".join(lines)
