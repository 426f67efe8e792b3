"""The marks of a table of IQMs, judged on the numbers as printed: the best method(s) and the
bold set (the best and every method within one standard deviation of it, the rule the paper's
Table-1 caption states). Cells that all print 0.00 tie rather than one of them winning.
"""

from __future__ import annotations

import math

PRECISION = 2
"""Decimals of every printed IQM and std (the paper's Table 1 prints two)."""


def printed(value: float) -> float:
    """`value` as the table prints it (PRECISION decimals), as a float; -0.00 counts as 0.00."""
    return float(f"{value:.{PRECISION}f}") + 0.0


def _tol() -> float:
    return 0.5 * 10.0**-PRECISION * 1e-6  # float noise of the printed values' subtraction only


def bold_set(values: dict[str, tuple[float, float]]) -> set[str]:
    """Methods whose printed IQM is the highest printed IQM, or within one printed standard
    deviation (of that best method) of it. `values`: method -> (iqm, std)."""
    shown = {m: (printed(v), printed(sd)) for m, (v, sd) in values.items() if not math.isnan(v)}
    if not shown:
        return set()
    top = max(v for v, _ in shown.values())
    best_std = max(sd for v, sd in shown.values() if v == top)  # several tie for the best: the widest
    return {m for m, (v, _) in shown.items() if v >= top - best_std - _tol()}


def best_set(values: dict[str, float]) -> set[str]:
    """Methods whose printed IQM is the highest printed IQM (several when they tie)."""
    shown = {m: printed(v) for m, v in values.items() if not math.isnan(v)}
    if not shown:
        return set()
    top = max(shown.values())
    return {m for m, v in shown.items() if v == top}
