"""Recorder (every message on chosen keys into an MCAP file) and replay (back onto the bus)."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from protocol import codec
from protocol.messages import CameraFrame
from services.recorder.mcap_io import McapRecorder, first_log_time, read_recording
from services.runtime import Node, NodeConfig, Publisher


@dataclass
class RecorderConfig(NodeConfig):
    output: str = "session.mcap"  # the MCAP file to write
    keys: str = ""  # key expression to record; empty = lfd/{robot}/**
    duration_s: float = 0.0  # stop after this long; 0 = until stopped
    flush_period_s: float = 1.0  # chunk flush period: what a SIGKILL can lose at most
    camera_rate_hz: float = 2.0  # camera frames kept per camera key per second (0 = every one: ~10 MB/s)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.duration_s < 0 or self.flush_period_s <= 0:
            raise ValueError("duration_s must be >= 0 and flush_period_s > 0")
        if not (self.camera_rate_hz >= 0 and math.isfinite(self.camera_rate_hz)):
            raise ValueError(f"camera_rate_hz must be >= 0, got {self.camera_rate_hz}")


class RecorderNode(Node):
    """Subscribes to ``lfd/**`` (or the given expression) and writes every message."""

    kind = "recorder"
    Config = RecorderConfig
    inputs = ("*",)
    config: RecorderConfig

    async def setup(self) -> None:
        self.recorder = McapRecorder(self.config.output, flush_period_s=self.config.flush_period_s)
        self.camera_skipped = 0  # frames left out by camera_rate_hz
        self._camera_last: dict[str, float] = {}  # key -> stamp (s) of the last frame kept
        self.subscribe_raw(self.config.keys or self.keys.everything, self._on_payload)

    def _on_payload(self, key: str, payload: bytes) -> None:
        msg_type = self.keys.type_of(key)
        if msg_type is None:
            return
        msg = codec.decode(payload, msg_type, key)
        rate = self.config.camera_rate_hz
        if rate and msg_type is CameraFrame:
            # By stamp, so a replay at any speed keeps the same frames.
            t = msg.header.stamp_ns * 1e-9
            last = self._camera_last.get(key)
            if last is not None and 0.0 <= t - last < 1.0 / rate:
                self.camera_skipped += 1
                return
            self._camera_last[key] = t
        self.recorder.write(key, msg)

    async def main(self) -> None:
        started = time.monotonic()
        while not self.config.duration_s or time.monotonic() - started < self.config.duration_s:
            await asyncio.sleep(min(self.config.flush_period_s, 0.2))
            self.recorder.flush()

    async def teardown(self) -> None:
        self.recorder.close()
        self.log.info("recorded %d messages to %s (%d camera frames left out by camera_rate_hz)",
                      self.recorder.count, self.config.output, self.camera_skipped)


@dataclass
class ReplayConfig(NodeConfig):
    input: str = ""  # the MCAP file to play
    speed: float = 1.0  # 1 = original timing, 2 = twice as fast
    fast: bool = False  # ignore timing: as fast as possible
    keys: list[str] | None = None  # only keys matching these key expressions (wildcards allowed); None = all
    start_s: float = 0.0  # skip what was logged in the first S seconds of the recording
    end_s: float = 0.0  # stop at S seconds into the recording (0 = play to the end)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.input:
            raise ValueError("input: an MCAP file is needed")
        if not self.speed > 0 or not math.isfinite(self.speed):
            raise ValueError(f"speed must be a positive factor, got {self.speed!r}")
        if not self.start_s >= 0 or not math.isfinite(self.start_s):
            raise ValueError(f"start_s must be >= 0 seconds, got {self.start_s!r}")
        if not self.end_s >= 0 or not math.isfinite(self.end_s):
            raise ValueError(f"end_s must be >= 0 seconds (0: to the end), got {self.end_s!r}")
        if self.end_s and self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must come after start_s ({self.start_s})")
        for expr in self.keys or ():
            try:
                zenoh.KeyExpr(expr)
            except zenoh.ZError as err:
                why = str(err).split(" at /")[0]  # zenoh appends its Rust source location
                raise ValueError(f"keys: {expr!r} is not a key expression ({why})") from None

    def key_filter(self) -> Callable[[str], bool] | None:
        """A predicate on recorded keys, or None for all of them."""
        if not self.keys:
            return None
        exprs = [zenoh.KeyExpr(e) for e in self.keys]
        verdicts: dict[str, bool] = {}  # a recording has a few dozen keys: decide each once

        def wanted(key: str) -> bool:
            v = verdicts.get(key)
            if v is None:
                v = verdicts[key] = any(e.intersects(zenoh.KeyExpr(key)) for e in exprs)
            return v
        return wanted


class ReplayNode(Node):
    """Republishes a recording with its original relative timing (or faster), headers intact."""

    kind = "replay"
    Config = ReplayConfig
    outputs = ("*",)
    config: ReplayConfig

    async def main(self) -> int:
        publishers: dict[str, Publisher] = {}
        await asyncio.sleep(0.5)  # let subscribers' routes reach us before the first put
        wall0 = time.monotonic()
        log0: int | None = None
        count = 0
        cfg = self.config
        start_ns = end_ns = None
        if cfg.start_s or cfg.end_s:
            t0 = first_log_time(cfg.input)
            if t0 is not None:
                start_ns = t0 + round(cfg.start_s * 1e9)
                end_ns = t0 + round(cfg.end_s * 1e9) if cfg.end_s else None
        for rec in read_recording(cfg.input, keys=cfg.key_filter(), start_ns=start_ns,
                                  end_ns=end_ns):
            if log0 is None:
                log0 = rec.log_time_ns
            if not self.config.fast:
                due = wall0 + (rec.log_time_ns - log0) / 1e9 / self.config.speed
                delay = due - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
            pub = publishers.get(rec.key)
            if pub is None:
                pub = publishers[rec.key] = self.publisher(rec.key)
            pub.put(rec.message, restamp=False)
            count += 1
            if count % 256 == 0:
                await asyncio.sleep(0)  # keep health and signals alive on long fast replays
        await asyncio.sleep(0.2)  # let the last samples leave
        self.log.info("replayed %d messages from %s", count, self.config.input)
        return 0
