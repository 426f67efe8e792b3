"""The paper's teamwork-adaptation protocol and the Table-1 runs.

Protocol (paper §4, spec §4.8): train on the training task set for N_train steps, then fine-tune on
the testing task for N_test steps, loading actors, critics and their target critics; with MATE the
encoders, decoder and mixer are loaded and frozen. Baselines without MATE: **scratch** trains only
on the testing task; **fine-tune** is pre-trained on the training task like the MATE methods.

Folder layout under an output root (one training run is shared by every row with that training
task, method and seed):

    <out>/train/<train_task>/<method>/seed<k>/         training phase
    <out>/test/<train_task>--<test_task>/<method>/seed<k>/   fine-tuning or scratch phase

A phase whose folder holds a finished run (`summary.json`) is reused; a phase interrupted after a
checkpoint is resumed; so re-running a command continues where it stopped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mate.config import (
    METHODS,
    Table1Row,
    TrainConfig,
    TrainingError,
    find_row,
    make_config,
    method_algorithm,
)
from mate.maa2c import TrainResult, train


@dataclass
class PhaseResult:
    """A finished (or reused) phase of a protocol run."""

    run_dir: Path
    reused: bool
    result: TrainResult | None


def _run_phase(cfg: TrainConfig, run_dir: Path, env_module: Any | None, progress: bool) -> PhaseResult:
    if (run_dir / "summary.json").exists():
        return PhaseResult(run_dir, True, None)
    resume = (run_dir / "checkpoint.pt").exists()
    return PhaseResult(run_dir, False, train(cfg, run_dir, resume=resume, env_module=env_module, progress=progress))


def fine_tune_config(
    source_run: str | Path,
    task: str,
    *,
    total_steps: int | str,
    seed: int = 0,
    profile: str | None = None,
    profile_overrides: dict[str, Any] | None = None,
    **overrides: Any,
) -> TrainConfig:
    """Config of a fine-tuning run on `task` from a finished training run (same algorithm; MATE
    modules frozen)."""
    from mate.checkpoint import load_checkpoint

    src = TrainConfig.from_dict(load_checkpoint(source_run)["config"])
    cfg = make_config(
        task,
        src.algorithm,
        profile=profile or src.profile,
        profile_overrides=profile_overrides,
        total_steps=total_steps,
        seed=seed,
        init_from=str(source_run),
        **overrides,
    )
    if cfg.uses_mate:
        cfg.mate = src.mate
        cfg.mate.frozen = True
    return cfg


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
    if isinstance(row, str):
        row = find_row(row)
    if method not in METHODS:
        raise TrainingError(f"unknown method {method!r}; valid methods: {', '.join(METHODS)}")
    algorithm = method_algorithm(method)
    out = Path(out_dir)
    phases: dict[str, PhaseResult] = {}
    test_spec = row.test[method]
    test_dir = out / "test" / f"{row.train_task}--{row.test_task}" / method / f"seed{seed}"
    n_test = test_steps if test_steps is not None else test_spec.steps
    if method == "scratch":
        cfg = make_config(
            row.test_task,
            algorithm,
            profile=profile,
            profile_overrides=profile_overrides,
            total_steps=n_test,
            seed=seed,
            lr=test_spec.lr,
            entropy_coef=test_spec.entropy_coef,
            **overrides,
        )
        phases["test"] = _run_phase(cfg, test_dir, env_module, progress)
        return phases

    train_spec = row.train[method]
    train_dir = out / "train" / row.train_task / method / f"seed{seed}"
    cfg = make_config(
        row.train_task,
        algorithm,
        profile=profile,
        profile_overrides=profile_overrides,
        total_steps=train_steps if train_steps is not None else train_spec.steps,
        seed=seed,
        lr=train_spec.lr,
        entropy_coef=train_spec.entropy_coef,
        **overrides,
    )
    phases["train"] = _run_phase(cfg, train_dir, env_module, progress)
    ft = fine_tune_config(
        train_dir,
        row.test_task,
        total_steps=n_test,
        seed=seed,
        profile=profile,
        profile_overrides=profile_overrides,
        lr=test_spec.lr,
        entropy_coef=test_spec.entropy_coef,
        **overrides,
    )
    phases["test"] = _run_phase(ft, test_dir, env_module, progress)
    return phases


def benchmark(
    tasks: tuple[str, ...] = ("rware-tiny-2ag", "rware-tiny-4ag"),
    steps: int = 100_000,
    algorithms: tuple[str, ...] = ("maa2c", "ind-mate", "cen-mate", "mix-mate"),
    num_envs: int = 10,
    out_dir: str | Path | None = None,
    env_module: Any | None = None,
) -> list[dict[str, Any]]:
    """Wall time and env-steps/s of training at the paper's settings (the runtime appendix table).

    No evaluation, checkpoint only at the end, no TensorBoard. Returns one row per (task, algorithm)
    with the overhead relative to `maa2c` on the same task.
    """
    import tempfile

    rows: list[dict[str, Any]] = []
    root = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="mate-bench-"))
    for task in tasks:
        base = None
        for algorithm in algorithms:
            cfg = make_config(
                task, algorithm, total_steps=steps, num_envs=num_envs, eval_episodes=0, tensorboard=False, log_interval=10**12
            )
            res = train(cfg, root / f"{task}-{algorithm}-{num_envs}envs", env_module=env_module)
            base = res.wall_time if algorithm == "maa2c" else base
            rows.append(
                {
                    "task": task,
                    "algorithm": algorithm,
                    "num_envs": num_envs,
                    "steps": res.global_step,
                    "wall_s": res.wall_time,
                    "steps_per_s": res.steps_per_second,
                    "overhead_pct": None if base is None or algorithm == "maa2c" else 100.0 * (res.wall_time / base - 1.0),
                }
            )
    return rows
