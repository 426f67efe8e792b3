"""`mate curves`: one row per hundredth of a run, windows and phases as documented."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402

from mate.config import TrainingError  # noqa: E402
from mate.curves import COLUMNS, find_runs, run_curve, write_curves  # noqa: E402


def _run(folder: Path, total: int, episodes: list[tuple[int, float]], **cfg) -> Path:
    folder.mkdir(parents=True)
    base = {"task": "lbf-8x8-2p-2f", "algorithm": "ind-mate", "total_steps": total, "seed": 2, "profile": "paper", "init_from": None}
    (folder / "config.json").write_text(json.dumps({**base, **cfg}))
    with open(folder / "episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "env", "variant", "length", "return"])
        for step, ret in episodes:
            w.writerow([step, 0, 0, 10, ret])
    return folder


def test_windows_are_hundredths_ending_at_step(tmp_path):
    # total 1000: windows (0, 10], (10, 20], ...; an episode at exactly 10 belongs to the first
    run = _run(tmp_path / "r", 1000, [(5, 1.0), (10, 3.0), (11, 5.0), (995, 7.0)])
    rows = run_curve(run)
    assert len(rows) == 100 and rows[0]["step"] == 10 and rows[-1]["step"] == 1000
    assert rows[0]["return"] == 2.0 and rows[1]["return"] == 5.0
    assert rows[2]["return"] is None and rows[-1]["return"] == 7.0
    assert rows[0]["phase"] == "training" and rows[0]["test_task"] == "" and rows[0]["method"] == "ind-mate"


def test_unfinished_runs_stop_at_their_last_episode_and_grid_methods_are_named(tmp_path):
    grid = tmp_path / "grid"
    src = _run(grid / "train" / "lbf-8x8-2p-2f" / "fine-tune" / "seed0", 1000, [(100, 1.0)], algorithm="maa2c", seed=0)
    ft = _run(
        grid / "test" / "lbf-8x8-2p-2f--lbf-15x15-2p-4f" / "fine-tune" / "seed0",
        500,
        [(50, 2.0), (250, 4.0)],
        task="lbf-15x15-2p-4f",
        algorithm="maa2c",
        seed=0,
        init_from=str(src),
    )
    assert find_runs([grid]) == sorted([src, ft])
    rows = run_curve(ft)
    assert len(rows) == 50 and rows[-1]["step"] == 250
    assert (rows[0]["phase"], rows[0]["train_task"], rows[0]["test_task"], rows[0]["method"]) == (
        "finetuning",
        "lbf-8x8-2p-2f",
        "lbf-15x15-2p-4f",
        "fine-tune",
    )
    out = tmp_path / "curves" / "lbf.csv"
    n = write_curves(find_runs([grid]), out)
    lines = out.read_text().splitlines()
    assert lines[0] == ",".join(COLUMNS) and len(lines) == n + 1 == 10 + 50 + 1


def test_bad_folders_are_clear_errors(tmp_path):
    with pytest.raises(TrainingError, match="no such folder"):
        find_runs([tmp_path / "missing"])
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text("{")
    (bad / "episodes.csv").write_text("step,return\n")
    with pytest.raises(TrainingError, match="not a run config"):
        run_curve(bad)


def test_cli_curves(tmp_path, capsys):
    from mate.cli import main

    _run(tmp_path / "runs" / "a", 200, [(2, 1.0), (200, 2.0)])
    out = tmp_path / "curves.csv"
    assert main(["curves", str(tmp_path / "runs"), "--out", str(out)]) == 0
    assert "100 rows from 1 runs" in capsys.readouterr().out
    assert out.read_text().splitlines()[1] == "training,lbf-8x8-2p-2f,,ind-mate,paper,2,2,1"
    assert main(["curves", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "runs" / "a" / "diagnostics.csv").write_text("step,key,value\n100,mate/active_units,2\n200,mate/kl_dim_0,0.25\n")
    diag = tmp_path / "diag.csv"
    assert main(["curves", str(tmp_path / "runs"), "--out", str(out), "--diagnostics", str(diag)]) == 0
    assert "2 rows of embedding diagnostics" in capsys.readouterr().out
    assert diag.read_text().splitlines() == [
        "phase,train_task,test_task,method,profile,seed,step,key,value",
        "training,lbf-8x8-2p-2f,,ind-mate,paper,2,100,mate/active_units,2",
        "training,lbf-8x8-2p-2f,,ind-mate,paper,2,200,mate/kl_dim_0,0.25",
    ]
    (tmp_path / "runs" / "a" / "diagnostics.csv").write_text("step,key,value\n100,mate/active_units,lots\n")
    assert main(["curves", str(tmp_path / "runs"), "--out", str(out), "--diagnostics", str(diag)]) == 2
    assert "bad row" in capsys.readouterr().err
