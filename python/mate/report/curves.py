"""Per-run learning curves in one stable CSV file (`mate curves`; docs/results/README.md).

Columns `phase,train_task,test_task,method,profile,seed,step,return`, one row per hundredth of
each run: `step` = k · total_steps / 100 (k = 1..100) and `return` = the mean return (summed over
agents) of the training episodes that ended in the window `(step − total_steps/100, step]`,
empty where none did. `phase` is `training` (a run from scratch, `test_task` empty) or
`finetuning` (a run with `init_from`; `train_task` is its source's task). `method` is the Table-1
method where the run sits in a `mate grid` / `table1-row` folder
(`<out>/{train,test}/<...>/<method>/seed<k>`), else the run's algorithm.

Reads only `config.json` and `episodes.csv` of each run folder, so the curves of a grid can be
rebuilt at any time, also while it is still running (unfinished runs give their rows so far).

`write_diagnostics` (`mate curves --diagnostics FILE`) writes the runs' embedding diagnostics
beside them: columns `phase,train_task,test_task,method,profile,seed,step,key,value`, every row
of each MATE run's `diagnostics.csv` (KL per latent dimension, active units, the variant probe;
docs/training.md, "Embedding diagnostics"). `mate report` reads both files.

`merge=True` (`mate curves --merge`) keeps what the file at `out` already records: the rows of
every run there that is not among the runs read now stay as they are, and of a run that is in
both, the record that reaches the later step wins (the run folder on a tie). So the committed
curves of a reproduction survive a new machine whose run folders are gone, and a rerun replaces
its recorded curve only once it has got as far.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mate.errors import TrainingError
from mate.experiments.layout import find_run_dirs, identify
from mate.files import MAX_CONFIG_BYTES, MAX_LOG_BYTES, open_capped, read_text_capped
from mate.training.rundir import CONFIG_NAME, DIAGNOSTICS_LOG, EPISODES_LOG

COLUMNS = ("phase", "train_task", "test_task", "method", "profile", "seed", "step", "return")
DIAGNOSTICS_COLUMNS = (*COLUMNS[:-1], "key", "value")
POINTS = 100


def find_runs(roots: Iterable[str | Path]) -> list[Path]:
    """Every run folder (one holding config.json and episodes.csv) under the given folders."""
    return find_run_dirs(roots, needs=(EPISODES_LOG,))


def _read_config(run_dir: Path) -> dict[str, Any]:
    try:
        cfg = json.loads(read_text_capped(run_dir / CONFIG_NAME, MAX_CONFIG_BYTES, "run config"))
        int(cfg["total_steps"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise TrainingError(f"{run_dir}/config.json is not a run config ({err})") from err
    if not isinstance(cfg, dict):
        raise TrainingError(f"{run_dir}/config.json is not a run config (not a JSON object)")
    return cfg


def _identity(run_dir: Path, cfg: dict[str, Any]) -> dict[str, Any]:
    """The columns that name a run: phase, train_task, test_task, method, profile, seed.

    The curve files' own phase words: `finetuning` for a run loaded from a source run, else
    `training` (scratch included, with its task as `train_task`). They are not the run-folder
    layout's `train`/`test` (:mod:`mate.experiments.layout`) on purpose: a scratch run of the
    testing phase is `training` here, and the curve format is fixed by the committed records
    (docs/results/curves/), so this function is the one place that maps one vocabulary to the
    other; everything else takes the run's identity from `identify()`."""
    who = identify(run_dir, cfg)
    finetuning = bool(cfg.get("init_from"))
    return {
        "phase": "finetuning" if finetuning else "training",
        "train_task": (who.train_task or "") if finetuning else cfg["task"],
        "test_task": cfg["task"] if finetuning else "",
        "method": who.method,
        "profile": cfg.get("profile", "paper"),
        "seed": int(cfg.get("seed", 0)),
    }


def run_curve(run_dir: str | Path, points: int = POINTS) -> list[dict[str, Any]]:
    """The rows of one run folder."""
    run_dir = Path(run_dir)
    cfg = _read_config(run_dir)
    total = int(cfg["total_steps"])
    base = _identity(run_dir, cfg)
    sums, counts = [0.0] * points, [0] * points
    width = total / points
    with open_capped(run_dir / EPISODES_LOG, MAX_LOG_BYTES, "run log") as f:
        for row in csv.DictReader(f):
            try:
                step, ret = int(row["step"]), float(row["return"])
            except (KeyError, TypeError, ValueError) as err:
                raise TrainingError(f"{run_dir}/episodes.csv: bad row {row} ({err})") from err
            k = max(0, math.ceil(step / width) - 1)  # the window (k·w, (k+1)·w] holding step
            if k < points:
                sums[k] += ret
                counts[k] += 1
    last = max((k for k in range(points) if counts[k]), default=-1)
    rows = []
    for k in range(last + 1):
        step = round((k + 1) * width)
        rows.append({**base, "step": step, "return": sums[k] / counts[k] if counts[k] else None})
    return rows


