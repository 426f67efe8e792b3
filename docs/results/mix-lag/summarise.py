"""Summarise the Mix-MATE lag runs of run.sh.

1. Writes each setting's curves (`mate curves` format, merged into the committed file, so runs
   finished on another machine keep their rows) from the run folders under OUT, where present.
2. From the committed curve files alone (these and docs/results/curves/rware.csv, the 5M-step
   baselines on record), writes summary.md: the mean training-episode return (sum over agents)
   per 600k-step window, per seed and as the mean ± population std over the seeds.

    .venv/bin/python docs/results/mix-lag/summarise.py [OUT]   (default out/mix-lag)
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from mate.report.curves import find_runs, write_curves

HERE = Path(__file__).resolve().parent
RECORD = HERE.parent / "curves" / "rware.csv"
TASK = "rware-tiny-2ag"
STEPS = 3_000_000
WIDTH = 600_000
SETTINGS = {  # name -> what differs from Mix-MATE under the paper profile
    "reference": "`--profile reference` (every switch as released)",
    "mixture_kl": "`--mixture-kl per_agent`",
    "mixer_architecture": "`--mixer-architecture mlp`",
    "mixer_training": "`--mixer-training none`",
    "recon_reduction": "`--recon-reduction mean`",
}
BASELINES = {  # (method, profile) in the record -> label
    ("mix-mate", "paper"): "Mix-MATE, paper profile (the default; 5M run on record)",
    ("fine-tune", "paper"): "MAA2C, paper profile (5M run on record)",
    ("fine-tune", "reference"): "MAA2C, reference profile (5M run on record)",
}


def windows(points: list[tuple[int, float]]) -> list[float]:
    """Mean of a curve's points in each WIDTH window up to STEPS (rware episodes all last 500
    steps, so each curve point is a mean over equally many episodes)."""
    out = []
    for k in range(STEPS // WIDTH):
        vals = [r for s, r in points if k * WIDTH < s <= (k + 1) * WIDTH]
        out.append(float(np.mean(vals)) if vals else float("nan"))
    return out


def read(path: Path, keep) -> dict[tuple, list[tuple[int, float]]]:
    curves: dict[tuple, list[tuple[int, float]]] = defaultdict(list)
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if keep(row) and row["return"] not in ("", None):
                curves[(row["method"], row["profile"], int(row["seed"]))].append((int(row["step"]), float(row["return"])))
    return curves


def block(label: str, per_seed: dict[int, list[float]], lines: list[str]) -> None:
    for seed in sorted(per_seed):
        lines.append(f"| {label} | {seed} | " + " | ".join(f"{v:.2f}" for v in per_seed[seed]) + " |")
    if per_seed:
        m = np.array(list(per_seed.values()))
        cells = [f"**{mu:.2f}** ± {sd:.2f}" for mu, sd in zip(m.mean(axis=0), m.std(axis=0), strict=True)]
        lines.append(f"| {label} | mean ± std ({len(per_seed)}) | " + " | ".join(cells) + " |")


def main(out: Path) -> None:
    for name in SETTINGS:
        if (out / name).is_dir() and (runs := find_runs([out / name])):
            write_curves(runs, HERE / f"curves-{name}.csv", merge=True)
    head = "| setting | seed | " + " | ".join(f"{k * WIDTH / 1e6:.1f}–{(k + 1) * WIDTH / 1e6:.1f}M" for k in range(STEPS // WIDTH)) + " |"
    lines = [head, "|---|---|" + "---:|" * (STEPS // WIDTH)]
    record = read(RECORD, lambda r: r["phase"] == "training" and r["train_task"] == TASK)
    for (method, profile), label in BASELINES.items():
        block(label, {s: windows(c) for (m, p, s), c in sorted(record.items()) if (m, p) == (method, profile)}, lines)
    for name, label in SETTINGS.items():
        path = HERE / f"curves-{name}.csv"
        if path.is_file():
            block(f"Mix-MATE, {label}", {s: windows(c) for (_, _, s), c in sorted(read(path, lambda r: True).items())}, lines)
    table = "\n".join(lines)
    (HERE / "summary.md").write_text(
        "Mean training-episode return (sum over both agents) of rware-tiny-2ag per 600k-step window; "
        "written by summarise.py from the committed curve files.\n\n" + table + "\n"
    )
    print(table)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out/mix-lag"))
