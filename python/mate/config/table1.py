"""The rows of the paper's Table 1 with the settings of the published runs.

docs/training.md "Protocol and Table 1" gives the sources: each row is a training task set and a
testing task, N_train and N_test, and per method the learning rate and entropy coefficient.
"""

from __future__ import annotations

from dataclasses import dataclass

from mate.config.registry import METHODS
from mate.config.steps import format_steps
from mate.errors import TrainingError

__all__ = ["BLOCKS", "TABLE1_ROWS", "PhaseSpec", "Table1Row", "find_row"]


BLOCKS = ("rware", "mpe", "bpush", "lbf")
"""The domains of Table 1, in the paper's order: a grid selects a block's rows by its name."""


@dataclass(frozen=True)
class PhaseSpec:
    """Steps, learning rate and entropy coefficient of one phase of one method."""

    steps: int
    lr: float
    entropy_coef: float


@dataclass(frozen=True)
class Table1Row:
    """One row of the paper's Table 1: a training task set and a testing task."""

    name: str
    """Short id of the row, e.g. `lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop`."""
    train_task: str
    """Task (set) trained on for N_train steps."""
    test_task: str
    """Task fine-tuned on for N_test steps."""
    n_train: int
    """N_train of the table (MATE runs; the fine-tune baseline loads the checkpoint at N_train)."""
    n_test: int
    """N_test of the table."""
    train: dict[str, PhaseSpec]
    """Per method (`fine-tune`, `ind-mate`, ...): the training phase (absent for scratch)."""
    test: dict[str, PhaseSpec]
    """Per method: the testing phase (fine-tuning, or training from scratch)."""
    published_scratch_steps: int
    """How long the published scratch baseline actually ran (it is plotted over N_test)."""

    @property
    def block(self) -> str:
        """The domain the row belongs to (one of :data:`BLOCKS`): its tasks' family, e.g. `lbf`."""
        return self.test_task.split("-", 1)[0]

    def describe(self) -> str:
        return f"{self.name}: train {self.train_task} ({format_steps(self.n_train)}) -> test {self.test_task} ({format_steps(self.n_test)})"


def _row(
    train_task: str,
    test_task: str,
    n_train: int,
    n_test: int,
    lr: float,
    *,
    scratch_steps: int | None = None,
    entropy: dict[str, float] | None = None,
) -> Table1Row:
    ent = dict.fromkeys(METHODS, 0.01)
    ent.update(entropy or {})
    train = {m: PhaseSpec(n_train, lr, 0.01) for m in METHODS if m != "scratch"}
    test = {m: PhaseSpec(n_test, lr, ent[m]) for m in METHODS}
    return Table1Row(
        name=f"{train_task}/{test_task}",
        train_task=train_task,
        test_task=test_task,
        n_train=n_train,
        n_test=n_test,
        train=train,
        test=test,
        published_scratch_steps=scratch_steps or n_test,
    )


M = 1_000_000
_BPUSH_PEN = {"scratch": 1e-4, "fine-tune": 1e-4, "ind-mate": 1e-4, "cen-mate": 1e-4, "mix-mate": 1e-4}
_BPUSH_PLAIN = {"fine-tune": 1e-4}

TABLE1_ROWS: list[Table1Row] = [
    _row("rware-tiny-2ag", "rware-small-2ag", 25 * M, 25 * M, 5e-4, scratch_steps=100 * M),
    _row("rware-tiny-2ag", "rware-corridor-2ag", 25 * M, 25 * M, 5e-4, scratch_steps=50 * M),
    _row("rware-tiny-4ag", "rware-small-4ag", 25 * M, 25 * M, 5e-4, scratch_steps=100 * M),
    _row("rware-tiny-4ag", "rware-corridor-4ag", 25 * M, 25 * M, 5e-4, scratch_steps=50 * M),
    _row("rware-wide-both", "rware-wide-onesided", 50 * M, 50 * M, 5e-4, scratch_steps=100 * M),
    _row("rware-wide-onesided", "rware-wide-both", 50 * M, 50 * M, 5e-4, scratch_steps=100 * M),
    _row("mpe-navigation-pen1", "mpe-navigation-pen5", 10 * M, 10 * M, 3e-4, scratch_steps=20 * M),
    _row("mpe-navigation-pen1", "mpe-navigation-pen50", 10 * M, 10 * M, 3e-4, scratch_steps=20 * M),
    _row("bpush-small-2ag", "bpush-small-pen-2ag", 5 * M, 20 * M, 3e-4, scratch_steps=25 * M, entropy=_BPUSH_PEN),
    _row("bpush-small-2ag", "bpush-medium-pen-2ag", 5 * M, 20 * M, 3e-4, scratch_steps=25 * M, entropy=_BPUSH_PEN),
    _row("bpush-small-2ag", "bpush-medium-2ag", 5 * M, 20 * M, 3e-4, scratch_steps=25 * M, entropy=_BPUSH_PLAIN),
    _row("bpush-small-2ag", "bpush-large-2ag", 5 * M, 20 * M, 3e-4, scratch_steps=25 * M, entropy=_BPUSH_PLAIN),
    _row("lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-2p-2f", "lbf-15x15-2p-4f", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-2p-2f", "lbf-15x15-2p-2f-pen", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-4p-4f", "lbf-10x10-4p-2f-coop", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-4p-4f", "lbf-15x15-4p-6f", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-4p-4f", "lbf-15x15-4p-4f-pen", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
]
"""Every row of Table 1 with the settings of the published runs (docs/training.md "Protocol and Table 1")."""


def find_row(name: str) -> Table1Row:
    """A Table-1 row by its name (`train/test`) or by its testing task when that is unique."""
    for row in TABLE1_ROWS:
        if name == row.name:
            return row
    matches = [row for row in TABLE1_ROWS if row.test_task == name]
    if len(matches) == 1:
        return matches[0]
    names = "\n  ".join(r.name for r in TABLE1_ROWS)
    raise TrainingError(f"unknown Table-1 row {name!r}; valid rows:\n  {names}")
