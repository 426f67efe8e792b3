"""Range-checked argparse types for the `mate` command's numeric options.

Each factory returns a function for ``add_argument(type=...)``: it parses the text, checks the
range and raises ``argparse.ArgumentTypeError`` with a message that says what is allowed, so a bad
number is one ``mate: error: argument --x: ...`` line and exit code 2 (never a traceback, never a
silently clamped or reinterpreted value). The config layer (:mod:`mate.config`) validates again;
the limits here come from it where it has one (``MAX_ENVS``).

Nothing here imports torch or scipy: the parser is built from these on every `mate` call.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from decimal import Decimal
from pathlib import Path

from mate.config.steps import parse_steps
from mate.config.train import MAX_ENVS, MAX_SEED, MAX_STEPS

__all__ = [
    "MAX_ENVS",
    "MAX_SEED",
    "MAX_STEPS",
    "count",
    "probability",
    "positive_float",
    "nonneg_float",
    "seed",
    "steps",
]


_INT = re.compile(r"[+-]?\d+")
_SCIENTIFIC = re.compile(r"[+-]?\d+(?:\.\d*)?[eE][+]?\d{1,3}")


def _int(text: str) -> int:
    """A whole number: `42`, `1_000`, or scientific notation that is whole (`1e8`, `2.5e3`)."""
    t = text.strip().replace("_", "")
    if _INT.fullmatch(t):
        return int(t)
    if _SCIENTIFIC.fullmatch(t):
        value = Decimal(t)
        if value == value.to_integral_value():
            return int(value)
    raise argparse.ArgumentTypeError(f"{text!r} is not a whole number")


def count(low: int, high: int, what: str = "") -> Callable[[str], int]:
    """A whole number in [low, high] (e.g. env counts, episode counts, sizes)."""

    def parse(text: str) -> int:
        value = _int(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text} is out of range: {what + ' ' if what else ''}must be between {low} and {high}")
        return value

    parse.__name__ = "integer"  # argparse names the type in its messages
    return parse


def seed(text: str) -> int:
    """A seed: a whole number in [0, 2**63 - 1]."""
    value = _int(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"{text} is out of range: a seed must be between 0 and 2**63-1 ({MAX_SEED})")
    return value


def steps(low: int = 1, high: int = MAX_STEPS) -> Callable[[str], int]:
    """A step count (`5000`, `100k`, `5M`, `1e6`) in [low, high]."""

    def parse(text: str) -> int:
        try:
            value = parse_steps(text)
        except (ValueError, OverflowError) as err:  # TrainingError is a ValueError; 1e400 overflows
            msg = str(err) if not isinstance(err, OverflowError) else f"invalid step count {text!r}: too large"
            raise argparse.ArgumentTypeError(msg) from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text} is out of range: must be between {low:,} and {high:,} steps")
        return value

    parse.__name__ = "step count"
    return parse


def _float(text: str) -> float:
    try:
        value = float(text.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def float_range(low: float, high: float, *, low_open: bool = False, what: str = "") -> Callable[[str], float]:
    """A finite number in [low, high] ((low, high] with `low_open`)."""

    def parse(text: str) -> float:
        value = _float(text)
        if value < low or value > high or (low_open and value == low):
            interval = f"{'(' if low_open else '['}{low:g}, {high:g}]"
            raise argparse.ArgumentTypeError(f"{text} is out of range: {what + ' ' if what else ''}must be in {interval}")
        return value

    parse.__name__ = "number"
    return parse


probability = float_range(0.0, 1.0)
"""A number in [0, 1] (a discount, a rate)."""
positive_float = float_range(0.0, 1.0, low_open=True)
"""A number in (0, 1] (learning rates, Adam's epsilon)."""
nonneg_float = float_range(0.0, 1e6)
"""A finite number in [0, 1e6] (loss coefficients, seconds)."""


def folder_path(text: str) -> str:
    """A folder path given on the command line: not empty (`--run-dir ""` trained into the
    default folder, `--resume ""` ignored the option); leave the option out for its default."""
    if not text:
        raise argparse.ArgumentTypeError("an empty path names no folder; give a path, or leave the option out for its default")
    return text


def folder(text: str) -> Path:
    """`folder_path` as a Path (`type=Path` made `--out ''` the current folder)."""
    return Path(folder_path(text))


def task_id(text: str) -> str:
    """A task id given on the command line: not empty (`mate analyse --task ''` took the
    bundle's task as if the option were left out)."""
    if not text:
        raise argparse.ArgumentTypeError("an empty task id names no task; see `mate tasks`, or leave the option out for its default")
    return text
