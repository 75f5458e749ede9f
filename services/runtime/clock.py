"""Stamps from a clock that may restart: one rule for every node that orders messages.

A simulator that restarts begins its clock again near zero, and a robot that reboots does
the same; a node must then start afresh rather than drop everything as "old" forever."""

from __future__ import annotations

from typing import Literal

# A stamp this far behind the newest one seen is a new clock, not a late message.
CLOCK_RESET_NS = 1_000_000_000

StampOrder = Literal["newer", "stale", "reset"]


def stamp_order(newest_ns: int | None, stamp_ns: int) -> StampOrder:
    """How ``stamp_ns`` relates to the newest stamp seen so far: ``newer``; ``stale`` (a
    duplicate, or out of order by less than :data:`CLOCK_RESET_NS`: drop it); or ``reset``
    (far behind: the clock restarted, start afresh from this message)."""
    if newest_ns is None or stamp_ns > newest_ns:
        return "newer"
    return "reset" if newest_ns - stamp_ns >= CLOCK_RESET_NS else "stale"
