"""Step counts as people write them: `5M`, `100k`, `2.5m`, `1e6`, `5000`."""

from __future__ import annotations

import re

from mate.errors import TrainingError

__all__ = ["format_steps", "parse_steps"]


def parse_steps(value: str | int | float) -> int:
    """Parse a step count such as `5M`, `100k`, `2.5m`, `1e6` or `5000` into an int."""
    if isinstance(value, bool):
        raise TrainingError(f"invalid step count {value!r}")
    if isinstance(value, int | float):
        if value < 0 or value != int(value):
            raise TrainingError(f"invalid step count {value!r}: must be a non-negative integer")
        return int(value)
    text = str(value).strip().replace("_", "").replace(",", "")
    m = re.fullmatch(r"(\d+(?:\.\d*)?(?:e\d+)?)\s*([kKmMgGbB]?)", text)
    if not m:
        raise TrainingError(f"invalid step count {value!r}: use e.g. 5000, 100k, 5M, 1e6")
    mult = {"": 1, "k": 10**3, "m": 10**6, "g": 10**9, "b": 10**9}[m.group(2).lower()]
    number = float(m.group(1)) * mult
    if number != int(number):
        raise TrainingError(f"invalid step count {value!r}: not a whole number of steps")
    return int(number)


def format_steps(n: int) -> str:
    """Short human form of a step count (`5M`, `100k`, `1234`)."""
    for unit, size in (("M", 10**6), ("k", 10**3)):
        if n >= size and n % (size // 10) == 0:
            v = n / size
            return f"{v:g}{unit}"
    return str(n)
