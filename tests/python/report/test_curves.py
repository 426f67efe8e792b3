"""`mate curves`: one row per hundredth of a run, windows and phases as documented."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402

from mate.errors import TrainingError  # noqa: E402
from mate.report.curves import COLUMNS, find_runs, run_curve, write_curves  # noqa: E402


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
    from mate.cli.app import main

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


def test_merge_keeps_recorded_runs_whose_folders_are_gone_and_replaces_a_rerun_only_once_it_is_as_far(tmp_path):
    from mate.report.curves import write_diagnostics

    out, diag = tmp_path / "curves.csv", tmp_path / "diag.csv"
    a = _run(tmp_path / "old" / "a", 1000, [(10, 1.0), (1000, 3.0)], seed=0)
    b = _run(tmp_path / "old" / "b", 1000, [(10, 2.0), (500, 4.0)], seed=1)
    (a / "diagnostics.csv").write_text("step,key,value\n500,mate/active_units,2\n1000,mate/active_units,3\n")
    write_curves([a, b], out)
    write_diagnostics([a, b], diag)
    recorded, recorded_diag = out.read_text(), diag.read_text()
    # a new machine: seed 0 is rerun and has reached step 20 only; seed 1's folder is gone
    rerun = _run(tmp_path / "new" / "a", 1000, [(10, 1.5), (20, 2.5)], seed=0)
    (rerun / "diagnostics.csv").write_text("step,key,value\n20,mate/active_units,1\n")
    assert write_curves([rerun], out, merge=True) == 100 + 50
    assert write_diagnostics([rerun], diag, merge=True) == 2
    assert out.read_text() == recorded and diag.read_text() == recorded_diag  # byte for byte
    # without --merge the record is what the folders hold now
    assert write_curves([rerun], tmp_path / "plain.csv") == 2
    # the rerun gets as far as the record: it replaces seed 0's rows, seed 1's stay
    with open(rerun / "episodes.csv", "a", newline="") as f:
        csv.writer(f).writerow([1000, 0, 0, 10, 9.0])
    (rerun / "diagnostics.csv").write_text("step,key,value\n1000,mate/active_units,4\n")
    assert write_curves([rerun], out, merge=True) == 100 + 50
    assert write_diagnostics([rerun], diag, merge=True) == 1
    rows = list(csv.DictReader(open(out)))
    seed0 = [r for r in rows if r["seed"] == "0"]
    assert seed0[0]["return"] == "1.5" and seed0[-1]["return"] == "9" and len(seed0) == 100
    assert [r["return"] for r in rows if r["seed"] == "1"][-1] == "4"
    assert diag.read_text().splitlines()[1:] == ["training,lbf-8x8-2p-2f,,ind-mate,paper,0,1000,mate/active_units,4"]


def test_merge_into_a_file_of_other_columns_or_bad_rows_is_a_clear_error_and_leaves_it(tmp_path):
    run = _run(tmp_path / "r", 100, [(1, 1.0)])
    out = tmp_path / "curves.csv"
    out.write_text("step,return\n1,2\n")
    with pytest.raises(TrainingError, match="cannot merge into it"):
        write_curves([run], out, merge=True)
    assert out.read_text() == "step,return\n1,2\n"
    out.write_text(",".join(COLUMNS) + "\ntraining,lbf-8x8-2p-2f,,ind-mate,paper,zero,1,2\n")
    with pytest.raises(TrainingError, match="line 2: bad row"):
        write_curves([run], out, merge=True)
    assert "zero" in out.read_text()
