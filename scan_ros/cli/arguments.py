"""argparse value types shared by the command-line tools (one-line messages)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def number(name: str, minimum: float | None = None, exclusive: bool = False,
           unit: str = '') -> Callable[[str], float]:
    """A finite float, optionally >= ``minimum`` (> with ``exclusive``)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{name} must be a number, got {text!r}') from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f'{name} must be finite, got {text}')
        if minimum is not None and (value <= minimum if exclusive else value < minimum):
            sign = '>' if exclusive else '>='
            raise argparse.ArgumentTypeError(
                f'{name} must be {sign} {minimum:g}{" " + unit if unit else ""}, got {text}')
        return value
    return parse


class UsageError(ValueError):
    """Bad command-line input (exit 2)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors raise :class:`UsageError` (one line) instead of printing usage."""

    def error(self, message: str) -> None:  # argparse hook
        raise UsageError(message)
