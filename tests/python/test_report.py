"""`mate report` from fixture run folders written by the test (the grid's layout)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mate.cli import main
from mate.config import METHODS, make_config
from mate.report import ReportError, find_runs, write_report

ROWS = [("lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop"), ("lbf-8x8-2p-2f", "lbf-15x15-2p-4f")]
# the final return of each method (+ 0.01 × seed): fine-tune and mix-mate tie within one std
LEVEL = {"scratch": 0.2, "fine-tune": 0.8, "ind-mate": 0.5, "cen-mate": 0.6, "mix-mate": 0.795}
STEPS = 1000


def _write_run(path: Path, task: str, method: str, seed: int, *, finished=True, source=None, level=0.0, **cfg_over):
    algorithm = "maa2c" if method in ("scratch", "fine-tune") else method
    cfg = make_config(task, algorithm, total_steps=STEPS, seed=seed, init_from=str(source) if source else None, **cfg_over)
    path.mkdir(parents=True)
    (path / "config.json").write_text(cfg.to_json() + "\n")
    lines = ["step,env,variant,length,return,return_agent_0,return_agent_1"]
    for k in range(1, 41):  # a linear ramp that ends at `level` in the last window
        step = 25 * k
        ret = level * step / STEPS
        lines.append(f"{step},0,0,50,{ret},{ret / 2},{ret / 2}")
    (path / "episodes.csv").write_text("\n".join(lines) + "\n")
    (path / "eval.csv").write_text(
        f"step,mode,episodes,mean_return,std_return,mean_length,returns\n{STEPS},greedy,2,{level},0,50,{level};{level}\n"
    )
    if finished:
        (path / "summary.json").write_text(json.dumps({"global_step": STEPS}) + "\n")


def make_grid(root: Path, seeds=(0, 1, 2), **kw) -> Path:
    for seed in seeds:
        for train_task, test_task in ROWS:
            for method in METHODS:
                src = None
                if method != "scratch":
                    src = root / "train" / train_task / method / f"seed{seed}"
                    if not src.exists():
                        _write_run(src, train_task, method, seed, level=0.5)
                level = LEVEL[method] + 0.01 * seed
                _write_run(
                    root / "test" / f"{train_task}--{test_task}" / method / f"seed{seed}",
                    test_task,
                    method,
                    seed,
                    source=src,
                    level=level,
                    **kw,
                )
    return root


def test_table_values_bold_and_files(tmp_path):
    root = make_grid(tmp_path / "grid")
    out = tmp_path / "rep"
    md = write_report([root], out, n_resamples=500).read_text()
    results = json.loads((out / "results.json").read_text())
    finals = {(g["phase"], g["test_task"], g["method"]): g["final_returns"] for g in results["groups"]}
    for method, level in LEVEL.items():
        assert np.allclose(finals[("test", "lbf-10x10-2p-2f-coop", method)], [level, level + 0.01, level + 0.02])
    row = next(line for line in md.splitlines() if line.startswith("| lbf-8x8-2p-2f (1k) | lbf-10x10-2p-2f-coop"))
    cells = [c.strip() for c in row.strip("|").split("|")][2:]
    assert cells[0] == "0.21 ± 0.01"  # scratch: IQM of 0.20, 0.21, 0.22
    assert (
        cells[1] == "**0.81 ± 0.01**" and cells[4].startswith("**0.80 ± 0.01**") or cells[4].startswith("**0.81 ± 0.01**")
    )  # best, and within one std of it
    assert not cells[2].startswith("**") and not cells[3].startswith("**")
    for name in ("finetune-paper", "train-paper"):
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / f"{name}.pdf").read_bytes()[:5] == b"%PDF-"
    curves = (out / "curves.csv").read_text().splitlines()
    assert curves[0].startswith("profile,phase,train_task,test_task,method,step,iqm,ci_low,ci_high")
    assert len(curves) == 1 + 100 * (2 * 5 + 4)  # 2 rows x 5 methods + 4 training groups, 100 windows each


def test_eval_source_and_comparison(tmp_path):
    root = make_grid(tmp_path / "grid", seeds=(0, 1))
    paper = tmp_path / "paper.csv"
    paper.write_text(
        "# test\ntrain_task,test_task,method,iqm,std\n"
        + "".join(f"lbf-8x8-2p-2f,lbf-10x10-2p-2f-coop,{m},{v},0.01\n" for m, v in LEVEL.items())
        + "".join(f"lbf-8x8-2p-2f,lbf-15x15-2p-4f,{m},{1 - v},0.01\n" for m, v in LEVEL.items())
    )
    md = write_report([root], tmp_path / "rep", source="eval-greedy", n_resamples=200, compare=paper).read_text()
    assert "0.21 / 0.20" in md and "Our best method is bold in the paper in 1 of 2 rows" in md
    # all methods within one std of each other: no winner, the row is not counted
    flat = make_grid(tmp_path / "flat", seeds=(0, 1, 2))
    for run in (flat / "test").rglob("episodes.csv"):
        run.write_text("step,env,variant,length,return\n1000,0,0,50,0.0\n")
    md = write_report([flat], tmp_path / "rep-flat", n_resamples=200, compare=paper).read_text()
    assert "| all tied |" in md and "in 0 of 0 rows" in md


def test_partial_runs_are_marked_and_strict_fails(tmp_path):
    root = make_grid(tmp_path / "grid")
    (root / "test/lbf-8x8-2p-2f--lbf-15x15-2p-4f/cen-mate/seed2/summary.json").unlink()
    md = write_report([root], tmp_path / "rep", n_resamples=200).read_text()
    assert "(2/3 seeds)" in md and "**Partial report**" in md and "Cen-MATE on lbf-15x15-2p-4f: 1 unfinished" in md
    with pytest.raises(ReportError, match="unfinished runs"):
        write_report([root], tmp_path / "rep2", strict=True)
    # a group none of whose runs has finished (one of them just started, its log still empty)
    for seed in range(3):
        run = root / f"test/lbf-8x8-2p-2f--lbf-10x10-2p-2f-coop/ind-mate/seed{seed}"
        (run / "summary.json").unlink()
    (root / "test/lbf-8x8-2p-2f--lbf-10x10-2p-2f-coop/ind-mate/seed2/episodes.csv").write_text("")
    md = write_report([root], tmp_path / "rep3", n_resamples=200).read_text()
    assert "unfinished (0/3 seeds)" in md and "Ind-MATE on lbf-10x10-2p-2f-coop: no finished run yet" in md
    (root / "test/lbf-8x8-2p-2f--lbf-10x10-2p-2f-coop/ind-mate/seed2/summary.json").write_text("{}")
    with pytest.raises(ReportError, match="lacks the columns"):  # a finished run must have its logs
        write_report([root], tmp_path / "rep4")


def test_inconsistent_runs_are_refused(tmp_path):
    root = make_grid(tmp_path / "grid", seeds=(0, 1))
    bad = root / "test/lbf-8x8-2p-2f--lbf-15x15-2p-4f/scratch/seed1"
    cfg = json.loads((bad / "config.json").read_text())
    cfg["maa2c"]["lr"] = 0.5
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ReportError, match="differ in maa2c"):
        write_report([root], tmp_path / "rep")


def test_folder_task_mismatch_duplicates_and_empty(tmp_path):
    root = make_grid(tmp_path / "grid", seeds=(0,))
    wrong = root / "test/lbf-8x8-2p-2f--lbf-15x15-2p-4f/scratch/seed0"
    cfg = json.loads((wrong / "config.json").read_text())
    cfg["task"] = "lbf-10x10-2p-2f-coop"
    (wrong / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ReportError, match="folder says task 'lbf-15x15-2p-4f'"):
        find_runs([root])
    other = tmp_path / "loose"
    _write_run(other / "a", "lbf-8x8-2p-2f", "scratch", 0)
    _write_run(other / "b", "lbf-8x8-2p-2f", "scratch", 0)
    with pytest.raises(ReportError, match="two runs of scratch on lbf-8x8-2p-2f with seed 0"):
        write_report([other], tmp_path / "rep")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReportError, match="no run folders"):
        write_report([tmp_path / "empty"], tmp_path / "rep")
    with pytest.raises(ReportError, match="does not exist"):
        write_report([tmp_path / "nope"], tmp_path / "rep")
    (other / "b" / "episodes.csv").write_text("step,env\n1,0\n")
    with pytest.raises(ReportError, match="lacks the columns return"):
        find_runs([other / "b"])


def test_cli_report_exit_codes(tmp_path, capsys):
    root = make_grid(tmp_path / "grid", seeds=(0,))
    assert main(["report", str(root), "--out", str(tmp_path / "rep"), "--bootstrap-samples", "100"]) == 0
    assert "lbf-10x10-2p-2f-coop" in capsys.readouterr().out
    assert main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "rep")]) == 2
    assert "does not exist" in capsys.readouterr().err
