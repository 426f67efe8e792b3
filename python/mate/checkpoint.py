"""Checkpoint files: atomic writes and validated reads.

A checkpoint is one `torch.save` file (`checkpoint.pt` in the run folder) holding everything needed
to continue a run bit-exactly: networks, target critics, both optimisers, torch/numpy/Python RNG
states, the training envs' full state (`VecEnv.get_state()` and `rng_state()`), the rollout state
carried between updates (current observation, actor and encoder hidden states, embeddings),
counters, and the sizes of the run's log files at that moment (used to cut logs back on resume).

It is written to a temporary file in the same folder, flushed and fsync'ed, then renamed over the
old one (`os.replace` is atomic on POSIX and Windows), so an interruption leaves either the old or
the new checkpoint, never a partial one.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from mate.config import TrainingError

CHECKPOINT_NAME = "checkpoint.pt"
REQUIRED_KEYS = ("format", "config", "env_spec", "agent", "optimiser", "counters")


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """Write `payload` to `path` atomically (write to a temp file, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    payload = {"format": FORMAT_VERSION, **payload}
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or the `checkpoint.pt` inside a run folder."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.exists():
        raise TrainingError(f"checkpoint not found: {path}")
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and validate a checkpoint; a missing or corrupt file raises `TrainingError`."""
    path = resolve_checkpoint(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:
        raise TrainingError(f"corrupt checkpoint {path}: {type(err).__name__}: {err}") from err
    if not isinstance(payload, dict) or any(k not in payload for k in REQUIRED_KEYS):
        raise TrainingError(f"corrupt checkpoint {path}: not a MATE training checkpoint")
    if payload["format"] != FORMAT_VERSION:
        raise TrainingError(
            f"checkpoint {path} has format {payload['format']!r}; this version reads format {FORMAT_VERSION} "
            "(the networks' parameters changed); retrain, or use the version that wrote it"
        )
    return payload


# --- run-folder helpers (interim; see the reliability work) -----------------------------------

import fcntl  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402

LOCK_NAME = ".lock"
FORMAT_VERSION = 2


class RunLock:
    """An exclusive lock on a run folder for as long as a run writes it."""

    def __init__(self, run_dir: str | Path):
        self.run_dir = Path(run_dir)
        self._file = None

    def __enter__(self) -> RunLock:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        f = open(self.run_dir / LOCK_NAME, "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            f.close()
            raise TrainingError(f"run folder {self.run_dir} is in use by another run") from err
        self._file = f
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def log_record(run_dir: str | Path, names: tuple[str, ...]) -> dict[str, Any]:
    run_dir = Path(run_dir)
    sizes, hashes = {}, {}
    for name in names:
        path = run_dir / name
        data = path.read_bytes() if path.exists() else b""
        sizes[name], hashes[name] = len(data), hashlib.sha256(data).hexdigest()
    return {"sizes": sizes, "sha256": hashes}


def check_logs(run_dir: str | Path, record: dict[str, Any], names: tuple[str, ...]) -> None:
    run_dir = Path(run_dir)
    for name in names:
        size = record["sizes"].get(name, 0)
        path = run_dir / name
        data = path.read_bytes()[:size] if path.exists() else b""
        if len(data) < size or hashlib.sha256(data).hexdigest() != record["sha256"].get(name):
            raise TrainingError(f"log {path} does not match the checkpoint's record of it")


def clean_stale_temps(run_dir: str | Path) -> None:
    for p in Path(run_dir).glob("*.tmp"):
        p.unlink(missing_ok=True)


def atomic_write_text(path: str | Path, text: str) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


_ = json
