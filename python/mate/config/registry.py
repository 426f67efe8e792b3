"""The algorithms and the Table-1 methods, each list written once and read everywhere.

`ALGORITHMS` are what `mate train --algorithm` trains; `METHODS` are the columns of the paper's
Table 1 (two baselines without MATE, then the three MATE variants). The torch classes behind the
MATE variants are registered in :data:`mate.algo.mate.MATE_VARIANTS` under these same names (a
test checks that the two agree), the Rust runtime reads them from `models/contract.json`.
"""

from __future__ import annotations

from dataclasses import dataclass

from mate.errors import TrainingError

__all__ = ["ALGORITHMS", "MATE_ALGORITHMS", "METHODS", "Method", "REGISTRY", "method_algorithm", "method_of"]


@dataclass(frozen=True)
class Method:
    """One Table-1 column."""

    name: str
    label: str
    """How reports print it."""
    algorithm: str
    """What trains it: `maa2c` or a MATE variant."""
    pretrained: bool
    """Trained on the row's training task first (everything but scratch)."""
    colour: str
    """Its colour in every figure."""


REGISTRY: dict[str, Method] = {
    m.name: m
    for m in (
        Method("scratch", "Scratch", "maa2c", False, "#7f7f7f"),
        Method("fine-tune", "Fine-tune", "maa2c", True, "#1f77b4"),
        Method("ind-mate", "Ind-MATE", "ind-mate", True, "#2ca02c"),
        Method("cen-mate", "Cen-MATE", "cen-mate", True, "#d62728"),
        Method("mix-mate", "Mix-MATE", "mix-mate", True, "#9467bd"),
    )
}
"""Every Table-1 method, in the table's column order."""

METHODS: tuple[str, ...] = tuple(REGISTRY)
"""Table-1 columns: two baselines without MATE and the three MATE variants."""

ALGORITHMS: tuple[str, ...] = tuple(dict.fromkeys(m.algorithm for m in REGISTRY.values()))
"""`maa2c` trains without task embeddings; the others add the named MATE variant."""

MATE_ALGORITHMS: tuple[str, ...] = tuple(a for a in ALGORITHMS if a != "maa2c")
"""The MATE variants."""


def method_algorithm(method: str) -> str:
    """The training algorithm of a Table-1 method."""
    if method not in REGISTRY:
        raise TrainingError(f"unknown method {method!r}; valid methods: {', '.join(METHODS)}")
    return REGISTRY[method].algorithm


def method_of(algorithm: str, fine_tuned: bool) -> str:
    """The Table-1 method of a run: its algorithm, and for MAA2C whether it was fine-tuned."""
    if algorithm in MATE_ALGORITHMS:
        return algorithm
    if algorithm == "maa2c":
        return "fine-tune" if fine_tuned else "scratch"
    raise TrainingError(f"unknown algorithm {algorithm!r}; valid algorithms: {', '.join(ALGORITHMS)}")