_IDENTITY = COLUMNS[:6]


def _read_recorded(path: Path, columns: tuple[str, ...]) -> list[dict[str, Any]]:
    """The rows of a file this module wrote before (none if there is no file)."""
    if not path.is_file():
        return []
    *keys, value = columns
    rows = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != columns:
            raise TrainingError(
                f"{path}: cannot merge into it: its columns are {reader.fieldnames}, not {list(columns)}; "
                "pass another --out or leave out --merge to overwrite it"
            )
        for line, row in enumerate(reader, start=2):
            try:
                parsed: dict[str, Any] = {k: row[k] for k in keys}
                parsed["seed"], parsed["step"] = int(row["seed"]), int(row["step"])
                parsed[value] = float(row[value]) if row[value] != "" else None
            except (TypeError, ValueError) as err:
                raise TrainingError(f"{path}, line {line}: bad row {row} ({err}); fix or remove the file") from err
            rows.append(parsed)
    return rows


def _merged(recorded: list[dict[str, Any]], fresh: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per run (the identity columns), the record that reaches the later step; fresh on a tie."""

    def by_run(rows: list[dict[str, Any]]) -> dict[tuple[Any, ...], list[dict[str, Any]]]:
        groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
        for r in rows:
            groups.setdefault(tuple(r[k] for k in _IDENTITY), []).append(r)
        return groups

    old, new = by_run(recorded), by_run(fresh)
    out = []
    for run in old.keys() | new.keys():
        if run not in new:
            out += old[run]
        elif run not in old or max(r["step"] for r in new[run]) >= max(r["step"] for r in old[run]):
            out += new[run]
        else:
            out += old[run]
    return out


def _write_rows(rows: list[dict[str, Any]], columns: tuple[str, ...], out: str | Path) -> int:
    """Sort `rows` by `columns` (the value column last, unused) and write them atomically as CSV;
    numbers of the value column with 6 significant digits, None as empty. Returns the row count."""
    from mate.files import atomic_write_text

    *keys, value = columns
    rows = sorted(rows, key=lambda r: tuple(r[k] for k in keys))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([*(r[k] for k in keys), "" if r[value] is None else f"{r[value]:.6g}"])
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, buf.getvalue())
    return len(rows)


def write_curves(runs: Iterable[str | Path], out: str | Path, points: int = POINTS, merge: bool = False) -> int:
    """Write the curves of `runs` to `out` (atomically; `merge`: keeping what `out` records of
    other runs, see the module doc); returns the number of rows."""
    rows = [r for run in runs for r in run_curve(run, points)]
    if merge:
        rows = _merged(_read_recorded(Path(out), COLUMNS), rows)
    return _write_rows(rows, COLUMNS, out)


def run_diagnostics(run_dir: str | Path) -> list[dict[str, Any]]:
    """The diagnostics rows of one run folder (none without a diagnostics.csv: MAA2C runs)."""
    run_dir = Path(run_dir)
    path = run_dir / DIAGNOSTICS_LOG
    if not path.is_file():
        return []
    base = _identity(run_dir, _read_config(run_dir))
    rows = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                step, key, value = int(row["step"]), str(row["key"]), float(row["value"])
            except (KeyError, TypeError, ValueError) as err:
                raise TrainingError(f"{path}: bad row {row} ({err})") from err
            rows.append({**base, "step": step, "key": key, "value": value})
    return rows


def write_diagnostics(runs: Iterable[str | Path], out: str | Path, merge: bool = False) -> int:
    """Write the diagnostics of `runs` to `out` (atomically; `merge` as in `write_curves`);
    returns the number of rows."""
    rows = [r for run in runs for r in run_diagnostics(run)]
    if merge:
        rows = _merged(_read_recorded(Path(out), DIAGNOSTICS_COLUMNS), rows)
    return _write_rows(rows, DIAGNOSTICS_COLUMNS, out)
