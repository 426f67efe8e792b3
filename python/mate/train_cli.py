"""Training subcommands of the `mate` CLI: `train`, `fine-tune`, `table1-row`, `presets`.

`mate.cli.build_parser` calls `register(subparsers)`; each subcommand sets `func(args) -> int`.
Options are turned into a validated `TrainConfig` here and nowhere else. Errors are
`TrainingError` (a `MateError`), which the CLI prints as `mate: error: ...` with exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from mate import cli_types as ct
from mate.config import (
    ALGORITHMS,
    FAMILY_PRESETS,
    FAMILY_PROFILE_PRESETS,
    METHODS,
    PROFILE_PRESETS,
    PROFILES,
    TABLE1_ROWS,
    Maa2cConfig,
    ProfileConfig,
    format_steps,
    make_config,
    make_profile,
)
from mate.errors import UsageError

PROFILE_FIELDS = [f.name for f in dataclasses.fields(ProfileConfig)]


def _check_budget(args: argparse.Namespace, **budgets: int | None) -> None:
    """Each step budget must cover at least one update (num_envs × n_steps env steps)."""
    per_update = (args.num_envs or Maa2cConfig.num_envs) * (args.n_steps or Maa2cConfig.n_steps)
    for option, value in budgets.items():
        if value is not None and value < per_update:
            raise UsageError(
                f"argument --{option.replace('_', '-')}: {value} steps are fewer than one update "
                f"({args.num_envs or Maa2cConfig.num_envs} envs x {args.n_steps or Maa2cConfig.n_steps} steps = {per_update}); "
                f"use at least {per_update}"
            )


def _add_common(p: argparse.ArgumentParser, *, task_default: str | None = "lbf-8x8-2p-2f", seed: bool = True) -> None:
    if seed:
        p.add_argument("--seed", type=ct.seed, default=0, help="seed of torch, numpy, random and the envs (default 0)")
    p.add_argument(
        "--profile",
        choices=PROFILES,
        default=None,
        help="behaviour profile: 'paper' (the method as described, default) or 'reference' (the released code)",
    )
    g = p.add_argument_group("profile settings (each overrides the chosen profile)")
    g.add_argument(
        "--returns-mask-offset",
        type=int,
        choices=(0, 1),
        default=None,
        help="1: returns cut by the step's own done flag; 0: the released code's off-by-one",
    )
    g.add_argument(
        "--bootstrap-truncation",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="bootstrap time-limit truncations from final_obs (paper profile, except on MPE: see `mate presets`) instead of treating them as terminal",
    )
    g.add_argument(
        "--adam-eps",
        type=ct.positive_float,
        default=None,
        help="Adam epsilon of both optimisers (default 1e-8, as the published runs; the paper's text says 1e-3)",
    )
    g.add_argument(
        "--encoder-state",
        choices=("carried", "reference"),
        default=None,
        help="MATE encoder GRU state carried through the episode, or as released",
    )
    g.add_argument(
        "--embedding-alignment",
        choices=("previous_transition", "reference"),
        default=None,
        help="embedding at t from the trajectory up to t-1, or the released alignment",
    )
    g.add_argument("--kl-reduction", choices=("mean", "sum"), default=None, help="KL averaged over samples (paper) or summed")
    g.add_argument(
        "--recon-reduction",
        choices=("sum", "mean"),
        default=None,
        help="MATE reconstruction error per sample: squared norm (paper eq. 3) or mean over output elements (released)",
    )
    g.add_argument(
        "--encoder-bptt",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="back-propagate the MATE loss through the encoder GRU over each rollout segment (paper) or not (released)",
    )
    g.add_argument(
        "--actor-bptt",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="back-propagate the A2C loss through the actor GRU over each segment (default off, as released)",
    )
    g.add_argument(
        "--mixture-kl",
        choices=("weighted", "per_agent"),
        default=None,
        help="Mix-MATE KL: mixture-weighted agents' KLs (the paper's bound) or their plain mean (released)",
    )
    g.add_argument(
        "--mixer-architecture",
        choices=("linear", "mlp"),
        default=None,
        help="Mix-MATE mixer: one linear layer + softmax (paper) or a 64-unit hidden layer (released)",
    )
    g.add_argument(
        "--mixer-training",
        choices=("expected_loss", "none"),
        default=None,
        help="Mix-MATE mixer trained through the expected reconstruction loss, or untrained",
    )
    g.add_argument(
        "--mate-terminal-transitions",
        choices=("include", "drop"),
        default=None,
        help="use episode-ending transitions as decoder targets (with final_obs) or drop them",
    )
    g.add_argument(
        "--finetune-load-targets",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="fine-tuning restores the target critics (paper) or leaves them random (reference)",
    )
    g.add_argument(
        "--finetune-load-optimiser",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="fine-tuning restores the MAA2C Adam state (reference) or starts it fresh (paper)",
    )
    h = p.add_argument_group("hyperparameters (defaults: the task family's published values)")
    h.add_argument("--lr", type=ct.positive_float, default=None, help="MAA2C learning rate (RWARE 5e-4, others 3e-4)")
    h.add_argument("--entropy-coef", type=ct.float_range(0.0, 100.0), default=None, help="entropy coefficient (default 0.01)")
    h.add_argument("--num-envs", type=ct.count(1, ct.MAX_ENVS), default=None, help="parallel training envs (default 10)")
    h.add_argument("--n-steps", type=ct.count(1, 10_000), default=None, help="rollout length / n of n-step returns (default 5)")
    h.add_argument("--gamma", type=ct.probability, default=None, help="discount (default 0.99)")
    h.add_argument(
        "--standardise-rewards",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="per-batch, per-agent z-score of the rewards in the RL loss (default on, as the published runs)",
    )
    h.add_argument("--mate-lr", type=ct.positive_float, default=None, help="MATE learning rate (default 1e-4)")
    h.add_argument("--latent-dim", type=ct.count(1, 1024), default=None, help="MATE embedding size d (default 3)")
    r = p.add_argument_group("logging")
    r.add_argument("--eval-interval", type=ct.steps(0), default=None, help="evaluate every N env steps (default: only at the end)")
    r.add_argument(
        "--eval-episodes",
        type=ct.count(0, ct.MAX_ENVS),
        default=None,
        help="episodes per evaluation, stochastic and greedy each (default 8)",
    )
    r.add_argument("--save-interval", type=ct.steps(0), default=None, help="checkpoint every N env steps (default 1M; 0: off)")
    r.add_argument(
        "--save-seconds",
        type=ct.float_range(0.0, 1e9),
        default=None,
        help="also checkpoint every S seconds of wall time (default 300; 0: off)",
    )
    r.add_argument(
        "--probe-episodes",
        type=ct.count(0, ct.MAX_ENVS),
        default=None,
        help="episodes of the embeddings' linear variant probe at each evaluation (default 32; 0: off)",
    )
    r.add_argument("--log-interval", type=ct.steps(0), default=None, help="write losses every N env steps (default 10k)")
    r.add_argument(
        "--compile",
        action="store_true",
        default=None,
        help="torch.compile the losses (about 40 s each at start-up; MATE updates about 2.4x faster: for long runs)",
    )
    r.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard event files")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")


def _profile_overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {k: getattr(args, k) for k in PROFILE_FIELDS if getattr(args, k, None) is not None}


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    keys = [
        "lr",
        "entropy_coef",
        "num_envs",
        "n_steps",
        "gamma",
        "standardise_rewards",
        "mate_lr",
        "latent_dim",
        "eval_interval",
        "eval_episodes",
        "save_interval",
        "save_seconds",
        "probe_episodes",
        "log_interval",
        "compile",
    ]
    out = {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}
    if getattr(args, "no_tensorboard", False):
        out["tensorboard"] = False
    return out


def _print_result(result: Any) -> None:
    ret = "n/a" if result.recent_return is None else f"{result.recent_return:.4g}"
    print(
        f"run {result.run_dir}: {result.global_step} steps, {result.episodes} episodes, "
        f"{result.steps_per_second:.0f} steps/s, recent return {ret}, final eval {result.final_eval}"
    )


def cmd_train(args: argparse.Namespace) -> int:
    if not args.resume:
        _check_budget(args, steps=args.steps)
    from mate.train import train

    if args.resume:
        run_dir = Path(args.resume)
        result = train(None, run_dir, resume=True, total_steps=args.steps, progress=not args.no_progress)
        if result.already_finished:
            print(f"run {run_dir} already finished at step {result.global_step}; nothing to do (pass a larger --steps to extend it)")
            return 0
    else:
        cfg = make_config(
            args.task,
            args.algorithm,
            profile=args.profile or "paper",
            profile_overrides=_profile_overrides(args),
            total_steps=args.steps or 100_000,
            seed=args.seed,
            **_overrides(args),
        )
        run_dir = Path(args.run_dir or f"runs/{cfg.task}-{cfg.algorithm}-{cfg.profile}-s{cfg.seed}")
        result = train(cfg, run_dir, progress=not args.no_progress)
    _print_result(result)
    return 0


def cmd_fine_tune(args: argparse.Namespace) -> int:
    _check_budget(args, steps=args.steps)
    from mate.experiments import fine_tune_config
    from mate.train import train

    cfg = fine_tune_config(
        args.source,
        args.task,
        total_steps=args.steps,
        seed=args.seed,
        profile=args.profile,
        profile_overrides=_profile_overrides(args),
        **_overrides(args),
    )
    run_dir = Path(args.run_dir or f"runs/{cfg.task}-{cfg.algorithm}-finetune-s{cfg.seed}")
    result = train(cfg, run_dir, progress=not args.no_progress)
    _print_result(result)
    return 0


def cmd_table1(args: argparse.Namespace) -> int:
    _check_budget(args, train_steps=args.train_steps, test_steps=args.test_steps)
    from mate.experiments import run_table1

    phases = run_table1(
        args.row,
        args.method,
        args.seed,
        args.out,
        train_steps=args.train_steps,
        test_steps=args.test_steps,
        profile=args.profile or "paper",
        profile_overrides=_profile_overrides(args),
        progress=not args.no_progress,
        **_overrides(args),
    )
    for name, phase in phases.items():
        state = "reused" if phase.reused else "done"
        print(f"{name}: {phase.run_dir} ({state})")
        if phase.result is not None:
            _print_result(phase.result)
    return 0


def cmd_grid(args: argparse.Namespace) -> int:
    _check_budget(args, train_steps=args.train_steps, test_steps=args.test_steps)
    from mate import grid

    spec = grid.GridSpec(
        rows=tuple(grid.select_rows(args.rows)),
        methods=tuple(dict.fromkeys(args.methods)),
        seeds=tuple(range(args.seeds)) if args.seed_list is None else tuple(dict.fromkeys(args.seed_list)),
        out=args.out,
        train_steps=args.train_steps,
        test_steps=args.test_steps,
        profile=args.profile or "paper",
        profile_overrides=tuple(sorted(_profile_overrides(args).items())),
        overrides=tuple(sorted(_overrides(args).items())),
        only=args.phases,
    )
    phases = spec.phases()
    planned, recorded = len(phases), []
    if args.on_record is not None:
        phases, recorded = grid.split_on_record(phases, args.on_record)
    states = grid.status_table(phases)
    todo = sum(state != "finished" for _, state in states)
    on_record = f", {len(recorded)} finished on record in {args.on_record}" if args.on_record is not None else ""
    print(
        f"grid: {len(spec.rows)} rows x {len(spec.methods)} methods x {len(spec.seeds)} seeds = {planned} phases, "
        f"{todo} to run{on_record}, into {spec.out}"
    )
    if args.dry_run:
        for label, state in [*states, *((p.label, "on record") for p in recorded)]:
            print(f"  {state:<12} {label}")
        return 0
    if args.ray is not None:
        grid.check_ray_address(args.ray)
    with grid.lock_grid(spec.out):  # a second grid into this folder stops here, with a clear error
        grid.record_spec(spec)
        status = grid.StatusFile(spec.out, phases)
        started = time.perf_counter()
        total = len(phases)
        counter = itertools.count(1)

        def show(o: grid.Outcome) -> None:
            status.update(o)
            seen = next(counter)
            line = f"[{seen}/{total} {time.perf_counter() - started:7.0f}s] {o.status:<8} {o.label} ({o.wall_s:.0f}s)"
            print(line + (f"\n    {o.error}" if o.error else ""), flush=True)

        with grid.GridStop() as stop:
            if args.ray is not None:
                report = grid.run_ray(phases, args.ray, args.cpus_per_run, on_outcome=show)
            else:
                report = grid.run_local(phases, args.workers, on_outcome=show, stop=stop.requested)
    print(report.summary())
    if report.stopped:
        why = stop.signal or "a phase was interrupted"
        print(f"grid stopped ({why}): running phases saved checkpoints; run the same command again to continue", file=sys.stderr)
        return 128 + (stop.signum or signal.SIGINT)
    if not report.ok:
        print("grid: some phases failed or were blocked; fix the cause and run the same command again to continue", file=sys.stderr)
        return 1
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    if args.json:
        out = {
            "profiles": {name: dataclasses.asdict(make_profile(name)) for name in PROFILE_PRESETS},
            "families": FAMILY_PRESETS,
            "family_profiles": FAMILY_PROFILE_PRESETS,
            "algorithms": list(ALGORITHMS),
            "methods": list(METHODS),
            "table1": [
                {
                    "name": r.name,
                    "train_task": r.train_task,
                    "test_task": r.test_task,
                    "n_train": r.n_train,
                    "n_test": r.n_test,
                    "test": {m: dataclasses.asdict(s) for m, s in r.test.items()},
                }
                for r in TABLE1_ROWS
            ],
        }
        print(json.dumps(out, indent=2))
        return 0
    print("profiles:")
    for name in PROFILE_PRESETS:
        prof = dataclasses.asdict(make_profile(name))
        print(f"  {name}: " + ", ".join(f"{k}={v}" for k, v in prof.items()))
    for name, families in FAMILY_PROFILE_PRESETS.items():
        for fam, vals in families.items():
            print(f"  {name} on {fam} tasks: " + ", ".join(f"{k}={v}" for k, v in vals.items()))
    print("task families (MAA2C lr, entropy):")
    for fam, vals in FAMILY_PRESETS.items():
        print(f"  {fam}: lr={vals['lr']:g} entropy_coef={vals['entropy_coef']:g}")
    print(f"algorithms: {', '.join(ALGORITHMS)}")
    print(f"Table-1 methods: {', '.join(METHODS)}")
    print("Table-1 rows (mate table1-row --row NAME --method METHOD --seed K):")
    for r in TABLE1_ROWS:
        ent = {m: s.entropy_coef for m, s in r.test.items() if s.entropy_coef != 0.01}
        extra = f" test entropy {ent}" if ent else ""
        print(f"  {r.describe()} lr={r.test['scratch'].lr:g}{extra}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from mate.experiments import benchmark

    rows = benchmark(tuple(args.tasks), args.steps, tuple(args.algorithms), args.num_envs, args.out)
    print(f"{'task':<18} {'algorithm':<9} {'envs':>4} {'steps':>8} {'wall s':>8} {'steps/s':>9} {'overhead':>9}")
    for r in rows:
        over = "" if r["overhead_pct"] is None else f"{r['overhead_pct']:+.1f}%"
        print(
            f"{r['task']:<18} {r['algorithm']:<9} {r['num_envs']:>4} {r['steps']:>8} {r['wall_s']:>8.1f} {r['steps_per_s']:>9.0f} {over:>9}"
        )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the training subcommands to the `mate` CLI's subparsers."""
    t = subparsers.add_parser("train", help="train MAA2C (optionally with Ind/Cen/Mix-MATE) on a task")
    t.add_argument("--task", default="lbf-8x8-2p-2f", help="task id (see `mate tasks`; default lbf-8x8-2p-2f)")
    t.add_argument("--algorithm", choices=ALGORITHMS, default="maa2c", help="maa2c (no MATE) or a MATE variant (default maa2c)")
    t.add_argument("--steps", type=ct.steps(1), default=None, help="env steps summed over envs, e.g. 100k, 5M (default 100k)")
    t.add_argument("--run-dir", default=None, help="run folder (default runs/<task>-<algorithm>-<profile>-s<seed>)")
    t.add_argument(
        "--resume",
        metavar="RUN_DIR",
        default=None,
        help="continue the run in RUN_DIR from its checkpoint (other options ignored; --steps may extend it)",
    )
    _add_common(t)
    t.set_defaults(func=cmd_train)

    f = subparsers.add_parser("fine-tune", help="fine-tune a trained run on a testing task (MATE modules frozen)")
    f.add_argument("--from", dest="source", required=True, help="finished training run folder (or checkpoint file)")
    f.add_argument("--task", required=True, help="testing task id")
    f.add_argument("--steps", type=ct.steps(1), default=100_000, help="fine-tuning env steps (default 100k)")
    f.add_argument("--run-dir", default=None, help="run folder (default runs/<task>-<algorithm>-finetune-s<seed>)")
    _add_common(f)
    f.set_defaults(func=cmd_fine_tune)

    r = subparsers.add_parser("table1-row", help="run one Table-1 row for one method and seed (train, then fine-tune)")
    r.add_argument("--row", required=True, help="row name TRAIN/TEST or its testing task (see `mate presets`)")
    r.add_argument("--method", choices=METHODS, required=True, help="scratch, fine-tune or a MATE variant")
    r.add_argument("--out", default="runs/table1", help="output root (default runs/table1)")
    r.add_argument("--train-steps", type=ct.steps(1), default=None, help="override N_train (default: the paper's)")
    r.add_argument("--test-steps", type=ct.steps(1), default=None, help="override N_test (default: the paper's)")
    _add_common(r)
    r.set_defaults(func=cmd_table1)

    g = subparsers.add_parser(
        "grid",
        help="run Table-1 rows x methods x seeds (shared training runs; resumable; local pool or Ray)",
        description="Run a grid of Table-1 rows x methods x seeds into one folder. Finished runs are skipped, "
        "interrupted ones resume from their checkpoints: run the same command again to continue.",
    )
    g.add_argument(
        "--rows", nargs="+", default=["lbf"], help="blocks (rware, mpe, bpush, lbf, all), row names or testing tasks (default lbf)"
    )
    g.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS), help="methods (default all five)")
    g.add_argument("--seeds", type=ct.count(1, 1000), default=3, help="seeds 0..K-1 (default 3)")
    g.add_argument("--seed-list", type=ct.seed, nargs="+", default=None, help="explicit seeds (overrides --seeds)")
    g.add_argument("--out", default="runs/grid", help="output folder shared by all runs (default runs/grid)")
    g.add_argument("--train-steps", type=ct.steps(1), default=None, help="N_train of every row (default: the paper's)")
    g.add_argument("--test-steps", type=ct.steps(1), default=None, help="N_test of every row (default: the paper's)")
    g.add_argument(
        "--workers", type=ct.count(1, 1024), default=max(1, (os.cpu_count() or 2)), help="local worker processes (default: CPU count)"
    )
    g.add_argument(
        "--ray", metavar="ADDRESS", default=None, help="run on Ray: HOST:PORT, ray://HOST:PORT, auto (a running cluster) or local"
    )
    g.add_argument("--cpus-per-run", type=ct.count(1, 1024), default=1, help="CPUs reserved by each Ray task (default 1)")
    g.add_argument(
        "--phases",
        choices=("all", "train"),
        default="all",
        help="all phases (default), or only the training phases: the training-phase curves of fine-tune and the MATE variants",
    )
    g.add_argument(
        "--on-record",
        metavar="DIR",
        default=None,
        help="a folder of finished runs' config.json and summary.json in the grid's layout (e.g. docs/results/runs/curves): "
        "phases finished there are not run again, unless a phase that runs needs their checkpoint",
    )
    g.add_argument("--dry-run", action="store_true", help="list the phases and their state, run nothing")
    _add_common(g, seed=False)
    g.set_defaults(func=cmd_grid)

    b = subparsers.add_parser("train-bench", help="training throughput: wall time, steps/s and MATE overhead")
    b.add_argument("--tasks", nargs="+", default=["rware-tiny-2ag", "rware-tiny-4ag"], help="tasks (default rware tiny 2ag and 4ag)")
    b.add_argument("--steps", type=ct.steps(1), default=100_000, help="env steps per run (default 100k)")
    b.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS), help="algorithms (default all)")
    b.add_argument(
        "--num-envs", type=ct.count(1, ct.MAX_ENVS), default=10, help="parallel envs (default 10; more for the throughput setting)"
    )
    b.add_argument("--out", default=None, help="folder for the runs (default a temp folder)")
    b.set_defaults(func=cmd_bench)

    p = subparsers.add_parser("presets", help="list profiles, family presets and Table-1 rows")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_presets)


def _format(n: int) -> str:  # kept for callers that print step counts
    return format_steps(n)
