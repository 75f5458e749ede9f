"""MCAP files of lfd messages: one JSON channel per key, each with its message's JSON schema.

Camera frames are written under the schema name ``foxglove.RawImage`` (our CameraFrame
already uses its field names; we add ``timestamp`` and ``frame_id``) so Foxglove shows
them as images. Each channel's metadata names the lfd message type, so replay decodes
every message back into exactly what was recorded.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from protocol import codec
from protocol.messages import CameraFrame, Message

log = logging.getLogger("lfd.recorder")

FLUSH_PERIOD_S = 1.0  # close a chunk at least this often: a SIGKILL loses at most this much
PROFILE = "lfd"


FOXGLOVE_IMAGE_EXTRAS = ("timestamp", "frame_id")  # RawImage fields CameraFrame lacks


def _foxglove_image_schema() -> dict:
    schema = codec.json_schema(CameraFrame)
    definition = schema["$defs"]["CameraFrame"]
    definition["properties"]["timestamp"] = {
        "type": "object",
        "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
    }
    definition["properties"]["frame_id"] = {"type": "string"}
    schema["title"] = "foxglove.RawImage"
    return schema


class McapRecorder:
    """Writes messages to one MCAP file; thread-safe; flushes a chunk every second."""

    def __init__(self, path: str | Path, *, flush_period_s: float = FLUSH_PERIOD_S) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, compression=CompressionType.NONE)
        self._writer.start(profile=PROFILE, library="lfd-assembly")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._lock = threading.Lock()
        self._flush_period = flush_period_s
        self._last_flush = time.monotonic()
        self.count = 0
        self._closed = False

    def _channel(self, key: str, msg: Message) -> int:
        cid = self._channels.get(key)
        if cid is not None:
            return cid
        type_name = type(msg).__name__
        is_image = isinstance(msg, CameraFrame)
        schema_name = "foxglove.RawImage" if is_image else f"lfd.{type_name}"
        sid = self._schemas.get(schema_name)
        if sid is None:
            schema = _foxglove_image_schema() if is_image else codec.json_schema(type(msg))
            sid = self._writer.register_schema(schema_name, "jsonschema",
                                               json.dumps(schema).encode())
            self._schemas[schema_name] = sid
        cid = self._writer.register_channel(key, "json", sid, metadata={"lfd_type": type_name})
        self._channels[key] = cid
        return cid

    def write(self, key: str, msg: Message, log_time_ns: int | None = None) -> None:
        """Append one message; ``log_time_ns`` defaults to now (the receive time)."""
        obj = codec.to_json_obj(msg)
        if isinstance(msg, CameraFrame):
            stamp = msg.header.stamp_ns
            obj["timestamp"] = {"sec": stamp // 1_000_000_000, "nsec": stamp % 1_000_000_000}
            obj["frame_id"] = msg.camera  # (FOXGLOVE_IMAGE_EXTRAS)
        data = json.dumps(obj, separators=(",", ":")).encode()
        log_time = log_time_ns if log_time_ns is not None else time.time_ns()
        with self._lock:
            if self._closed:
                return
            cid = self._channel(key, msg)
            self._writer.add_message(cid, log_time=log_time, data=data,
                                     publish_time=msg.header.stamp_ns or log_time,
                                     sequence=msg.header.seq)
            self.count += 1
            if time.monotonic() - self._last_flush >= self._flush_period:
                self._flush_locked()

    def _flush_locked(self) -> None:
        self._writer.flush()
        self._last_flush = time.monotonic()

    def flush(self) -> None:
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()
            self._file.close()


@dataclass(frozen=True)
class Recorded:
    """One message read back from a recording."""

    key: str
    log_time_ns: int
    message: Message


KeyFilter = set[str] | Callable[[str], bool]


MCAP_MAGIC = b"\x89MCAP0\r\n"


def check_mcap(path: str | Path) -> None:
    """Raise ValueError naming the file unless it begins as an MCAP file does."""
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise ValueError(f"{path} is not an MCAP file (it does not begin with the MCAP magic)")


class _Records:
    """(schema, channel, record) in file order, up to the last complete chunk of a file cut
    short (a recorder killed mid-write): the truncation is logged, not raised. After the
    loop, ``complete`` says whether the file ended properly (its footer was read)."""

    def __init__(self, path: str | Path) -> None:
        self.path = path
        self.complete = False

    def __iter__(self) -> Iterator[tuple[object, object, object]]:
        check_mcap(self.path)  # garbage is an error, not a recording cut short at byte 0
        with open(self.path, "rb") as f:
            it = NonSeekingReader(f).iter_messages(log_time_order=False)
            while True:
                try:
                    yield next(it)
                except StopIteration:
                    self.complete = True
                    return
                except Exception as err:  # mcap raises several types on a cut-off tail
                    log.info("%s ends early (%s): read what was complete", self.path, err)
                    return


def read_recording(path: str | Path, *, keys: KeyFilter | None = None,
                   start_ns: int | None = None, end_ns: int | None = None) -> Iterator[Recorded]:
    """Every message in file order, optionally only on ``keys`` (a set of keys, or a
    predicate on the key) and logged in [``start_ns``, ``end_ns``]. A file cut short is read
    up to its last complete chunk. Filtering happens before decoding."""
    wanted = keys.__contains__ if isinstance(keys, set | frozenset) else keys
    for schema, channel, record in _Records(path):
        if wanted is not None and not wanted(channel.topic):
            continue
        if (start_ns is not None and record.log_time < start_ns) or (
                end_ns is not None and record.log_time > end_ns):
            continue
        type_name = channel.metadata.get("lfd_type", "")
        try:
            cls = codec.message_type(type_name)
            data = record.data
            if schema is not None and schema.name == "foxglove.RawImage":
                # Drop the two fields added for Foxglove (messages refuse unknown ones).
                obj = json.loads(data)
                for extra in FOXGLOVE_IMAGE_EXTRAS:
                    obj.pop(extra, None)
                data = json.dumps(obj).encode()
            msg = codec.from_json(data, cls, channel.topic)
        except (ValueError, codec.DecodeError) as err:
            log.warning("skipping a message on %s: %s", channel.topic, err)
            continue
        yield Recorded(channel.topic, record.log_time, msg)


def first_log_time(path: str | Path) -> int | None:
    """Log time (ns) of the file's first message, None for a file without messages."""
    for _, _, record in _Records(path):
        return record.log_time
    return None


