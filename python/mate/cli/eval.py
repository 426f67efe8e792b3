"""The `mate eval` subcommand: a team's returns over N episodes, from a team bundle (ONNX
Runtime, `mate.export.team`) or a training run folder (its torch networks), with the statistics
`mate-rt eval` prints (mean, IQM, bootstrap 95% CI), as text or JSON.

Episodes are the first episode of each of `--episodes` env instances, instance i drawing from
stream i of `--seed`, as in `mate-rt eval` and in a run's own evaluations; `--greedy` takes the
argmax of the logits. Errors are `MateError`s (`mate: error: ...`, exit code 2).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from mate.cli import types as ct
from mate.config.train import MAX_ENVS


def evaluate_run(run_dir: Path, task: str | None, episodes: int, seed: int, greedy: bool) -> dict[str, Any]:
    """A run folder's team (its checkpoint's torch networks) evaluated like a bundle."""
    from mate import envs
    from mate.export.onnx import load_team
    from mate.export.team import evaluation_result
    from mate.training.evaluation import evaluate

    agent, mate, cfg, _ = load_team(run_dir)
    task = task or cfg.task
    vec = envs.VecEnv(task, episodes, seed=seed)
    eps = evaluate(agent, mate, vec, cfg.profile_settings, greedy=greedy, seed=seed)
    return evaluation_result(task, mate.variant if mate is not None else "none", eps, seed=seed, greedy=greedy)


def cmd_eval(args: argparse.Namespace) -> int:
    from mate.errors import ExportError
    from mate.export.bundle import MANIFEST_NAME

    target: Path = args.target
    if (target / MANIFEST_NAME).is_file():
        from mate.export.team import evaluate_bundle

        result = evaluate_bundle(target, args.task, episodes=args.episodes, seed=args.seed, greedy=args.greedy)
        source = "bundle"
    elif target.is_dir() or target.is_file():
        result = evaluate_run(target, args.task, args.episodes, args.seed, args.greedy)
        source = "run"
    else:
        raise ExportError(f"{target} ({target.resolve()}) is neither a team bundle (a folder with {MANIFEST_NAME}) nor a run folder")
    if args.json:
        print(json.dumps({"target": str(target), "source": source, **result}, indent=2))
        return 0
    mode = "greedy" if args.greedy else "sampled"
    print(
        f"{result['variant']} team ({target}, {source}) on {result['task']}: {result['episodes']} episodes, seed {args.seed}, {mode} actions"
    )
    lo, hi = result["ci95"]
    mean_len = sum(result["lengths"]) / max(len(result["lengths"]), 1)
    print(f"  return mean {result['mean']:.4f}  IQM {result['iqm']:.4f}  95% CI [{lo:.4f}, {hi:.4f}]  mean length {mean_len:.1f}")
    shown = ", ".join(f"{r:.3f}" for r in result["returns"][:16])
    print(f"  returns [{shown}{', ...' if len(result['returns']) > 16 else ''}]")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `eval` to the `mate` command's subparsers (without importing torch or onnxruntime)."""
    p = subparsers.add_parser("eval", help="a team's returns over N episodes, from a team bundle or a run folder (mean, IQM, 95%% CI)")
    p.add_argument("target", type=Path, metavar="BUNDLE_OR_RUN", help="team bundle folder (mate export) or training run folder")
    p.add_argument("--task", default=None, help="task id (default: the task the team was trained on)")
    p.add_argument("--episodes", type=ct.count(1, MAX_ENVS), default=8, help="episodes, one env instance each (default 8)")
    p.add_argument("--seed", type=ct.seed, default=0, help="seed of the envs (stream i for instance i) and of the sampling")
    p.add_argument("--greedy", action="store_true", help="greedy actions (argmax of the logits) instead of sampling")
    p.add_argument("--json", action="store_true", help="print JSON (per-episode returns included) instead of text")
    p.set_defaults(func=cmd_eval)
