"""Helpers for tests: free ports, nodes run as owned tasks, the shared data dir."""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import AsyncIterator
from pathlib import Path

from services.runtime import Node, free_port  # noqa: F401 - re-exported for tests

REPO = Path(__file__).resolve().parents[1]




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
        await asyncio.sleep(settle_s)
        yield tasks
    finally:
        for node in nodes:
            node.stop()
        done = await asyncio.wait_for(asyncio.gather(*tasks, return_exceptions=True), 10)
        for node, result in zip(nodes, done, strict=True):
            if isinstance(result, BaseException):
                raise AssertionError(f"node {node.name} failed: {result!r}") from result


def shared_data() -> Path | None:
    """../shared/data or $LFD_SHARED_DIR/data, if present."""
    root = Path(os.environ.get("LFD_SHARED_DIR", REPO.parent / "shared"))
    data = root / "data"
    return data if data.is_dir() else None
