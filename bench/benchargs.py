"""Argument types of the benchmarks: a bad value is refused by argparse (usage, the option, the limit; exit 2)
instead of a traceback or a run of nothing."""
from __future__ import annotations

import argparse
import math
from typing import Callable


def number(low: float, high: float = math.inf, unit: str = "") -> Callable[[str], float]:
    """A finite float in [low, high]."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and low <= v <= high):
            raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number in [{low:g}, {high:g}]{unit}")
        return v
    return parse


def count(low: int, high: int = 10**6) -> Callable[[str], int]:
    """A whole number in [low, high]."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number in [{low}, {high}]") from None
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a whole number in [{low}, {high}]")
        return v
    return parse
