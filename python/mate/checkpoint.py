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
    if payload["format"] != 1:
        raise TrainingError(f"checkpoint {path} has unsupported format {payload['format']!r}")
    return payload
