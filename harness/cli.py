"""What every command line of the project shares: one-line errors and checked numbers.

A bad option ends the command with ONE line on stderr and exit status 2, before any work
(``Parser``); the number types (:func:`positive_int`, ...) check a value with the library's
validators (:mod:`omr_gym.validation`) while argparse reads it, so that ``--steps 0`` or
``--seconds nan`` is refused there instead of failing (or running) later.  Importing it
costs the standard library only (the validators are imported when a number is read), so a
command can import it before :func:`harness.signals.run_cli` installs its signal handling.
"""

from __future__ import annotations

import argparse
import typing
from collections.abc import Callable
from typing import Any

__all__ = [
    "Parser",
    "finite_float",
    "non_negative_float",
    "non_negative_int",
    "positive_float",
    "positive_int",
    "positive_ints",
]


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (the usage is in ``--help``), exit 2."""

    def error(self, message: str) -> typing.NoReturn:
        """Exit 2 with ``<prog>: error: <message> (see --help)`` on stderr."""
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _number(text: str, convert: Callable[[str], Any], check: str, what: str) -> Any:
    from omr_gym import validation

    try:
        return getattr(validation, check)("value", convert(text))
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None


def positive_int(text: str) -> int:
    """An argparse ``type``: an integer >= 1."""
    return _number(text, int, "positive_int", "a positive integer")


def non_negative_int(text: str) -> int:
    """An argparse ``type``: an integer >= 0."""
    return _number(text, int, "non_negative_int", "a non-negative integer")


def positive_float(text: str) -> float:
    """An argparse ``type``: a finite number > 0."""
    return _number(text, float, "positive_float", "a positive finite number")


def non_negative_float(text: str) -> float:
    """An argparse ``type``: a finite number >= 0."""
    return _number(text, float, "non_negative_float", "a non-negative finite number")


def finite_float(text: str) -> float:
    """An argparse ``type``: a finite number."""
    return _number(text, float, "finite_float", "a finite number")


def positive_ints(text: str) -> tuple[int, ...]:
    """An argparse ``type``: one or more integers >= 1, comma-separated (``3,15``)."""
    try:
        return tuple(positive_int(part) for part in text.split(","))
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be positive integers, comma-separated, got {text!r}") from None
