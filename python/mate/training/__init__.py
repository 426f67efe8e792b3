"""Training: the loop (`loop`), the run's state and logs (`state`), evaluation (`evaluation`),
resume and fine-tune loading (`resume`), stop signals (`signals`), the checkpoint format
(`checkpoint`) and the run folder's files (`rundir`). Imports torch (except `rundir`)."""

from __future__ import annotations

from typing import Any

__all__ = ["TrainResult", "train"]


def __getattr__(name: str) -> Any:  # lazy: `mate.training.rundir` must not pay for torch
    if name == "train":
        from mate.training.loop import train

        return train
    if name == "TrainResult":
        from mate.training.state import TrainResult

        return TrainResult
    raise AttributeError(f"module 'mate.training' has no attribute {name!r}")
