"""Embedding-analysis subcommands of the `mate` CLI: `tsne`, `mixing`, `analyse`.

`mate.cli.build_parser` calls `register(subparsers)`; each subcommand sets `func(args) -> int`.
The work is done by `mate.analysis`. Errors are `AnalysisError` (a `MateError`), which the CLI
prints as `mate: error: ...` with exit code 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from mate.cli import types as ct

if TYPE_CHECKING:
    from mate.analysis.embeddings import MixingResult, TsneResult


def _print_tsne(res: TsneResult) -> None:
    print(
        f"wrote {res.png} and {res.pdf}: t-SNE of {len(res.coords)} points (perplexity {res.perplexity:g}), variants {', '.join(res.label_names)}"
    )


def _print_mixing(res: MixingResult) -> None:
    print(
        f"wrote {res.png} and {res.pdf}: mixing weights of {res.weights.shape[1]} agents over {len(res.steps)} steps of episode "
        f"{res.episode}, frames at steps {res.frame_steps} ({res.frames_source})"
    )
    for note in res.notes:
        print(f"  {note}")


def cmd_tsne(args: argparse.Namespace) -> int:
    from mate.analysis.embeddings import tsne_figure

    res = tsne_figure(
        args.embed_files,
        args.task,
        args.out,
        mu_only=args.mu_only,
        per=args.per,
        max_points=args.max_points,
        perplexity=args.perplexity,
        seed=args.seed,
        name=args.name,
    )
    _print_tsne(res)
    return 0


def cmd_mixing(args: argparse.Namespace) -> int:
    from mate.analysis.embeddings import mixing_figure

    res = mixing_figure(
        args.embed_file,
        args.task,
        args.out,
        episode=args.episode,
        frames=args.frames,
        seed=args.seed,
        n_frames=args.n_frames,
        verify=not args.no_verify,
        name=args.name,
    )
    _print_mixing(res)
    return 0


def cmd_analyse(args: argparse.Namespace) -> int:
    from mate.analysis.embeddings import analyse_bundle

    res = analyse_bundle(
        args.bundle,
        args.task,
        args.out,
        episodes=args.episodes,
        seed=args.seed,
        mate_rt=args.mate_rt,
        greedy=not args.sampled,
        episode=args.episode,
        n_frames=args.n_frames,
        mu_only=args.mu_only,
        per=args.per,
        max_points=args.max_points,
    )
    print(f"wrote {res.embeddings}: {args.episodes} episodes embedded by mate-rt")
    _print_tsne(res.tsne)
    if res.mixing is not None:
        _print_mixing(res.mixing)
        for note in res.notes:
            if note not in res.mixing.notes:
                print(f"  {note}")
    else:
        for note in res.notes:
            print(f"  {note}")
    return 0


def _add_tsne_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mu-only", action="store_true", help="project the posterior means only (default: [mu, logvar])")
    p.add_argument(
        "--per",
        choices=("row", "step"),
        default="row",
        help="one point per (episode, step, agent) ('row', default) or per (episode, step) with the agents averaged ('step')",
    )
    p.add_argument(
        "--max-points", type=ct.count(1, 10_000_000), default=5000, help="keep at most this many points, a seeded subsample (default 5000)"
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `tsne`, `mixing` and `analyse` to the `mate` command's subparsers."""
    t = subparsers.add_parser("tsne", help="t-SNE figure of task embeddings written by `mate-rt embed` (colour = variant, opacity = step)")
    t.add_argument(
        "embed_files", type=Path, nargs="+", metavar="EMBED_FILE", help="CSV, JSONL or Parquet from `mate-rt embed` (several: one figure)"
    )
    t.add_argument("--task", action="append", required=True, help="task id of the file(s): once for all, or once per file in order")
    t.add_argument(
        "--out", type=ct.folder, default=Path("out/analysis"), metavar="DIR", help="folder for NAME.png and NAME.pdf (default out/analysis)"
    )
    _add_tsne_options(t)
    t.add_argument(
        "--perplexity",
        type=ct.float_range(0.0, 1e5, low_open=True),
        default=30.0,
        help="t-SNE perplexity, clipped to (points - 1) / 3 (default 30)",
    )
    t.add_argument("--seed", type=ct.seed, default=0, help="t-SNE random_state and subsampling seed (default 0)")
    t.add_argument("--name", default="tsne", help="figure file name without extension (default tsne)")
    t.set_defaults(func=cmd_tsne)

    m = subparsers.add_parser("mixing", help="Mix-MATE mixing weights over one episode, above frames of that episode")
    m.add_argument("embed_file", type=Path, metavar="EMBED_FILE", help="CSV, JSONL or Parquet from `mate-rt embed` of a Mix-MATE team")
    m.add_argument("--task", required=True, help="task id the file was embedded on")
    m.add_argument(
        "--frames",
        type=Path,
        default=None,
        metavar="GIF",
        help="GIF of that episode (`mate-rt render --bundle B --greedy --seed X`, X as printed by a mismatch); "
        "checked against a Python replay. Default: replay the recorded actions in Python",
    )
    m.add_argument("--episode", type=ct.count(0, ct.MAX_ENVS), default=0, help="episode (env index of `mate-rt embed`) to plot (default 0)")
    m.add_argument("--seed", type=ct.seed, default=0, help="the --seed given to `mate-rt embed` (for the replay; default 0)")
    m.add_argument("--n-frames", type=ct.count(1, 1000), default=5, help="frames in the strip, at evenly spaced steps (default 5)")
    m.add_argument("--no-verify", action="store_true", help="check a --frames GIF by its frame count only, not against the replay")
    m.add_argument(
        "--out", type=ct.folder, default=Path("out/analysis"), metavar="DIR", help="folder for NAME.png and NAME.pdf (default out/analysis)"
    )
    m.add_argument("--name", default="mixing", help="figure file name without extension (default mixing)")
    m.set_defaults(func=cmd_mixing)

    a = subparsers.add_parser("analyse", help="run `mate-rt embed` (+ render) on a team bundle and write the t-SNE and mixing figures")
    a.add_argument("bundle", type=Path, metavar="BUNDLE", help="team bundle folder (`mate export`)")
    a.add_argument("--task", type=ct.task_id, default=None, help="task id (default: the bundle's task)")
    a.add_argument("--out", type=ct.folder, default=Path("out/analysis"), metavar="DIR", help="output folder (default out/analysis)")
    a.add_argument("--episodes", type=ct.count(1, ct.MAX_ENVS), default=16, help="episodes to embed, one env each (default 16)")
    a.add_argument("--seed", type=ct.seed, default=0, help="seed of `mate-rt embed` and of the t-SNE (default 0)")
    a.add_argument(
        "--sampled", action="store_true", help="sample actions instead of greedy (the GIF then cannot match; frames are replayed)"
    )
    a.add_argument("--episode", type=ct.count(0, ct.MAX_ENVS), default=0, help="episode shown in the mixing figure (default 0)")
    a.add_argument("--n-frames", type=ct.count(1, 1000), default=5, help="frames in the mixing figure's strip (default 5)")
    _add_tsne_options(a)
    a.add_argument(
        "--mate-rt", type=Path, default=None, metavar="PATH", help="mate-rt binary (default: $MATE_RT, target/release, target/debug)"
    )
    a.set_defaults(func=cmd_analyse)
