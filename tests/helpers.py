"""Helpers for tests: free ports, nodes run as owned tasks, the shared data dir."""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import zenoh

from services.runtime import Node, free_port  # noqa: F401 - re-exported for tests

REPO = Path(__file__).resolve().parents[1]


async def until(pred: Callable[[], object], timeout: float = 5.0) -> bool:
    """Poll ``pred`` every 10 ms until it is true or ``timeout`` s pass; its last value. For
    waiting on messages in flight instead of a fixed sleep (a loaded machine delays them)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(0.01)
    return bool(pred())


def until_sync(pred: Callable[[], object], timeout: float = 5.0, step: float = 0.05) -> bool:
    """``until`` for a test off the event loop (processes, files): polls ``pred`` every
    ``step`` s until it is true or ``timeout`` s pass; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


@contextlib.asynccontextmanager
async def running(*nodes: Node, settle_s: float = 0.3) -> AsyncIterator[list[asyncio.Task]]:
    """Run nodes as tasks; always stop them, even when the test body fails."""
    tasks = []
    try:
        for node in nodes:
            tasks.append(asyncio.create_task(node.run(install_signals=False)))
            await asyncio.sleep(0.05)
        for node in nodes:
            for _ in range(200):
                if node._state == "running":
                    break
                await asyncio.sleep(0.01)
            assert node._state == "running", f"{node.name} did not start"
        await _routes_up(nodes)
        await asyncio.sleep(settle_s)
        yield tasks
    finally:
        for node in nodes:
            node.stop()
        done = await asyncio.wait_for(asyncio.gather(*tasks, return_exceptions=True), 10)
        for node, result in zip(nodes, done, strict=True):
            if isinstance(result, BaseException):
                raise AssertionError(f"node {node.name} failed: {result!r}") from result


async def _routes_up(nodes: tuple[Node, ...], timeout: float = 5.0) -> None:
    """Wait until every publisher of these nodes whose key another of them subscribes to is
    matched: a loaded machine can take longer than the settle time to set up routes, and a
    test's first message would be lost. Gives up quietly after ``timeout`` (the test's own
    assertions then say what is missing)."""
    subs = [(n, zenoh.KeyExpr(str(d.key_expr))) for n in nodes for d in n._declared
            if isinstance(d, zenoh.Subscriber)]
    pubs = [p for n in nodes for p in n._publishers
            if any(m is not n and k.intersects(zenoh.KeyExpr(p.key)) for m, k in subs)]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not all(p.matched for p in pubs):
        await asyncio.sleep(0.01)


def shared_data() -> Path | None:
    """../shared/data or $LFD_SHARED_DIR/data, if present."""
    root = Path(os.environ.get("LFD_SHARED_DIR", REPO.parent / "shared"))
    data = root / "data"
    return data if data.is_dir() else None
