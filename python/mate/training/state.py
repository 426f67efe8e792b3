"""The state of a run: counters carried across updates and checkpoints (`RunState`), the
run's log files (`RunLog`) and what a finished run returns (`TrainResult`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mate import files
from mate.algo.diagnostics import kl_diagnostics
from mate.config.train import TrainConfig
from mate.errors import TrainingError
from mate.training import rundir
from mate.training.rundir import DIAGNOSTICS_LOG, EPISODES_LOG, EVAL_LOG, LOG_FILES, METRICS_LOG, SUMMARY_NAME, TENSORBOARD_DIR


@dataclass
class RunState:
    """Counters carried from update to update and through checkpoints."""

    global_step: int = 0
    updates: int = 0
    episodes: int = 0
    eval_count: int = 0
    next_log: int = 0
    next_eval: int = 0
    next_save: int = 0
    recent: list[float] = field(default_factory=list)
    last_eval_step: int = -1
    last_eval: dict[str, float] = field(default_factory=dict)
    finished: bool = False
    last_save_time: float = field(default_factory=time.monotonic, metadata={"saved": False})

    @classmethod
    def start(cls, cfg: TrainConfig) -> RunState:
        return cls(next_log=cfg.log_interval, next_eval=cfg.eval_interval, next_save=cfg.save_interval)

    def episode_done(self, ep: dict, steps_into_rollout: int, log: RunLog) -> None:
        """Count and log an episode that ended `steps_into_rollout` env steps into the rollout
        being collected (`global_step` still counts up to the rollout's start)."""
        self.episodes += 1
        self.recent = (self.recent + [ep["return"]])[-100:]
        step = self.global_step + steps_into_rollout
        log.row(EPISODES_LOG, [step, ep["env"], ep["variant"], ep["length"], ep["return"], *ep["agent_returns"]])

    def checkpoint_due(self, cfg: TrainConfig) -> bool:
        """Every `save_interval` steps and every `save_seconds` of wall time (0 disables either)."""
        due = False
        if cfg.save_interval and self.global_step >= self.next_save:
            self.next_save += cfg.save_interval
            due = True
        if cfg.save_seconds and time.monotonic() - self.last_save_time >= cfg.save_seconds:
            due = True
        return due

    @property
    def recent_return(self) -> float | None:
        """The summary's `recent_return`: the mean return of the last 20 training episodes."""
        return float(np.mean(self.recent[-20:])) if self.recent else None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.metadata.get("saved", True)}

    def load(self, counters: dict[str, Any]) -> None:
        for f in dataclasses.fields(self):
            if f.metadata.get("saved", True) and f.name in counters:
                setattr(self, f.name, counters[f.name])
        self.recent = list(self.recent)
        self.last_eval = dict(self.last_eval)


