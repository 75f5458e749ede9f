"""The gated event loop: another thread borrows it only while it sleeps."""

from __future__ import annotations

import asyncio
import threading
import time

from services.runtime import GatedEventLoop, run_node


def _in_thread(fn) -> threading.Thread:
    t = threading.Thread(target=fn, daemon=True)
    t.start()
    return t


def test_tests_run_on_the_gated_loop() -> None:
    async def which() -> type:
        return type(asyncio.get_running_loop())

    assert run_node(which()) is GatedEventLoop


async def test_this_test_runs_on_the_gated_loop() -> None:
    """conftest's policy: pytest-asyncio's loops are gated too."""
    assert isinstance(asyncio.get_running_loop(), GatedEventLoop)


def test_borrowed_while_idle_with_the_loop_running_there() -> None:
    async def body() -> tuple[bool, object, float]:
        loop = asyncio.get_running_loop()
        assert isinstance(loop, GatedEventLoop)
        fut: asyncio.Future[object] = loop.create_future()
        ran: list[bool] = []

        def inside() -> None:
            fut.set_result(asyncio.get_running_loop())  # the loop is "running" here

        def borrow() -> None:
            time.sleep(0.1)  # the loop is asleep in select by now
            ran.append(loop.run_while_idle(inside))

        t0 = time.monotonic()
        _in_thread(borrow)
        seen = await asyncio.wait_for(fut, 5)  # woken although nothing was written to it
        return ran == [True], seen is loop, time.monotonic() - t0

    ok, same_loop, elapsed = run_node(body())
    assert ok and same_loop
    assert elapsed < 1.0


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
    """The loop sleeps with a 5 s timeout; a 50 ms timer set from the borrowed loop must
    fire on time, not after the sleep."""

    async def body() -> float:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[float] = loop.create_future()

        def borrow() -> None:
            time.sleep(0.1)
            assert loop.run_while_idle(loop.call_later, 0.05, fut.set_result, time.monotonic())

        _in_thread(borrow)
        t0 = await asyncio.wait_for(fut, 5)
        return time.monotonic() - t0

    assert run_node(body()) < 1.0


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
