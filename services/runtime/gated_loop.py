"""The gated event loop: a Zenoh thread may run a handler itself while the loop sleeps."""

from __future__ import annotations

import asyncio
import logging
import selectors
import threading
from collections.abc import Awaitable, Callable
from typing import Any

log = logging.getLogger("lfd")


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
