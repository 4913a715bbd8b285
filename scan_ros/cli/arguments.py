"""argparse value types shared by the command-line tools (one-line messages)."""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable, Sequence

_NEGATIVE_VALUE = re.compile(r'^-(\.?\d|inf|nan)', re.IGNORECASE)


def number(name: str, minimum: float | None = None, exclusive: bool = False,
           unit: str = '', maximum: float | None = None) -> Callable[[str], float]:
    """A finite float, optionally >= ``minimum`` (> with ``exclusive``) and <= ``maximum``."""
    suffix = f' {unit}' if unit else ''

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
                f'{name} must be {sign} {minimum:g}{suffix}, got {text}')
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f'{name} must be <= {maximum:g}{suffix}, got {text}')
        return value
    return parse


class UsageError(ValueError):
    """Bad command-line input (exit 2)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors raise :class:`UsageError` (one line) instead of printing usage."""

    def error(self, message: str) -> None:  # argparse hook
        raise UsageError(message)


def integer(name: str, minimum: int, maximum: int) -> Callable[[str], int]:
    """An integer in [``minimum``, ``maximum``]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'{name} must be an integer, got {text!r}') from None
        if not minimum <= value <= maximum:
            raise argparse.ArgumentTypeError(
                f'{name} must be between {minimum} and {maximum}, got {text}')
        return value
    return parse


def numbers(count: int, name: str) -> Callable[[str], list[float]]:
    """``count`` comma-separated finite floats, e.g. a pixel ``U,V``."""
    def parse(text: str) -> list[float]:
        try:
            values = [float(v) for v in text.replace(' ', '').split(',')]
        except ValueError:
            values = []
        if len(values) != count or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f'{name} must be {count} comma-separated finite '
                                             f'numbers, got {text!r}')
        return values
    return parse


def join_negative_values(argv: Sequence[str], options: Sequence[str]) -> list[str]:
    """``--opt -5,100`` -> ``--opt=-5,100`` for the options that take a value.

    argparse reads a token that starts with '-' as an option unless it is a plain negative
    number, so a negative coordinate pair would otherwise need the ``=`` form.
    """
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        token = args[i]
        if token in options and i + 1 < len(args) and _NEGATIVE_VALUE.match(args[i + 1]):
            out.append(f'{token}={args[i + 1]}')
            i += 2
            continue
        out.append(token)
        i += 1
    return out


def value_options(parser: argparse.ArgumentParser) -> list[str]:
    """Option strings of ``parser`` and its sub-commands that take exactly one value."""
    found: list[str] = []
    for action in parser._actions:  # argparse has no public walk over its actions
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found += value_options(sub)
        elif action.option_strings and action.nargs is None:
            found += action.option_strings
    return found
