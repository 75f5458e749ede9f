"""The one rule for ordering stamps from a clock that may restart."""

from services.runtime.clock import CLOCK_RESET_NS, stamp_order


def test_newer_stale_and_reset() -> None:
    assert stamp_order(None, 0) == "newer"
    assert stamp_order(5_000, 5_001) == "newer"
    assert stamp_order(5_000, 5_000) == "stale"  # a duplicate
    assert stamp_order(2 * CLOCK_RESET_NS, CLOCK_RESET_NS + 1) == "stale"  # late, same clock
    assert stamp_order(2 * CLOCK_RESET_NS, CLOCK_RESET_NS) == "reset"  # a restarted clock
    assert stamp_order(45 * CLOCK_RESET_NS, 2) == "reset"
