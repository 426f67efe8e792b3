"""The committed results (docs/results/curves/*.csv) stay readable by `mate report` and agree with
the runs' committed configs (docs/results/runs/), so the README's numbers can always be rebuilt."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mate.report.tables import find_runs, group_runs

RESULTS = Path(__file__).resolve().parents[3] / "docs" / "results"
CURVE_FILES = sorted(p for p in (RESULTS / "curves").glob("*.csv") if not p.name.endswith("-diagnostics.csv"))


@pytest.mark.parametrize("path", CURVE_FILES, ids=[p.stem for p in CURVE_FILES])
def test_committed_curve_files_are_reportable_and_match_their_runs(path):
    diagnostics = path.with_name(f"{path.stem}-diagnostics.csv")
    runs = find_runs([path, diagnostics] if diagnostics.exists() else [path])
    assert runs and group_runs(runs)
    for run in runs:
        # the run's own committed config says the same task, seed and budget
        kind = "train" if run.phase == "train" else "test"
        # a scratch run has no training task: the grid files it under the row of its testing task
        pair = run.train_task if kind == "train" else f"{run.train_task or '*'}--{run.test_task}"
        grid = "curves" if run.profile == "paper" else "curves-reference"
        where = RESULTS / "runs" / grid / kind
        found = sorted(where.glob(f"{pair}/{run.method}/{run.path.name}/config.json"))
        assert len(found) == 1, (
            f"{where}/{pair}/{run.method}/{run.path.name}/config.json: {len(found)} found, 1 expected; run `docs/results/paper-budget.sh export`"
        )
        cfg_path = found[0]
        cfg = json.loads(cfg_path.read_text())
        assert (cfg["task"], cfg["seed"], cfg["total_steps"], cfg["profile"]) == (
            run.config["task"],
            run.seed,
            run.total_steps,
            run.profile,
        )
        assert run.finished == (cfg_path.parent / "summary.json").is_file()
        # a MATE run that trains its modules logs their KL diagnostics at every log step; a frozen
        # testing phase logs only the variant probe, and only on tasks with several variants
        if run.method.endswith("-mate") and run.finished and not cfg["mate"]["frozen"]:
            assert run.diagnostics, f"{run.path}: no embedding diagnostics committed"