class RunLog:
    """CSV logs of a run folder plus TensorBoard. Files are appended; on resume they are checked
    against the checkpoint's record of them (sizes and hashes) and cut back to the recorded sizes,
    so that a resumed run's logs equal an uninterrupted one's."""

    HEADERS = {
        EVAL_LOG: ["step", "mode", "episodes", "mean_return", "std_return", "mean_length", "returns"],
        METRICS_LOG: ["step", "update", "key", "value"],
        DIAGNOSTICS_LOG: ["step", "key", "value"],
    }

    def __init__(self, run_dir: Path, n_agents: int, tensorboard: bool, record: dict | None = None):
        self.run_dir = run_dir
        headers = {EPISODES_LOG: ["step", "env", "variant", "length", "return"] + [f"return_agent_{i}" for i in range(n_agents)]}
        headers.update(self.HEADERS)
        if record is not None:  # a mismatch is an error naming the file; rows after the checkpoint are cut
            rundir.check_logs(run_dir, record, LOG_FILES)
            rundir.truncate_logs(run_dir, record, LOG_FILES)
        self.files = {}
        for name in LOG_FILES:
            path = run_dir / name
            self.files[name] = _open_log(path)
            fresh = os.fstat(self.files[name].fileno()).st_size == 0
            if fresh:
                csv.writer(self.files[name]).writerow(headers[name])
        self.writer = None
        if tensorboard:
            tb = run_dir / TENSORBOARD_DIR
            if tb.is_symlink() or (os.path.lexists(tb) and not tb.is_dir()):
                for f in self.files.values():
                    f.close()
                what = "a symbolic link" if tb.is_symlink() else "not a folder"
                raise TrainingError(
                    f"the TensorBoard folder {tb} is {what}: event files go only into a folder of the run; "
                    "remove it (or train with --no-tensorboard)"
                )
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(str(run_dir / TENSORBOARD_DIR))
            except Exception:  # tensorboard not installed: the CSV logs are still written
                self.writer = None

    def row(self, name: str, values: list[Any]) -> None:
        csv.writer(self.files[name]).writerow(values)

    def scalar(self, key: str, value: float, step: int) -> None:
        if self.writer is not None:
            self.writer.add_scalar(key, value, step)

    def diagnostic(self, step: int, key: str, value: float) -> None:
        self.row(DIAGNOSTICS_LOG, [step, key, repr(value)])
        self.scalar(key, value, step)

    def metrics(
        self, state: RunState, rl: dict[str, torch.Tensor], mate: dict[str, torch.Tensor], start_step: int, start_time: float
    ) -> None:
        """The losses of the last update (per agent for MAA2C), the MATE losses and the
        embedding diagnostics."""
        step = state.global_step
        values: dict[str, float] = {"loss": rl["loss"].item()}
        for key in ("actor_loss", "value_loss", "entropy"):
            for i, v in enumerate(rl[key].tolist()):
                values[f"agent_{i}/{key}"] = v
        values.update({k: v.item() for k, v in mate.items() if v.dim() == 0})
        for key, value in values.items():
            self.row(METRICS_LOG, [step, state.updates, key, repr(value)])
            self.scalar(f"train/{key}", value, step)
        for key, value in kl_diagnostics(mate).items():
            self.diagnostic(step, key, value)
        if state.recent:
            self.scalar("train/episode_return", float(np.mean(state.recent[-10:])), step)
        self.scalar("perf/steps_per_second", (step - start_step) / max(time.perf_counter() - start_time, 1e-9), step)

    def record(self) -> dict[str, Any]:
        for f in self.files.values():
            f.flush()
        return rundir.log_record(self.run_dir, LOG_FILES)

    def close(self) -> None:
        for f in self.files.values():
            f.close()
        if self.writer is not None:
            self.writer.close()


def _open_log(path: Path) -> Any:
    """Open a run log for appending: a regular file of the run folder, never through a symlink
    (which would append the run's rows to whatever file it names)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as err:
        raise TrainingError(
            f"cannot open the log {path}: {files.describe_os_error(err)} (a log must be a regular file, not a link)"
        ) from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise TrainingError(f"the log {path} is not a regular file; remove it")
    return os.fdopen(fd, "a", newline="")


@dataclass
class TrainResult:
    """What `train()` returns: the run folder and summary figures."""

    run_dir: Path
    global_step: int
    updates: int
    episodes: int
    wall_time: float
    steps_per_second: float
    recent_return: float | None
    final_eval: dict[str, float] = field(default_factory=dict)
    already_finished: bool = False

    def to_json(self) -> dict[str, Any]:
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(self).items() if k != "already_finished"}

    @classmethod
    def finished(cls, run_dir: Path, saved: dict[str, Any]) -> TrainResult:
        """The result of a run that had already finished: its summary.json, or, where that is
        missing or unreadable (a run killed between its finished checkpoint and the summary), the
        summary its finished checkpoint `saved` holds, written to summary.json again."""
        fields = {f.name for f in dataclasses.fields(cls)}
        path = run_dir / SUMMARY_NAME
        try:
            data = json.loads(path.read_text())
            if not isinstance(data, dict) or not fields - {"run_dir", "already_finished"} <= set(data):
                raise ValueError("not a summary")
        except (OSError, ValueError, UnicodeDecodeError):
            data = _summary_of(saved)
            files.atomic_write_text(path, json.dumps({**data, "run_dir": str(run_dir)}, indent=2) + "\n")
        data = {k: v for k, v in data.items() if k in fields}
        data["run_dir"] = run_dir
        return cls(**data, already_finished=True)


def _summary_of(saved: dict[str, Any]) -> dict[str, Any]:
    """The summary a finished checkpoint holds; checkpoints written before it held one give the
    counters' figures, with wall time and speed 0 (not recorded)."""
    if isinstance(saved.get("summary"), dict):
        return dict(saved["summary"])
    c = saved["counters"]
    return {
        "global_step": c["global_step"],
        "updates": c["updates"],
        "episodes": c["episodes"],
        "wall_time": 0.0,
        "steps_per_second": 0.0,
        "recent_return": RunState(recent=list(c["recent"])).recent_return,
        "final_eval": dict(c["last_eval"]),
    }
