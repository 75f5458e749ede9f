"""argparse types for numbers in a range; the error names the value and the range."""

from __future__ import annotations

import argparse
from collections.abc import Callable


def number_in(check: Callable[[float], bool], what: str) -> Callable[[str], float]:
    """An argparse type: a float for which ``check`` holds, else an error saying ``what``."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not check(v):
            raise argparse.ArgumentTypeError(f"{v} is not {what}")
        return v

    return parse


unit_float = number_in(lambda v: 0.0 <= v <= 1.0, "in [0, 1]")
positive_float = number_in(lambda v: v > 0.0, "positive")
non_negative_float = number_in(lambda v: v >= 0.0, "non-negative")
