"""The gated event loop: another thread borrows it only while it sleeps."""

from __future__ import annotations

import asyncio
import logging
import threading
import time

import numpy as np
import pytest

from protocol.arrays import NDArray
from protocol.messages import Header, SkeletonFrame
from services.runtime import BusConfig, GatedEventLoop, Node, gated_loop, run_node
from tests.helpers import running, until


def _in_thread(fn) -> threading.Thread:
    t = threading.Thread(target=fn, daemon=True)
    t.start()
    return t


def _borrow_when_asleep(loop: GatedEventLoop, fn, *args) -> bool:
    """Lend the loop to ``fn`` as soon as it sleeps (a few seconds at most): the state the
    borrowing tests need, without guessing how long the loop takes to get there."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        if loop.run_while_idle(fn, *args):
            return True
        time.sleep(0.001)
    return False


def _count_wakeups(loop: GatedEventLoop) -> list[int]:
    """Count the loop's self-pipe writes (what wakes it from ``select``) from now on."""
    count = [0]
    write = loop._write_to_self

    def counting() -> None:
        count[0] += 1
        write()

    loop._write_to_self = counting  # type: ignore[method-assign]
    return count


def test_tests_run_on_the_gated_loop() -> None:
    async def which() -> type:
        return type(asyncio.get_running_loop())

    assert run_node(which()) is GatedEventLoop


async def test_this_test_runs_on_the_gated_loop() -> None:
    """conftest's policy: pytest-asyncio's loops are gated too."""
    assert isinstance(asyncio.get_running_loop(), GatedEventLoop)


def test_borrowed_while_idle_with_the_loop_running_there() -> None:
    async def body() -> tuple[bool, object, int]:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, GatedEventLoop)
        fut: asyncio.Future[object] = loop.create_future()
        ran: list[bool] = []
        wakeups = _count_wakeups(loop)

        def inside() -> None:
            fut.set_result(asyncio.get_running_loop())  # the loop is "running" here

        def borrow() -> None:
            ran.append(_borrow_when_asleep(loop, inside))

        _in_thread(borrow)
        seen = await asyncio.wait_for(fut, 5)
        return ran == [True], seen is loop, wakeups[0]

    ok, same_loop, wakeups = run_node(body())
    assert ok and same_loop
    # The borrowed run scheduled the future's callbacks, so it woke the loop itself (the
    # loop would otherwise sleep on until wait_for's 5 s timer).
    assert wakeups == 1


def test_refused_while_the_loop_is_busy() -> None:
    async def body() -> list[bool]:
        loop = asyncio.get_running_loop()
        ran: list[bool] = []
        started = threading.Event()

        def borrow() -> None:
            started.wait(2)
            ran.append(loop.run_while_idle(lambda: None))

        t = _in_thread(borrow)
        started.set()
        time.sleep(0.2)  # busy: the loop runs this coroutine step
        t.join(2)
        return ran

    assert run_node(body()) == [False]


def test_a_timer_set_while_borrowed_wakes_the_loop() -> None:
    """The loop sleeps with a 5 s timeout; a timer set from the borrowed loop must wake it
    (so that it sleeps only until the new timer), not wait for that sleep to end."""

    async def body() -> tuple[bool, int, str]:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[str] = loop.create_future()
        lent: list[bool] = []
        wakeups = _count_wakeups(loop)

        def borrow() -> None:
            lent.append(_borrow_when_asleep(loop, loop.call_later, 0.05, fut.set_result, "fired"))

        _in_thread(borrow)
        fired = await asyncio.wait_for(fut, 5)
        return lent == [True], wakeups[0], fired

    lent, wakeups, fired = run_node(body())
    assert lent and fired == "fired"
    assert wakeups == 1  # the timer heap grew during the borrowed run: the loop was woken


def test_never_overlaps_loop_code() -> None:
    """Loop callbacks and borrowed runs both yield the GIL midway (time.sleep); a borrowed
    run must never see a loop callback in progress, nor the other way round."""

    async def body() -> tuple[int, int, int]:
        loop = asyncio.get_running_loop()
        inside = {"loop": False, "borrowed": False}
        overlaps = [0]
        stop = threading.Event()
        counts = {True: 0, False: 0}

        def borrowed() -> None:
            inside["borrowed"] = True
            overlaps[0] += inside["loop"]
            time.sleep(0.0002)
            overlaps[0] += inside["loop"]
            inside["borrowed"] = False

        def borrow() -> None:
            while not stop.is_set():
                counts[loop.run_while_idle(borrowed)] += 1
                time.sleep(0.0001)

        t = _in_thread(borrow)
        for _ in range(300):
            inside["loop"] = True
            overlaps[0] += inside["borrowed"]
            time.sleep(0.0002)  # lets the other thread try
            overlaps[0] += inside["borrowed"]
            inside["loop"] = False
            await asyncio.sleep(0.001)
        stop.set()
        t.join(2)
        return overlaps[0], counts[True], counts[False]

    overlaps, borrowed, refused = run_node(body())
    assert overlaps == 0
    assert borrowed > 0 and refused > 0  # both paths were taken


