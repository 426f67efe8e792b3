"""The paper's teamwork-adaptation protocol and the Table-1 runs.

Protocol (paper sec. 4; docs/training.md "Protocol and Table 1"): train on the training task set for N_train steps, then fine-tune on
the testing task for N_test steps, loading actors, critics and their target critics; with MATE the
encoders, decoder and mixer are loaded and frozen. Baselines without MATE: **scratch** trains only
on the testing task; **fine-tune** is pre-trained on the training task like the MATE methods.

Folder layout under an output root: :mod:`mate.experiments.layout` (one training run is shared by
every row with that training task, method and seed).

A phase whose folder holds a finished run (`summary.json`) is reused; a phase interrupted after a
checkpoint is resumed; so re-running a command continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mate.config.registry import METHODS, method_algorithm
from mate.config.table1 import Table1Row, find_row
from mate.config.train import TrainConfig, make_config
from mate.errors import TrainingError
from mate.experiments import layout
from mate.training.loop import train
from mate.training.rundir import CONFIG_NAME, SUMMARY_NAME
from mate.training.state import TrainResult


@dataclass
class PhaseResult:
    """A finished (or reused) phase of a protocol run."""

    run_dir: Path
    reused: bool
    result: TrainResult | None


# Settings that may differ between a finished run and a request to run it again without
# changing what the run computed.
_REUSE_IGNORED = (
    "total_steps",
    "eval_interval",
    "save_interval",
    "log_interval",
    "tensorboard",
    "torch_threads",
    "save_seconds",
    "probe_episodes",
    "compile",
    "flush_denormal",
)


def check_reusable(cfg: TrainConfig, run_dir: Path, ignore: tuple[str, ...] = ()) -> None:
    """A finished run is reused only when it was run with the settings asked for now (apart from
    `ignore`)."""
    path = run_dir / CONFIG_NAME
    if not path.exists():
        raise TrainingError(f"{run_dir} holds summary.json but no config.json; remove the folder to rerun it")
    old = TrainConfig.from_dict(json.loads(path.read_text())).to_dict()
    new = cfg.to_dict()
    skip = _REUSE_IGNORED + ignore
    diffs = [k for k in sorted(set(old) | set(new)) if k not in skip and old.get(k) != new.get(k)]
    summary = json.loads((run_dir / SUMMARY_NAME).read_text())
    if summary.get("global_step", cfg.total_steps) < cfg.total_steps:
        diffs.append(f"total_steps (finished at {summary.get('global_step')}, asked for {cfg.total_steps})")
    if diffs:
        detail = "; ".join(d if d.startswith("total_steps") else f"{d}: {old.get(d)!r} there, {new.get(d)!r} asked" for d in diffs)
        raise TrainingError(
            f"{run_dir} holds a finished run with other settings ({detail}); use another output folder or the same settings"
        )


def _run_phase(cfg: TrainConfig, run_dir: Path, env_module: Any | None, progress: bool) -> PhaseResult:
    if (run_dir / SUMMARY_NAME).exists():
        check_reusable(cfg, run_dir)
        return PhaseResult(run_dir, True, None)
    # resuming continues a checkpointed phase and starts one that never checkpointed afresh
    return PhaseResult(run_dir, False, train(cfg, run_dir, resume=run_dir.is_dir(), env_module=env_module, progress=progress))


def fine_tune_config(
    source_run: str | Path,
    task: str,
    *,
    total_steps: int | str,
    seed: int = 0,
    profile: str | None = None,
    profile_overrides: dict[str, Any] | None = None,
    source_config: TrainConfig | None = None,
    **overrides: Any,
) -> TrainConfig:
    """Config of a fine-tuning run on `task` from a finished training run (same algorithm; MATE
    modules frozen). The source's settings come from its checkpoint, or are `source_config`."""
    if source_config is None:
        from mate.training.checkpoint import load_trained

        source_config = TrainConfig.from_dict(load_trained(source_run)["config"])
    cfg = make_config(
        task,
        source_config.algorithm,
        profile=profile or source_config.profile,
        profile_overrides=profile_overrides,
        total_steps=total_steps,
        seed=seed,
        init_from=str(source_run),
        **overrides,
    )
    if cfg.uses_mate:
        cfg.mate = source_config.mate
        cfg.mate.frozen = True
    return cfg