@dataclass(frozen=True)
class ChannelInfo:
    """One key of a recording: its message type, how many messages, when, how many bytes."""

    key: str
    type_name: str
    count: int
    first_ns: int
    last_ns: int
    nbytes: int  # as stored (JSON), before chunk compression

    @property
    def rate_hz(self) -> float | None:
        """Messages per second between the first and the last (None for fewer than two)."""
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else None


@dataclass(frozen=True)
class RecordingInfo:
    """What a recording holds (``lfd info``)."""

    path: str
    file_bytes: int
    complete: bool  # False: the file was cut short (read up to its last complete chunk)
    messages: int
    start_ns: int | None  # log time of the first message (wall clock, ns)
    end_ns: int | None
    channels: tuple[ChannelInfo, ...]

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None or self.end_ns is None else (self.end_ns - self.start_ns) / 1e9


def recording_info(path: str | Path) -> RecordingInfo:
    """Read the whole file once (about 0.3 GB/s here, no decoding) and count per channel."""
    records = _Records(path)
    counts: dict[str, list] = {}  # key -> [type, count, first, last, bytes]
    start = end = None
    for _, channel, record in records:
        t = record.log_time
        c = counts.get(channel.topic)
        if c is None:
            c = counts[channel.topic] = [channel.metadata.get("lfd_type", ""), 0, t, t, 0]
        c[1] += 1
        c[2] = min(c[2], t)
        c[3] = max(c[3], t)
        c[4] += len(record.data)
        start = t if start is None else min(start, t)
        end = t if end is None else max(end, t)
    channels = tuple(ChannelInfo(key, *c) for key, c in sorted(counts.items()))
    return RecordingInfo(str(path), Path(path).stat().st_size, records.complete,
                         sum(ch.count for ch in channels), start, end, channels)
