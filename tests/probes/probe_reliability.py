#!/usr/bin/env python3
"""Hostile-but-realistic reliability probes of the current checkout (not part of pytest).

    .venv/bin/python tests/probes/probe_reliability.py                     # every category
    .venv/bin/python tests/probes/probe_reliability.py --category cli --json out.json
    .venv/bin/python tests/probes/probe_reliability.py --category checkpoint --limit 10 --keep

Prints one Markdown table (category | cases | clean errors | accepted | panics/tracebacks/hangs
| silently wrong or lost) and the cases of the last two columns; exits 1 when there is any.
See tests/probes/README.md for what each category does and the classification rules.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import random
import sys
import time
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from probelib import CATEGORIES  # noqa: E402
from probelib.core import COLUMN_TITLES, MATE_RT, OUTCOMES, Case, Result, Work, log  # noqa: E402


def _run_case(case: Case) -> tuple[Case, Result, float]:
    start = time.monotonic()
    try:
        res = case.run(case)
    except Exception as err:  # a bug in the harness or a fixture that failed: reported, not hidden
        res = Result("harness", f"probe error: {type(err).__name__}: {err} | {traceback.format_exc(limit=3)[-400:]}")
    return case, res, time.monotonic() - start


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--category", action="append", choices=list(CATEGORIES), help="run only this category (repeatable)")
    ap.add_argument("--json", type=Path, help="write every case (id, command, expected, outcome, detail) to this file")
    ap.add_argument("--jobs", type=int, default=2, help="cases run at once (default 2, at most 2)")
    ap.add_argument("--limit", type=int, default=0, help="at most this many cases per category (a seeded sample; 0: all)")
    ap.add_argument("--only", default="", help="run only the cases whose id contains this text")
    ap.add_argument(
        "--rerun", type=Path, help="run only the cases that a previous --json file of these categories has in the last two columns"
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the case list (default 0)")
    ap.add_argument("--work", type=Path, help="scratch folder (default a new temp folder)")
    ap.add_argument("--keep", action="store_true", help="keep every case folder")
    ap.add_argument(
        "--reuse-fixtures", action="store_true", help="with --work: reuse the fixtures (trained runs, bundles) built there before"
    )
    ap.add_argument("--list", action="store_true", help="list the cases, run nothing")
    args = ap.parse_args(argv)
    jobs = max(1, min(2, args.jobs))

    if not Path(MATE_RT).exists():
        log(f"warning: {MATE_RT} is missing (cargo build --release -p mate-cli); mate-rt cases will fail")
    work = Work(args.work, args.keep, args.reuse_fixtures and args.work is not None)
    cats = args.category or list(CATEGORIES)
    cases: list[Case] = []
    for name in cats:
        rng = random.Random(f"{args.seed}:{name}")
        made = CATEGORIES[name](work, rng)
        if args.only:
            made = [c for c in made if args.only in c.id]
        if args.rerun:
            again = {r["id"] for r in json.loads(args.rerun.read_text())["cases"] if r["outcome"] in ("crash", "wrong", "harness")}
            made = [c for c in made if c.id in again]
        if args.limit and len(made) > args.limit:
            made = sorted(rng.sample(made, args.limit), key=made.index)
        ids = [c.id for c in made]
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise SystemExit(f"duplicate case ids in {name}: {sorted(dup)[:5]}")
        cases += made
    if args.list:
        try:
            for c in cases:
                print("\t".join(_one_line(x) for x in (c.category, c.id, c.expected, c.command)))
            sys.stdout.flush()
        except BrokenPipeError:  # `--list | head`: the reader has all it wanted
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        print(f"{len(cases)} cases", file=sys.stderr)
        return 0

    log(f"{len(cases)} cases in {', '.join(cats)}; work folder {work.root}; {jobs} at a time")
    start = time.monotonic()
    results: list[tuple[Case, Result, float]] = []
    serial = [c for c in cases if c.serial]
    parallel = sorted((c for c in cases if not c.serial), key=lambda c: -c.weight)
    done = 0
    with cf.ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(_run_case, c) for c in parallel]
        for fut in cf.as_completed(futures):
            results.append(fut.result())
            done += 1
            case, res, took = results[-1]
            if res.outcome not in ("clean", "accepted") or done % 25 == 0:
                log(f"[{done}/{len(cases)} {time.monotonic() - start:5.0f}s] {res.outcome:8} {case.id} ({took:.1f}s) {res.detail[:160]}")
    for c in serial:
        results.append(_run_case(c))
        done += 1
        case, res, took = results[-1]
        log(f"[{done}/{len(cases)} {time.monotonic() - start:5.0f}s] {res.outcome:8} {case.id} ({took:.1f}s) {res.detail[:160]}")
    elapsed = time.monotonic() - start

    order = {c.id: i for i, c in enumerate(cases)}
    results.sort(key=lambda r: (cats.index(r[0].category), order[r[0].id]))
    table = ["| category | cases | " + " | ".join(COLUMN_TITLES[o] for o in OUTCOMES) + " |", "|---|---:|---:|---:|---:|---:|"]
    totals = dict.fromkeys((*OUTCOMES, "harness"), 0)
    for name in cats:
        mine = [r for r in results if r[0].category == name]
        counts = {o: sum(1 for r in mine if r[1].outcome == o) for o in (*OUTCOMES, "harness")}
        for k, v in counts.items():
            totals[k] += v
        extra = f" (+{counts['harness']} probe errors)" if counts["harness"] else ""
        table.append(f"| {name} | {len(mine)}{extra} | " + " | ".join(str(counts[o]) for o in OUTCOMES) + " |")
    table.append(f"| **total** | {len(results)} | " + " | ".join(str(totals[o]) for o in OUTCOMES) + " |")
    print("\n".join(table))
    bad = [r for r in results if r[1].outcome in ("crash", "wrong", "harness")]
    if bad:
        print("\n### cases in the last two columns (and probe errors)\n")
        for case, res, _ in bad:
            print(
                f"- **{res.outcome}** `{case.id}`\n  - command: `{case.command[:600]}`\n  - expected: {case.expected}\n  - {res.detail[:900]}"
            )
    print(f"\n{len(results)} cases in {elapsed:.0f} s (checkout {_git_head()}; work folder {work.root})")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        rows = [
            {
                "id": c.id,
                "category": c.category,
                "command": c.command,
                "expected": c.expected,
                "outcome": r.outcome,
                "detail": r.detail,
                "seconds": round(t, 2),
            }
            for c, r, t in results
        ]
        args.json.write_text(json.dumps({"head": _git_head(), "seconds": round(elapsed), "cases": rows}, indent=1) + "\n")
    if not args.keep and args.work is None:
        import shutil

        shutil.rmtree(work.root, ignore_errors=True)
    return 1 if bad else 0


def _one_line(text: str) -> str:
    """A field of the --list output: one line, no tab, printable in any encoding."""
    text = text.replace("\n", "\\n").replace("\t", "\\t").replace("\r", "\\r")
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _git_head() -> str:
    try:
        import subprocess

        return subprocess.run(
            ["git", "log", "-1", "--format=%h %s"], capture_output=True, text=True, cwd=os.path.dirname(__file__)
        ).stdout.strip()[:80]
    except OSError:
        return "?"


if __name__ == "__main__":
    sys.exit(main())
