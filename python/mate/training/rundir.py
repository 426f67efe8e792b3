"""A run folder: the names of the files a run writes, and the log records that a checkpoint
stores and a resume checks.

- :func:`log_record` / :func:`check_logs` / :func:`truncate_logs`: the sizes and SHA-256 of a run's
  append-only logs at checkpoint time, checked on resume. A log shorter than recorded, missing, or
  whose recorded prefix changed is an error naming the file, never a silent repair; a log that is
  longer (rows written after the checkpoint) is cut back to the recorded size by the caller.

Nothing here imports torch (reports and the grid read run folders through these names).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import stat
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from mate.errors import TrainingError
from mate.files import LOCK_NAME, describe_os_error

__all__ = [
    "CHECKPOINT_NAME",
    "CONFIG_NAME",
    "DIAGNOSTICS_LOG",
    "EPISODES_LOG",
    "EVAL_LOG",
    "LOG_FILES",
    "METRICS_LOG",
    "RUN_ARTEFACTS",
    "SOURCE_NAME",
    "SUMMARY_NAME",
    "TENSORBOARD_DIR",
    "check_logs",
    "clear_unstarted",
    "log_record",
    "truncate_logs",
]

CONFIG_NAME = "config.json"
"""The run's full `TrainConfig`, written when the run starts."""
SUMMARY_NAME = "summary.json"
"""Written last: a run folder with it holds a finished run."""
CHECKPOINT_NAME = "checkpoint.pt"
"""The run's checkpoint (format: :mod:`mate.training.checkpoint`)."""
SOURCE_NAME = "source.pt"
"""Written when a run finishes, just before `summary.json`: its trained weights alone, what a
fine-tuning run loads (the checkpoint format, with the `trained-weights` payload of
:func:`mate.training.checkpoint.source_payload`); about a third of the checkpoint, so a
reproduction can commit it and fine-tune on another machine without the training run's folder."""
EPISODES_LOG = "episodes.csv"
"""One row per finished training episode (the learning curves are read from it)."""
EVAL_LOG = "eval.csv"
"""One row per evaluation (step, greedy/stochastic, returns)."""
METRICS_LOG = "metrics.csv"
"""Losses and optimiser statistics, one row per logged key and update."""
DIAGNOSTICS_LOG = "diagnostics.csv"
"""Embedding and mixer diagnostics."""
TENSORBOARD_DIR = "tb"
"""TensorBoard event files (only with the `tensorboard` extra)."""
LOG_FILES = (EPISODES_LOG, EVAL_LOG, METRICS_LOG, DIAGNOSTICS_LOG)
"""The append-only logs, checked against the checkpoint's record on resume."""
RUN_ARTEFACTS = {*LOG_FILES, CONFIG_NAME, SUMMARY_NAME, SOURCE_NAME, TENSORBOARD_DIR, LOCK_NAME}
"""What a run folder may hold besides its checkpoint; a folder with only these is restarted cleanly."""


def clear_unstarted(run_dir: Path, *, fix: str) -> None:
    """Empty the folder of a run that was killed before its first checkpoint, as a restart of it
    does: its logs, config, summary and TensorBoard folder go, its lock file stays (the caller may
    hold it). Anything else in the folder is no run file: a `TrainingError` naming it and `fix`,
    with nothing removed. The caller has checked that no checkpoint is there."""
    entries = list(run_dir.iterdir())
    foreign = sorted(p.name for p in entries if p.name not in RUN_ARTEFACTS or (p.is_dir() and p.name != TENSORBOARD_DIR))
    if foreign:
        raise TrainingError(f"run folder {run_dir} holds {', '.join(foreign[:5])}, which is no run file; {fix}")
    for p in entries:
        if p.name != LOCK_NAME:
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()


_CHUNK = 1 << 20
_SHA256 = re.compile(r"[0-9a-f]{64}")


# ---------------------------------------------------------------------------------------------
# log records


