"""Summarise the Adam-epsilon runs of run.sh: their curves (`mate curves` format) and a markdown
table of the mean training-episode return per 50k window (from each run's episodes.csv).

    .venv/bin/python docs/results/adam-eps/summarise.py [OUT]   (default out/adam-eps)
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from mate.report.curves import find_runs, write_curves

HERE = Path(__file__).resolve().parent
WINDOWS = [(100_000, 150_000), (200_000, 250_000), (300_000, 350_000), (350_000, 400_000)]


def window_means(run: Path) -> list[float]:
    with open(run / "episodes.csv", newline="") as f:
        rows = [(int(r["step"]), float(r["return"])) for r in csv.DictReader(f)]
    s, r = np.array([x[0] for x in rows]), np.array([x[1] for x in rows])
    return [float(r[(s > a) & (s <= b)].mean()) for a, b in WINDOWS]


def main(out: Path) -> None:
    head = "| Adam ε | seed | " + " | ".join(f"{a // 1000}–{b // 1000}k" for a, b in WINDOWS) + " |"
    lines = [head, "|---|---|" + "---:|" * len(WINDOWS)]
    for eps in ("1e-8", "1e-3"):
        runs = find_runs([out / f"eps{eps}"])
        write_curves(runs, HERE / f"curves-eps{eps}.csv")
        means = []
        for run in runs:
            m = window_means(run)
            means.append(m)
            lines.append(f"| {eps} | {run.name.removeprefix('seed')} | " + " | ".join(f"{v:.2f}" for v in m) + " |")
        avg = np.mean(means, axis=0)
        lines.append(f"| {eps} | mean | " + " | ".join(f"**{v:.2f}**" for v in avg) + " |")
    table = "\n".join(lines)
    (HERE / "summary.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out/adam-eps"))