@dataclass(frozen=True)
class Phase:
    """One phase (training or testing) of one Table-1 row × method × seed: picklable, so the grid
    runner can ship it to a worker process or a Ray task."""

    kind: str
    """`train` (on the row's training task) or `test` (fine-tuning, or scratch training)."""
    row: str
    method: str
    seed: int
    out: str
    """Output root shared by every phase of a grid."""
    train_steps: int | None = None
    test_steps: int | None = None
    profile: str = "paper"
    profile_overrides: tuple[tuple[str, Any], ...] = ()
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def table_row(self) -> Table1Row:
        return find_row(self.row)

    @property
    def run_dir(self) -> Path:
        row = self.table_row
        test_task = None if self.kind == layout.TRAIN else row.test_task
        return layout.run_dir(self.out, layout.LayoutKey(self.kind, row.train_task, test_task, self.method, self.seed))  # type: ignore[arg-type]

    @property
    def depends_on(self) -> Phase | None:
        """The training phase a testing phase loads (none for scratch and for training phases)."""
        if self.kind == "train" or self.method == "scratch":
            return None
        return dataclasses.replace(self, kind="train")

    @property
    def label(self) -> str:
        return str(self.run_dir.relative_to(self.out))

    def config(self, source_config: TrainConfig | None = None) -> TrainConfig:
        """The run's config; a fine-tuning phase reads its source run, which must be finished
        (or takes the source's settings as `source_config`)."""
        row = self.table_row
        training = self.kind == "train"
        spec = (row.train if training else row.test)[self.method]
        budget = self.train_steps if training else self.test_steps
        task = row.train_task if training else row.test_task
        # explicit settings win over the row's learning rate and entropy coefficient
        settings: dict[str, Any] = {"lr": spec.lr, "entropy_coef": spec.entropy_coef, **dict(self.overrides)}
        common: dict[str, Any] = dict(
            total_steps=budget if budget is not None else spec.steps,
            seed=self.seed,
            profile=self.profile,
            profile_overrides=dict(self.profile_overrides),
        )
        source = self.depends_on
        if source is None:  # a training phase, or scratch
            return make_config(task, method_algorithm(self.method), **common, **settings)
        return fine_tune_config(source.run_dir, task, **common, source_config=source_config, **settings)

    def is_finished(self) -> bool:
        return (self.run_dir / SUMMARY_NAME).exists()

    def run(self, env_module: Any | None = None, progress: bool = False) -> PhaseResult:
        source = self.depends_on
        if source is not None and not source.is_finished():
            raise TrainingError(f"{self.label} needs the finished training run {source.run_dir}; run that phase first")
        return _run_phase(self.config(), self.run_dir, env_module, progress)


def plan_phases(
    row: str | Table1Row,
    method: str,
    seed: int,
    out_dir: str | Path,
    *,
    train_steps: int | None = None,
    test_steps: int | None = None,
    profile: str = "paper",
    profile_overrides: dict[str, Any] | None = None,
    **overrides: Any,
) -> list[Phase]:
    """The phases of one Table-1 row × method × seed, in the order they must run."""
    name = row.name if isinstance(row, Table1Row) else find_row(row).name
    if method not in METHODS:
        raise TrainingError(f"unknown method {method!r}; valid methods: {', '.join(METHODS)}")
    test = Phase(
        "test",
        name,
        method,
        seed,
        str(out_dir),
        train_steps,
        test_steps,
        profile,
        tuple(sorted((profile_overrides or {}).items())),
        tuple(sorted((k, v) for k, v in overrides.items() if v is not None)),
    )
    source = test.depends_on
    return [test] if source is None else [source, test]


def run_table1(
    row: str | Table1Row,
    method: str,
    seed: int,
    out_dir: str | Path,
    *,
    train_steps: int | None = None,
    test_steps: int | None = None,
    profile: str = "paper",
    profile_overrides: dict[str, Any] | None = None,
    env_module: Any | None = None,
    progress: bool = False,
    **overrides: Any,
) -> dict[str, PhaseResult]:
    """Run one Table-1 row × method × seed: training (except scratch), then the testing phase.

    `train_steps` / `test_steps` replace N_train / N_test (for quick runs); the published values
    are the defaults. `overrides` go to every phase's config (e.g. `eval_interval`).
    """
    phases = plan_phases(
        row,
        method,
        seed,
        out_dir,
        train_steps=train_steps,
        test_steps=test_steps,
        profile=profile,
        profile_overrides=profile_overrides,
        **overrides,
    )
    return {phase.kind: phase.run(env_module, progress) for phase in phases}
