"""Range-checked argparse value types: a command-line number is checked where it enters.

`parser.add_argument("--epochs", type=int_at_least(1))` makes `--epochs 0` a usage error
("argument --epochs: must be an integer >= 1, got 0"; exit status 2) before any work starts.
A base package below `predictor` and `sim`, whose commands both parse their values with it;
it imports only the standard library.
"""
from __future__ import annotations

import argparse
import math
from typing import Callable


def int_at_least(minimum: int, meaning: str = "") -> Callable[[str], int]:
    """An argparse type: an integer >= `minimum`; `meaning` (e.g. "0 = all") is added to the message."""
    note = f" ({meaning})" if meaning else ""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}{note}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}{note}, got {value}")
        return value

    parse.__name__ = f"int >= {minimum}"
    return parse


def float_in(low: float, high: float, closed_high: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in [low, high) (or [low, high] with `closed_high`)."""
    bracket = "]" if closed_high else ")"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        inside = low <= value <= high if closed_high else low <= value < high
        if not (math.isfinite(value) and inside):
            raise argparse.ArgumentTypeError(f"must be a number in [{low:g}, {high:g}{bracket}, got {text!r}")
        return value

    parse.__name__ = f"number in [{low:g}, {high:g}{bracket}"
    return parse


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value
