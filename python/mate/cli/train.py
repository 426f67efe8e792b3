"""Training subcommands of the `mate` CLI: `train`, `fine-tune`, `table1-row`, `presets`.

`mate.cli.build_parser` calls `register(subparsers)`; each subcommand sets `func(args) -> int`.
Options are turned into a validated `TrainConfig` here and nowhere else. Errors are
`TrainingError` (a `MateError`), which the CLI prints as `mate: error: ...` with exit code 2.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import itertools
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from mate.cli import options
from mate.cli import types as ct
from mate.config.fields import field_specs
from mate.config.profile import PROFILE_PRESETS, make_profile
from mate.config.registry import ALGORITHMS, METHODS
from mate.config.steps import format_steps
from mate.config.table1 import TABLE1_ROWS
from mate.config.train import FAMILY_PRESETS, FAMILY_PROFILE_PRESETS, Maa2cConfig, TrainConfig, make_config
from mate.errors import TrainingInterrupted, UsageError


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


def _add_common(p: argparse.ArgumentParser, *, seed: bool = True) -> None:
    """The options every training command shares: one per config field (:mod:`mate.cli.options`)."""
    if seed:
        seed_spec = next(s for s in field_specs(TrainConfig) if s.name == "seed")
        options.field_option(p, seed_spec, default=0)
    options.add_config_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


_profile_overrides = options.profile_overrides
_overrides = options.config_overrides


def _flat(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def default_run_dir(name: str, cfg: TrainConfig, base: TrainConfig) -> Path:
    """`runs/<name>`, plus `-<8 hex>` when `cfg` has settings that differ from `base` (the same
    command without overrides): the first 8 hex digits of the SHA-256 of those settings (sorted
    JSON), so two commands differing in one option get two folders, the same command the same one,
    and a command without overrides keeps the plain name. The step budget is not a setting here
    (`--resume --steps` extends a run)."""
    have, plain = _flat(cfg.to_dict()), _flat(base.to_dict())
    changed = {k: v for k, v in have.items() if k != "total_steps" and plain.get(k, object()) != v}
    if not changed:
        return Path("runs") / name
    digest = hashlib.sha256(json.dumps(changed, sort_keys=True, default=str).encode()).hexdigest()[:8]
    return Path("runs") / f"{name}-{digest}"


def _print_result(result: Any) -> None:
    ret = "n/a" if result.recent_return is None else f"{result.recent_return:.4g}"
    print(
        f"run {result.run_dir}: {result.global_step} steps, {result.episodes} episodes, "
        f"{result.steps_per_second:.0f} steps/s, recent return {ret}, final eval {result.final_eval}"
    )


def cmd_train(args: argparse.Namespace) -> int:
    if not args.resume:
        _check_budget(args, steps=args.steps)
    from mate.training.loop import train

    if args.repair_config and not args.resume:
        raise UsageError("argument --repair-config: only with --resume RUN_DIR")
    if args.resume:
        run_dir = Path(args.resume)
        result = train(None, run_dir, resume=True, total_steps=args.steps, progress=not args.no_progress, repair_config=args.repair_config)
        if result.already_finished:
            print(f"run {run_dir} already finished at step {result.global_step}; nothing to do (pass a larger --steps to extend it)")
            return 0
    else:
        cfg = make_config(
            args.task,
            args.algorithm,
            profile=args.profile or "paper",
            profile_overrides=_profile_overrides(args),
            total_steps=args.steps or TrainConfig.total_steps,
            seed=args.seed,
            **_overrides(args),
        )
        if args.run_dir:
            run_dir = Path(args.run_dir)
        else:
            base = make_config(cfg.task, cfg.algorithm, profile=cfg.profile, total_steps=cfg.total_steps, seed=cfg.seed)
            run_dir = default_run_dir(f"{cfg.task}-{cfg.algorithm}-{cfg.profile}-s{cfg.seed}", cfg, base)
        result = train(cfg, run_dir, progress=not args.no_progress)
    _print_result(result)
    return 0


def cmd_fine_tune(args: argparse.Namespace) -> int:
    _check_budget(args, steps=args.steps)
    from mate.experiments.protocol import fine_tune_config
    from mate.training.checkpoint import load_trained
    from mate.training.loop import train

    source = TrainConfig.from_dict(load_trained(args.source)["config"])
    common: dict[str, Any] = {"total_steps": args.steps, "seed": args.seed, "profile": args.profile}
    cfg = fine_tune_config(
        args.source,
        args.task,
        source_config=copy.deepcopy(source),
        profile_overrides=_profile_overrides(args),
        **common,
        **_overrides(args),
    )
    if args.run_dir:
        run_dir = Path(args.run_dir)
    else:
        base = fine_tune_config(args.source, args.task, source_config=copy.deepcopy(source), **common)
        run_dir = default_run_dir(f"{cfg.task}-{cfg.algorithm}-finetune-s{cfg.seed}", cfg, base)
    result = train(cfg, run_dir, progress=not args.no_progress)
    _print_result(result)
    return 0


def cmd_table1(args: argparse.Namespace) -> int:
    _check_budget(args, train_steps=args.train_steps, test_steps=args.test_steps)
    from mate.training.resume import check_run_dir_text

    check_run_dir_text(args.out, "output folder")  # its phases' run folders lie inside it
    from mate.experiments.protocol import run_table1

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
    from mate.training.resume import check_run_dir_text

    check_run_dir_text(args.out, "output folder")  # its phases' run folders lie inside it
    from mate.experiments import grid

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
    planned, recorded = len(phases), list[Any]()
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
        if args.on_record is not None:
            for p in grid.restore_sources(phases, recorded, args.on_record):
                print(f"  restored   {p.label} from {args.on_record} (its trained weights, for the phases that fine-tune from it)")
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
        # the signal the grid got, or (`--workers 1`: the phase runs in this process and its loop
        # takes the signal) the one that stopped a phase; mate.cli.app adds the command to rerun
        signum = stop.signum or next((o.signum for o in report.outcomes if o.status == "interrupted" and o.signum), None)
        why = signal.Signals(signum).name if signum else "a phase was interrupted"
        raise TrainingInterrupted(
            f"grid stopped ({why}): running phases saved checkpoints", signum=signum or signal.SIGINT, run_dir=spec.out
        )
    if not report.ok:
        print("grid: some phases failed or were blocked; fix the cause and run the same command again to continue", file=sys.stderr)
        return 1
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    from mate.experiments import grid

    written = grid.write_record(args.grid_folder, args.to)
    for label in written:
        print(f"  recorded   {label}")
    print(f"record: {len(written)} runs of {args.grid_folder} written to {args.to}")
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
    from mate.experiments.bench import benchmark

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
    spec = {s.name: s for s in field_specs(TrainConfig)}
    options.field_option(t, spec["task"], default=TrainConfig.task)
    options.field_option(t, spec["algorithm"], default=TrainConfig.algorithm)
    options.field_option(t, spec["total_steps"])
    t.add_argument(
        "--run-dir",
        type=ct.folder_path,
        default=None,
        help="run folder (default runs/<task>-<algorithm>-<profile>-s<seed>, plus -<8 hex of the SHA-256 of the "
        "settings that differ from the defaults> when options change any)",
    )
    t.add_argument(
        "--resume",
        metavar="RUN_DIR",
        type=ct.folder_path,
        default=None,
        help="continue the run in RUN_DIR from its checkpoint (other options ignored; --steps sets the step budget)",
    )
    t.add_argument(
        "--repair-config",
        action="store_true",
        help="with --resume: rewrite RUN_DIR/config.json from the checkpoint's config (when it was deleted or edited)",
    )
    _add_common(t)
    t.set_defaults(func=cmd_train)

    f = subparsers.add_parser("fine-tune", help="fine-tune a trained run on a testing task (MATE modules frozen)")
    f.add_argument("--from", dest="source", type=ct.folder_path, required=True, help="finished training run folder (or checkpoint file)")
    f.add_argument("--task", required=True, help="testing task id")
    f.add_argument("--steps", type=ct.steps(1), default=100_000, help="fine-tuning env steps (default 100k)")
    f.add_argument(
        "--run-dir",
        type=ct.folder_path,
        default=None,
        help="run folder (default runs/<task>-<algorithm>-finetune-s<seed>, plus -<8 hex of the SHA-256 of the "
        "settings that differ from the defaults> when options change any)",
    )
    _add_common(f)
    f.set_defaults(func=cmd_fine_tune)

    r = subparsers.add_parser("table1-row", help="run one Table-1 row for one method and seed (train, then fine-tune)")
    r.add_argument("--row", required=True, help="row name TRAIN/TEST or its testing task (see `mate presets`)")
    r.add_argument("--method", choices=METHODS, required=True, help="scratch, fine-tune or a MATE variant")
    r.add_argument("--out", type=ct.folder_path, default="runs/table1", help="output root (default runs/table1)")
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
    g.add_argument("--out", type=ct.folder_path, default="runs/grid", help="output folder shared by all runs (default runs/grid)")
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
        type=ct.folder_path,
        default=None,
        help="a record of finished runs, as `mate record` writes it (e.g. docs/results/runs/curves): phases finished there "
        "are not run again; a training run a phase here fine-tunes from is restored from its trained weights there, "
        "or run again when the record has none",
    )
    g.add_argument("--dry-run", action="store_true", help="list the phases and their state, run nothing")
    _add_common(g, seed=False)
    g.set_defaults(func=cmd_grid)

    c = subparsers.add_parser(
        "record",
        help="copy a grid's runs' record (settings, summary, evaluations; trained weights of training runs) to a folder",
        description="Write the record of a grid folder's runs into RECORD (the folder `mate grid --on-record` reads, in the "
        "grid's layout; e.g. docs/results/runs/curves for runs/paper/curves): of each run config.json, eval.csv and "
        "summary.json, and of a training run its trained weights (source.pt), so a grid on another machine fine-tunes "
        "from them without training again. No checkpoints or episode logs. A finished run on record is not "
        "overwritten by an unfinished rerun.",
    )
    c.add_argument("grid_folder", type=ct.folder_path, help="the grid's --out folder")
    c.add_argument("--to", metavar="RECORD", type=ct.folder_path, required=True, help="the record folder")
    c.set_defaults(func=cmd_record)

    b = subparsers.add_parser("train-bench", help="training throughput: wall time, steps/s and MATE overhead")
    b.add_argument("--tasks", nargs="+", default=["rware-tiny-2ag", "rware-tiny-4ag"], help="tasks (default rware tiny 2ag and 4ag)")
    b.add_argument("--steps", type=ct.steps(1), default=100_000, help="env steps per run (default 100k)")
    b.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS), help="algorithms (default all)")
    b.add_argument(
        "--num-envs", type=ct.count(1, ct.MAX_ENVS), default=10, help="parallel envs (default 10; more for the throughput setting)"
    )
    b.add_argument("--out", type=ct.folder_path, default=None, help="folder for the runs (default a temp folder)")
    b.set_defaults(func=cmd_bench)

    p = subparsers.add_parser("presets", help="list profiles, family presets and Table-1 rows")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_presets)


def _format(n: int) -> str:  # kept for callers that print step counts
    return format_steps(n)
