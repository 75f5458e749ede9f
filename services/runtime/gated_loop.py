"""The gated event loop: a Zenoh thread may run a handler itself while the loop sleeps.

Lending the loop to another thread needs asyncio internals that are private (stable since
3.4, but not promised): the loop's ready queue ``_ready`` and timer heap ``_scheduled`` (did
the borrowed run schedule anything?), ``_write_to_self`` (wake the loop if so) and
``asyncio.events._get_running_loop`` / ``_set_running_loop`` (make the borrowed run see this
loop as the running one). They are used in this module only. Each loop checks for them when
it is made; without them it never lends itself (``run_while_idle`` says no, so inline
subscriptions take the plain ``call_soon_threadsafe`` hand-off), ``inline_fallback`` names
what was missing, and the first such loop logs it at WARNING.
"""

from __future__ import annotations

import asyncio
import logging
import selectors
import threading
from collections.abc import Awaitable, Callable
from typing import Any

log = logging.getLogger("lfd")

# The private asyncio functions a borrowed run needs, looked up once (None if this Python
# has none by that name); the start-up check below reads them from here.
_get_running_loop: Callable[[], Any] | None = getattr(asyncio.events, "_get_running_loop", None)
_set_running_loop: Callable[[Any], None] | None = getattr(asyncio.events, "_set_running_loop",
                                                          None)
_warned_fallback = False  # the fallback is logged once per process, not once per loop


def missing_internals(loop: object) -> list[str]:
    """The private asyncio internals lending ``loop`` needs that are absent or not of the
    expected kind, by name; empty when all are there."""
    missing = []
    for name, fn in (("_get_running_loop", _get_running_loop),
                     ("_set_running_loop", _set_running_loop)):
        if not callable(fn):
            missing.append(f"asyncio.events.{name}")
    for name in ("_ready", "_scheduled"):  # only their lengths are read
        if not hasattr(getattr(loop, name, None), "__len__"):
            missing.append(f"loop.{name}")
    if not callable(getattr(loop, "_write_to_self", None)):
        missing.append("loop._write_to_self")
    return missing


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

    ``inline_fallback`` is "" when the loop can be lent; otherwise it names the asyncio
    internals that were missing at start-up, and the loop is never lent.
    """

    def __init__(self) -> None:
        self.gate = threading.Lock()
        self.gate.acquire()  # held until the loop first sleeps
        super().__init__(selector=_GatedSelector(self.gate))
        missing = missing_internals(self)
        self.inline_fallback = ", ".join(missing)
        if missing:
            _warn_fallback(self.inline_fallback)

    def run_while_idle(self, fn: Callable[..., None], *args: Any) -> bool:
        """Run ``fn(*args)`` now, on the calling thread, if the loop is asleep; False (and
        nothing run) if it is busy, in debug mode or without the internals lending needs.
        ``fn`` sees this loop as the running one, so it may set events and futures or create
        tasks; the loop is woken if it did."""
        if self.inline_fallback or self.get_debug():  # debug mode: asyncio refuses loop calls
            return False                               # from other threads
        if not self.gate.acquire(blocking=False):
            return False
        assert _get_running_loop is not None and _set_running_loop is not None  # checked
        # The ready queue and timer heap tell whether fn scheduled anything; the loop
        # sleeps on until woken if so.
        ready, timers = len(self._ready), len(self._scheduled)  # type: ignore[attr-defined]
        outer = _get_running_loop()  # the calling thread's own loop, if any
        _set_running_loop(self)
        try:
            fn(*args)
        finally:
            _set_running_loop(outer)
            if len(self._ready) != ready or len(self._scheduled) != timers:  # type: ignore[attr-defined]
                self._write_to_self()  # type: ignore[attr-defined]
            self.gate.release()
        return True


def _warn_fallback(missing: str) -> None:
    global _warned_fallback
    if _warned_fallback:
        return
    _warned_fallback = True
    log.warning("gated event loop: asyncio internals missing (%s); inline subscriptions "
                "fall back to the plain call_soon_threadsafe hand-off", missing)


def run_node(main: Awaitable[Any]) -> Any:
    """``asyncio.run`` on a :class:`GatedEventLoop`: how ``lfd`` runs nodes."""
    with asyncio.Runner(loop_factory=GatedEventLoop) as runner:
        return runner.run(main)  # type: ignore[arg-type]