def test_never_borrowed_in_debug_mode() -> None:
    """asyncio's debug mode checks that loop calls come from the loop's thread: inline runs
    would trip it, so the loop is then never lent."""

    async def body() -> list[bool]:
        loop = asyncio.get_running_loop()
        loop.set_debug(True)
        ran: list[bool] = []

        def borrow() -> None:
            ran.append(loop.run_while_idle(lambda: None))

        t = _in_thread(borrow)
        await asyncio.sleep(0.2)  # asleep in select the whole time
        t.join(2)
        return ran

    assert run_node(body()) == [False]


# --------------------------------------------------------------------------- the fallback

class _Source(Node):
    kind = "gated_source"
    outputs = ("skeleton_raw",)

    async def setup(self) -> None:
        self.pub = self.publisher(self.keys.skeleton_raw)


class _InlineSink(Node):
    """An inline subscriber that notes which thread ran each message."""

    kind = "gated_sink"
    inputs = ("skeleton_raw",)

    async def setup(self) -> None:
        self.got: list[tuple[int, int]] = []  # (stamp, thread ident)
        self.subscribe(self.keys.skeleton_raw, self.on_frame, delivery="fifo", inline=True)

    def on_frame(self, key: str, frame: SkeletonFrame) -> None:
        self.got.append((frame.header.stamp_ns, threading.get_ident()))


def _relay(bus: BusConfig, n: int = 5) -> tuple[list[int], set[int], int]:
    """Send ``n`` frames, one at a time, to an inline subscriber on a fresh gated loop:
    the stamps it got, the threads that ran its handler and the loop's thread."""

    async def body() -> tuple[list[int], set[int], int]:
        source, sink = _Source(bus=bus), _InlineSink(bus=bus)
        async with running(source, sink, settle_s=0.0):
            for i in range(n):
                source.pub.put(SkeletonFrame(header=Header(stamp_ns=i + 1),
                                             positions=NDArray.of(np.zeros((25, 3))),
                                             states=NDArray.of(np.full(25, 2, np.uint8))))
                # One at a time, so the loop is asleep (the inline case) when each arrives.
                assert await until(lambda i=i: len(sink.got) > i), f"frame {i + 1} never arrived"
        return [s for s, _ in sink.got], {t for _, t in sink.got}, threading.get_ident()

    return run_node(body())


def test_missing_internals_are_named() -> None:
    assert gated_loop.missing_internals(GatedEventLoop()) == []
    assert gated_loop.missing_internals(object()) == [
        "loop._ready", "loop._scheduled", "loop._write_to_self"]


def test_without_the_internals_inline_falls_back_to_the_hand_off(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, bus: BusConfig) -> None:
    """A Python whose asyncio lacks a private function the loop lends itself with: the loop
    says so (flag and one WARNING naming it), is never lent, and an inline subscription
    still gets every message, handed to the loop's thread."""
    monkeypatch.setattr(gated_loop, "_set_running_loop", None)
    monkeypatch.setattr(gated_loop, "_warned_fallback", False)
    caplog.set_level(logging.WARNING, logger="lfd")
    loop = GatedEventLoop()
    try:
        assert loop.inline_fallback == "asyncio.events._set_running_loop"
        assert not loop.run_while_idle(lambda: None)
    finally:
        loop.close()
    stamps, threads, loop_thread = _relay(bus)  # a second fallback loop: no second warning
    assert stamps == [1, 2, 3, 4, 5]
    assert threads == {loop_thread}  # every message came through call_soon_threadsafe
    warnings = [r.getMessage() for r in caplog.records
                if r.levelno == logging.WARNING and "asyncio internals" in r.getMessage()]
    assert len(warnings) == 1 and "asyncio.events._set_running_loop" in warnings[0]


def test_with_the_internals_inline_runs_on_zenohs_thread(bus: BusConfig) -> None:
    """The control for the fallback test: the same relay on a complete loop runs the handler
    on Zenoh's thread (the loop asleep), so that test's thread check can tell the two apart."""
    stamps, threads, loop_thread = _relay(bus)
    assert stamps == [1, 2, 3, 4, 5]
    assert threads - {loop_thread}, "no message was run inline"


def _delivery_of_a_running_node(bus: BusConfig) -> str:
    async def body() -> str:
        sink = _InlineSink(bus=bus)
        async with running(sink, settle_s=0.0):
            return sink.describe().delivery

    return run_node(body())


def test_a_node_tells_lfd_describe_how_its_messages_arrive(
        monkeypatch: pytest.MonkeyPatch, bus: BusConfig) -> None:
    """NodeInfo.delivery: "inline" on a complete gated loop; on the fallback it names what
    was missing, so the weaker path shows on the bus and not only in one log line."""
    assert _delivery_of_a_running_node(bus) == "inline"
    monkeypatch.setattr(gated_loop, "_set_running_loop", None)
    monkeypatch.setattr(gated_loop, "_warned_fallback", False)
    assert _delivery_of_a_running_node(bus) == (
        "hand-off (gated loop unavailable: missing asyncio.events._set_running_loop)")
