"""The run-folder layout of a grid, written and parsed in one place.

Under an output root, one training run is shared by every row with that training task, method
and seed:

    <out>/train/<train_task>/<method>/seed<k>/               training phase
    <out>/test/<train_task>--<test_task>/<method>/seed<k>/   fine-tuning or scratch phase

:func:`run_dir` writes a path (the grid and `table1-row` use it), :func:`parse_run_dir` reads one
back, :func:`identify` names any run folder (in the layout or not, from its config), and
:func:`find_run_dirs` is the one search for run folders under a root (reports, curve files, the
grid's record). The file names inside a run folder are those of :mod:`mate.training.rundir`.
Nothing here imports torch.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

from mate.config.registry import METHODS, method_of
from mate.errors import TrainingError
from mate.training.rundir import CONFIG_NAME

__all__ = ["PHASES", "TEST", "TRAIN", "LayoutKey", "RunIdentity", "find_run_dirs", "identify", "parse_run_dir", "run_dir"]

TRAIN: Final = "train"
"""The training phase: on a row's training task set (MAA2C for fine-tune, or a MATE variant)."""
TEST: Final = "test"
"""The testing phase: fine-tuning a training run on the testing task, or scratch training there."""
PhaseName = Literal["train", "test"]
PHASES: tuple[PhaseName, ...] = (TRAIN, TEST)
_PAIR = "--"
_SEED = "seed"


@dataclass(frozen=True)
class LayoutKey:
    """What a path in the layout says."""

    phase: PhaseName
    train_task: str
    test_task: str | None
    method: str
    seed: int


def run_dir(out: str | Path, key: LayoutKey) -> Path:
    """The folder of a phase under the output root `out`."""
    if key.phase == TRAIN:
        return Path(out) / TRAIN / key.train_task / key.method / f"{_SEED}{key.seed}"
    return Path(out) / TEST / f"{key.train_task}{_PAIR}{key.test_task}" / key.method / f"{_SEED}{key.seed}"


def parse_run_dir(path: str | Path) -> LayoutKey | None:
    """The layout key of `path`, or None when the path is not in the layout."""
    parts = Path(path).parts
    if len(parts) < 4 or parts[-4] not in PHASES or parts[-2] not in METHODS or not parts[-1].startswith(_SEED):
        return None
    try:
        seed = int(parts[-1][len(_SEED) :])
    except ValueError:
        return None
    if parts[-4] == TRAIN:
        return LayoutKey(TRAIN, parts[-3], None, parts[-2], seed)
    if _PAIR not in parts[-3]:
        return None
    train_task, test_task = parts[-3].split(_PAIR, 1)
    return LayoutKey(TEST, train_task, test_task, parts[-2], seed)


@dataclass(frozen=True)
class RunIdentity:
    """Which Table-1 cell a run folder belongs to."""

    phase: PhaseName
    method: str
    train_task: str | None
    """The training task (of the source run, for a fine-tuning run; None when unknown or scratch)."""
    test_task: str | None
    """The testing task (None for a training-phase run)."""


def _source_task(config: dict[str, Any]) -> str | None:
    """The task of a fine-tuning run's source (`init_from` is a run folder or a checkpoint file)."""
    source = Path(str(config["init_from"]))
    path = source / CONFIG_NAME if source.is_dir() else source.parent / CONFIG_NAME
    try:
        return str(json.loads(path.read_text())["task"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def identify(path: str | Path, config: dict[str, Any]) -> RunIdentity:
    """Name a run folder: from its place in the layout (checked against its config), else from its
    config alone (a fine-tuning run names its source in `init_from`)."""
    key = parse_run_dir(Path(path).resolve())
    if key is not None:
        task = key.test_task if key.phase == TEST else key.train_task
        if task != config.get("task"):
            raise TrainingError(f"{path}: the folder says task {task!r} but {CONFIG_NAME} says {config.get('task')!r}")
        return RunIdentity(key.phase, key.method, key.train_task, key.test_task)
    method = method_of(str(config.get("algorithm")), bool(config.get("init_from")))
    if config.get("init_from"):
        return RunIdentity(TEST, method, _source_task(config), str(config["task"]))
    if method == "scratch":
        return RunIdentity(TEST, method, None, str(config["task"]))
    return RunIdentity(TRAIN, method, str(config["task"]), None)


def find_run_dirs(roots: Iterable[str | Path], *, needs: tuple[str, ...] = ()) -> list[Path]:
    """Every run folder (one holding `config.json`, and the files `needs` names) at or below `roots`."""
    found: set[Path] = set()
    for given in roots:
        root = Path(given)
        if not root.exists():
            raise TrainingError(f"{root}: no such folder")
        candidates = [root] if (root / CONFIG_NAME).is_file() else [p.parent for p in root.rglob(CONFIG_NAME)]
        found.update(p for p in candidates if all((p / name).is_file() for name in needs))
    return sorted(found)
