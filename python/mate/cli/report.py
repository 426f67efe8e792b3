"""`mate report`: Table 1 and learning curves (IQM, bootstrap CIs) from run folders.

Building the parser imports neither scipy nor matplotlib (`mate.report` imports them when it
computes and plots); the command needs the `analysis` extra.
"""

from __future__ import annotations

import argparse

from mate.cli import types as ct

SOURCES = ("train", "eval-greedy", "eval-stochastic")
"""`mate.report.tables.SOURCES` (tests/python/test_report.py checks that the two agree)."""


def cmd_report(args: argparse.Namespace) -> int:
    from mate.report.tables import write_report

    path = write_report(
        args.runs,
        args.out,
        source=args.source,
        bins=args.bins,
        n_resamples=args.bootstrap_samples,
        strict=args.strict,
        title=args.title,
        compare=args.compare,
        ddof=args.ddof,
    )
    print(path.read_text())
    print(f"wrote {path} and its figures, results.json and curves.csv in {path.parent}")
    return 0


def cmd_curves(args: argparse.Namespace) -> int:
    from mate.report.curves import find_runs, write_curves

    runs = find_runs(args.runs)
    if not runs:  # an empty curves.csv, exit 0, for a mistyped folder or a file
        from mate.errors import ReportError

        raise ReportError(
            f"no run folders (a config.json beside an episodes.csv) in {', '.join(map(str, args.runs))}; "
            "pass run folders or the folders holding them (a `mate grid` --out folder)"
        )
    n = write_curves(runs, args.out, points=args.points, merge=args.merge)
    print(f"wrote {args.out}: {n} rows from {len(runs)} runs")
    if args.diagnostics is not None:
        from mate.report.curves import write_diagnostics

        n = write_diagnostics(runs, args.diagnostics, merge=args.merge)
        print(f"wrote {args.diagnostics}: {n} rows of embedding diagnostics")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    c = subparsers.add_parser(
        "curves",
        help="per-run learning curves (one row per hundredth of each run) into one CSV, e.g. docs/results/curves/<domain>.csv",
        description="Columns phase,train_task,test_task,method,profile,seed,step,return (see mate.report.curves). Needs only the base install.",
    )
    c.add_argument(
        "runs", nargs="+", metavar="RUN_DIR", help="run folders, or folders to search for runs (e.g. a `mate grid` --out folder)"
    )
    c.add_argument("--out", required=True, help="the CSV file to write (atomically)")
    c.add_argument("--points", type=ct.count(1, 100_000), default=100, help="rows per run (default 100: one per hundredth)")
    c.add_argument(
        "--diagnostics",
        metavar="CSV",
        help="also write the MATE runs' embedding diagnostics (every logged KL per dim, active units, probe) to this file",
    )
    c.add_argument(
        "--merge",
        action="store_true",
        help="keep what the files already record: runs not read now stay, and a run in both keeps the record "
        "that reaches the later step (for committed curves whose run folders are gone)",
    )
    c.set_defaults(func=cmd_curves)
    r = subparsers.add_parser(
        "report",
        help="Table 1 (IQM ± std across seeds, best in bold) and learning curves with bootstrap CIs from run folders",
        description="Report runs: pass run folders or roots holding them (e.g. a `mate grid` --out folder), or the curve "
        "files `mate curves` writes (training-episode returns only).",
    )
    r.add_argument(
        "runs",
        nargs="+",
        metavar="RUN_DIR",
        help="run folders, folders to search for runs, or curve files of `mate curves` (e.g. docs/results/curves/lbf.csv)",
    )
    r.add_argument("--out", type=ct.folder_path, default="out/report", help="output folder (default out/report)")
    r.add_argument(
        "--source",
        choices=SOURCES,
        default="train",
        help="returns to report: training episodes as the paper (default), or the greedy / stochastic evaluations",
    )
    r.add_argument(
        "--bins", type=ct.count(1, 100_000), default=100, help="windows per learning curve; the final return is the last (default 100)"
    )
    r.add_argument(
        "--bootstrap-samples",
        type=ct.count(1, 10_000_000),
        default=20_000,
        help="bootstrap resamples per CI (default 20000; the paper 100000)",
    )
    r.add_argument("--strict", action="store_true", help="fail on unfinished runs instead of a report marked partial")
    r.add_argument(
        "--compare",
        metavar="CSV",
        default=None,
        help="a published table to set beside ours: a CSV path, or `paper` for the paper's Table 1 "
        "(docs/results/paper-table1.csv of the repository, from any working directory)",
    )
    r.add_argument(
        "--ddof",
        type=ct.count(0, 10),
        default=0,
        help="delta degrees of freedom of the std across seeds (default 0, the population std, as the paper's Table 1; 1: the sample std)",
    )
    r.add_argument("--title", default="MATE report", help="title of report.md")
    r.set_defaults(func=cmd_report)