def _hash_prefix(path: Path, size: int) -> tuple[int, str]:
    """(file size, SHA-256 of its first `size` bytes); fewer bytes than `size`: hash of all."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        total = os.fstat(f.fileno()).st_size
        left = size
        while left > 0:
            chunk = f.read(min(_CHUNK, left))
            if not chunk:
                break
            h.update(chunk)
            left -= len(chunk)
    return total, h.hexdigest()


def _log_path(run_dir: Path, name: str) -> Path:
    if not name or Path(name).name != name or name in (".", ".."):
        raise TrainingError(f"log name {name!r} is not a plain file name")
    return run_dir / name


def log_record(run_dir: str | Path, names: Iterable[str]) -> dict[str, dict[str, Any]]:
    """Sizes and SHA-256 of the run's log files, to store in a checkpoint.

    Returns ``{"sizes": {name: bytes}, "sha256": {name: hex}}`` (plain JSON data). Flush the
    open log files first. A missing log is a `TrainingError`: the run should have created it.
    """
    run_dir = Path(run_dir)
    out: dict[str, dict[str, Any]] = {"sizes": {}, "sha256": {}}
    for name in names:
        path = _log_path(run_dir, name)
        try:
            if not stat.S_ISREG(os.lstat(path).st_mode):
                raise TrainingError(f"log {path} is not a regular file (a log must be a regular file, not a link)")
            size, digest = _hash_prefix(path, 1 << 62)
        except FileNotFoundError:
            raise TrainingError(f"log {path} is missing; it was deleted while the run was writing it") from None
        except OSError as err:
            raise TrainingError(f"cannot read log {path}: {describe_os_error(err)}") from None
        out["sizes"][name], out["sha256"][name] = size, digest
    return out


def _names(record: Mapping[str, Any], names: Iterable[str] | None) -> list[str]:
    if names is not None:
        return list(names)
    sizes = record.get("sizes") if isinstance(record, Mapping) else None
    return list(sizes) if isinstance(sizes, Mapping) else []


def _recorded(record: Mapping[str, Any], name: str, where: Path) -> tuple[int, str]:
    sizes = record.get("sizes") if isinstance(record, Mapping) else None
    hashes = record.get("sha256") if isinstance(record, Mapping) else None
    if not isinstance(sizes, Mapping) or not isinstance(hashes, Mapping) or name not in sizes:
        raise TrainingError(f"the checkpoint of {where} records nothing for log {name}; the checkpoint is not from this run layout")
    size, digest = sizes.get(name), hashes.get(name)
    if isinstance(size, bool) or not isinstance(size, int) or size < 0 or not isinstance(digest, str) or not _SHA256.fullmatch(digest):
        raise TrainingError(f"the checkpoint of {where} holds a malformed record for log {name}: size {size!r}, sha256 {digest!r}")
    return size, digest


def check_logs(run_dir: str | Path, record: Mapping[str, Any], names: Iterable[str] | None = None) -> dict[str, int]:
    """Check the run's logs against a :func:`log_record` taken at checkpoint time.

    Raises `TrainingError` naming the file when a log is missing, shorter than recorded, or its
    first `size` bytes hash differently: the run folder was edited or damaged, and resuming
    would silently lose or corrupt rows. Returns ``{name: bytes beyond the record}`` (0 when the
    file is exactly as recorded); the caller cuts longer logs back (:func:`truncate_logs`).
    `names` defaults to every log in the record.
    """
    run_dir = Path(run_dir)
    names = _names(record, names)
    extra: dict[str, int] = {}
    for name in names:
        size, digest = _recorded(record, name, run_dir)
        path = _log_path(run_dir, name)
        hint = "restore the folder from a backup, or start a new run in another folder"
        try:
            if not stat.S_ISREG(os.lstat(path).st_mode):
                raise TrainingError(f"log {path} is not a regular file (a log must be a regular file, not a link); {hint}")
            total, got = _hash_prefix(path, size)
        except FileNotFoundError:
            raise TrainingError(f"log {path} is missing (the checkpoint recorded {size} bytes); {hint}") from None
        except OSError as err:
            raise TrainingError(f"cannot read log {path}: {describe_os_error(err)}") from None
        if total < size:
            raise TrainingError(f"log {path} is shorter ({total} bytes) than the checkpoint recorded ({size} bytes); {hint}")
        if got != digest:
            raise TrainingError(f"log {path} differs from what the checkpoint recorded (its first {size} bytes changed); {hint}")
        extra[name] = total - size
    return extra


def truncate_logs(run_dir: str | Path, record: Mapping[str, Any], names: Iterable[str] | None = None) -> None:
    """Cut each log back to its recorded size (after :func:`check_logs` passed) and fsync it."""
    run_dir = Path(run_dir)
    for name in _names(record, names):
        size, _ = _recorded(record, name, run_dir)
        path = _log_path(run_dir, name)
        try:
            with os.fdopen(os.open(path, os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC), "r+b") as f:
                if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                    raise TrainingError(f"log {path} is not a regular file")
                if os.fstat(f.fileno()).st_size < size:
                    raise TrainingError(f"log {path} is shorter than the checkpoint recorded; run check_logs first")
                f.truncate(size)
                f.flush()
                os.fsync(f.fileno())
        except OSError as err:
            raise TrainingError(f"cannot cut log {path} back to {size} bytes: {describe_os_error(err)}") from None
