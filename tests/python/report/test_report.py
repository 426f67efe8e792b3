"""`mate report` from fixture run folders written by the test (the grid's layout)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mate.cli.app import main
from mate.config.registry import METHODS
from mate.config.train import make_config
from mate.errors import MateError, ReportError
from mate.report.marks import best_set, bold_set, printed
from mate.report.tables import (
    PaperCell,
    comparison_table,
    find_runs,
    group_runs,
    read_paper_table,
    table_cells,
    write_report,
)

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


def test_rebuilt_figures_are_byte_identical_whenever_they_are_made(tmp_path, monkeypatch):
    # the committed reports are rebuilt from the committed curves: an unchanged input must not
    # change the figures (a PDF would otherwise carry its creation time)
    root = make_grid(tmp_path / "grid", seeds=(0,))
    made = []
    for k, epoch in enumerate(("1000000000", "1800000000")):
        monkeypatch.setenv("SOURCE_DATE_EPOCH", epoch)
        write_report([root], tmp_path / f"rep{k}", n_resamples=50)
        made.append({p.name: p.read_bytes() for p in (tmp_path / f"rep{k}").glob("*-paper.*")})
    assert len(made[0]) == 4 and made[0] == made[1]


def test_eval_source_and_comparison(tmp_path):
    root = make_grid(tmp_path / "grid", seeds=(0, 1))
    paper = tmp_path / "paper.csv"
    paper.write_text(
        "# test\ntrain_task,test_task,method,iqm,std,bold\n"
        + "".join(f"lbf-8x8-2p-2f,lbf-10x10-2p-2f-coop,{m},{v},0.01,{int(m == 'fine-tune')}\n" for m, v in LEVEL.items())
        + "".join(f"lbf-8x8-2p-2f,lbf-15x15-2p-4f,{m},{1 - v},0.01,{int(m == 'scratch')}\n" for m, v in LEVEL.items())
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


# ---------------------------------------------------------------------------------------------
# the paper's conventions: transcribed bold marks, ties at the printed precision, ddof 0

PAPER_CSV = Path(__file__).resolve().parents[3] / "docs" / "results" / "paper-table1.csv"


def test_paper_table_bold_marks_are_transcribed_not_rederived():
    table = read_paper_table(PAPER_CSV)
    assert len(table) == 18 and all(len(row) == 5 for row in table.values())
    assert all(any(c.bold for c in row.values()) for row in table.values())
    # cells checked against the paper's LaTeX table
    lbf = table[("lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop")]
    assert {m for m, c in lbf.items() if c.bold} == {"scratch", "ind-mate", "mix-mate"}
    assert table[("bpush-small-2ag", "bpush-large-2ag")]["mix-mate"] == PaperCell(0.97, 0.40, True)
    assert {m for m, c in table[("mpe-navigation-pen1", "mpe-navigation-pen5")].items() if c.bold} == {"scratch", "ind-mate"}
    # the caption's rule ("within one std of the best") reproduces the marks in only 11 of 18 rows
    differ = [
        k for k, row in table.items() if bold_set({m: (c.iqm, c.std) for m, c in row.items()}) != {m for m, c in row.items() if c.bold}
    ]
    assert len(differ) == 7
    assert sum(k[0].startswith("lbf") for k in differ) == 5


def test_a_published_table_without_bold_marks_is_refused(tmp_path):
    bad = tmp_path / "t.csv"
    bad.write_text("train_task,test_task,method,iqm,std\na,b,scratch,0.1,0\n")
    with pytest.raises(ReportError, match="bold"):
        read_paper_table(bad)
    bad.write_text("train_task,test_task,method,iqm,std,bold\na,b,scratch,0.1,0,yes\n")
    with pytest.raises(ReportError, match="bold must be 0 or 1"):
        read_paper_table(bad)
    bad.write_text("train_task,test_task,method,iqm,std,bold\na,b,scratch,nan,0,1\n")
    with pytest.raises(ReportError, match="finite"):
        read_paper_table(bad)
    bad.write_text("train_task,test_task,method,iqm,std,bold\na,b,scratch,0.1,0,1\na,b,scratch,0.2,0,1\n")
    with pytest.raises(ReportError, match="second row"):
        read_paper_table(bad)


def test_ties_are_judged_at_the_printed_precision():
    assert printed(0.004) == 0.0 and printed(-0.004) == 0.0 and printed(0.005000001) == 0.01
    # all print 0.00 +- 0.00: one tie, not a win for the largest unrounded value
    tiny = {"scratch": (0.001, 0.0), "fine-tune": (0.004, 0.0), "mix-mate": (-0.002, 0.001)}
    assert best_set({m: v for m, (v, _) in tiny.items()}) == set(tiny)
    assert bold_set(tiny) == set(tiny)
    # 0.806 and 0.814 print 0.81: both best; 0.796 prints 0.80, within the printed std 0.01
    close = {"a": (0.806, 0.001), "b": (0.814, 0.006), "c": (0.796, 0.0), "d": (0.78, 0.0)}
    assert best_set({m: v for m, (v, _) in close.items()}) == {"a", "b"}
    assert bold_set(close) == {"a", "b", "c"}
    assert bold_set({}) == set() and bold_set({"a": (float("nan"), 0.0)}) == set()


def test_a_row_that_ties_at_printed_precision_is_not_counted(tmp_path):
    root = make_grid(tmp_path / "grid", seeds=(0, 1, 2))
    for run in (root / "test").rglob("episodes.csv"):  # every method ends at a return below 0.005
        method = run.parent.parent.name
        run.write_text(f"step,env,variant,length,return\n1000,0,0,50,{0.0008 * (1 + list(LEVEL).index(method))}\n")
    groups = [g for g in group_runs(find_runs([root])) if g.runs]
    table = table_cells(groups, "train", 100)
    paper = {
        ("lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop"): {m: PaperCell(0.5, 0.0, m == "mix-mate") for m in LEVEL},
        ("lbf-8x8-2p-2f", "lbf-15x15-2p-4f"): {m: PaperCell(0.5, 0.0, m == "scratch") for m in LEVEL},
    }
    text = comparison_table(table, paper, "paper", list(LEVEL))
    # unrounded, Mix-MATE (0.004) would win both rows (and "agree" in one); printed, all are 0.00: tied
    assert text.count("| all tied |") == 2 and "in 0 of 0 rows" in text, text


def test_a_row_with_methods_not_yet_finished_names_no_best_and_is_not_counted(tmp_path):
    root = make_grid(tmp_path / "grid", seeds=(0,))
    groups = [g for g in group_runs(find_runs([root])) if g.runs]
    table = table_cells(groups, "train", 100)
    key = ("paper", "lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop")
    row = ("lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop")
    table = {key: table[key]}
    paper = {row: {m: PaperCell(0.5, 0.0, m in ("fine-tune", "mix-mate")) for m in LEVEL}}
    full = comparison_table(table, paper, "paper", list(LEVEL))  # ours: Fine-tune and Mix-MATE at 0.80
    assert "| Fine-tune, Mix-MATE | Fine-tune, Mix-MATE | yes |" in full and "in 1 of 1 rows" in full, full
    # only Scratch finished: it is the best of what ran, not the row's best
    partial = comparison_table({key: {"scratch": table[key]["scratch"]}}, paper, "paper", list(LEVEL))
    assert "| incomplete (1 of 5 methods) | Fine-tune, Mix-MATE | – |" in partial and "in 0 of 0 rows" in partial, partial


def test_agreement_is_judged_both_ways_and_rows_not_run_yet_of_the_same_block_are_listed(tmp_path):
    """Ours: Fine-tune and Mix-MATE best (both print 0.81), the rest below."""
    root = make_grid(tmp_path / "grid", seeds=(0, 1, 2))
    groups = [g for g in group_runs(find_runs([root])) if g.runs]
    table = table_cells(groups, "train", 100)
    paper = {  # row 1: the paper's best (Mix-MATE) is bold in ours; row 2: its best (Cen-MATE) is not
        ROWS[0]: {m: PaperCell(1.0 if m == "mix-mate" else 0.5, 0.0, m in ("fine-tune", "mix-mate")) for m in LEVEL},
        ROWS[1]: {m: PaperCell(1.0 if m == "cen-mate" else 0.5, 0.0, m in ("fine-tune", "mix-mate", "cen-mate")) for m in LEVEL},
        ("lbf-8x8-4p-4f", "lbf-15x15-4p-6f"): {m: PaperCell(0.5, 0.0, True) for m in LEVEL},  # same block, not run
        ("rware-tiny-2ag", "rware-small-2ag"): {m: PaperCell(0.5, 0.0, True) for m in LEVEL},  # another block
    }
    text = comparison_table(table, paper, "paper", list(LEVEL))
    assert "| Fine-tune, Mix-MATE | Fine-tune, Mix-MATE | yes | Mix-MATE | Fine-tune, Mix-MATE | yes |" in text, text
    assert "| Fine-tune, Mix-MATE | Fine-tune, Cen-MATE, Mix-MATE | yes | Cen-MATE | Fine-tune, Mix-MATE | no |" in text, text
    assert (
        "| lbf-15x15-4p-6f | – / 0.50 | – / 0.50 | – / 0.50 | – / 0.50 | – / 0.50 | not run yet |" in text and "rware-small-2ag" not in text
    ), text
    assert "in 2 of 2 rows, and the paper's best is bold in ours in 1 of 2" in text, text
    # a block ours has only training runs of (the report passes it): its rows are listed too
    assert "| rware-small-2ag | – / 0.50 |" in comparison_table(table, paper, "paper", list(LEVEL), blocks=["rware"])


def test_the_last_ten_windows_are_a_second_measure(tmp_path):
    """The fixture's returns ramp up to `level` at the last step, one episode every 25 steps: its
    last ten of 100 windows (10 steps each) hold the episodes at 900, 900 (carried), 925, 925,
    950, 950, 950, 975, 975 and 1000 steps, a mean of 0.945 × level."""
    root = make_grid(tmp_path / "grid", seeds=(0, 1))
    out = tmp_path / "rep"
    md = write_report([root], out, n_resamples=100, compare=_paper_file(tmp_path)).read_text()
    results = json.loads((out / "results.json").read_text())
    assert results["last_windows"] == 10
    for g in results["groups"]:
        if g["phase"] == "test":
            levels = [LEVEL[g["method"]] + 0.01 * s for s in g["seeds"]]
            assert np.allclose(g["final_returns"], levels) and np.allclose(g["last_window_means"], np.multiply(levels, 0.945))
    assert "The same cells on the mean of each seed's last 10 windows:" in md
    assert f"| **{0.945 * 0.80:.2f} ± {0.945 * 0.005:.2f}** |" in md, md  # Mix-MATE: seeds at 0.795 and 0.805
    assert md.count("Our best method is bold in the paper in") == 2 and "On the mean of the last 10 windows: Our best" in md


def _paper_file(tmp_path: Path) -> Path:
    path = tmp_path / "paper.csv"
    rows = [f"{tr},{te},{m},0.5,0.1,{int(m == 'fine-tune')}" for tr, te in ROWS for m in LEVEL]
    path.write_text("train_task,test_task,method,iqm,std,bold\n" + "\n".join(rows) + "\n")
    return path


def test_std_is_ddof_0_by_default_and_ddof_1_on_request(tmp_path):
    root = make_grid(tmp_path / "grid", seeds=(0, 1, 2))
    groups = [g for g in group_runs(find_runs([root])) if g.runs]
    cells = table_cells(groups, "eval-greedy", 100)
    cell = cells[("paper", "lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop")]["scratch"]
    assert np.allclose(cell.finals, [0.2, 0.21, 0.22])
    assert cell.std == pytest.approx(np.std([0.2, 0.21, 0.22], ddof=0))
    cells1 = table_cells(groups, "eval-greedy", 100, ddof=1)
    assert cells1[("paper", "lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop")]["scratch"].std == pytest.approx(0.01)
    out = tmp_path / "rep"
    write_report([root], out, source="eval-greedy", n_resamples=100, ddof=1)
    assert json.loads((out / "results.json").read_text())["ddof"] == 1
    assert "(ddof 1)" in (out / "report.md").read_text()
    with pytest.raises(ReportError, match="ddof"):
        write_report([root], out, ddof=-1)


def test_report_files_are_written_atomically(tmp_path, monkeypatch):
    from mate.report import tables as rep

    root = make_grid(tmp_path / "grid", seeds=(0,))
    out = tmp_path / "rep"
    write_report([root], out, n_resamples=100)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert not list(out.glob("*.tmp"))

    def full(path, data, **kw):
        raise MateError("No space left on device (injected)")

    monkeypatch.setattr(rep, "atomic_write_text", full)
    from mate.report import figures

    monkeypatch.setattr(figures, "atomic_write_bytes", full)
    with pytest.raises(MateError, match="injected"):
        write_report([root], out, n_resamples=100, title="other")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the old report is intact


def test_cli_report_ddof_option(tmp_path, capsys):
    root = make_grid(tmp_path / "grid", seeds=(0, 1))
    assert main(["report", str(root), "--out", str(tmp_path / "rep"), "--bootstrap-samples", "100", "--ddof", "1"]) == 0
    assert "(ddof 1)" in capsys.readouterr().out


def test_embedding_diagnostics_are_reported_per_group(tmp_path):
    root = tmp_path / "grid"
    for seed, (acc, units) in enumerate(((0.5, 2.0), (0.7, 3.0))):
        run = root / "train" / "rware-tiny-2ag" / "mix-mate" / f"seed{seed}"
        _write_run(run, "rware-tiny-2ag", "mix-mate", seed, level=0.5)
        rows = ["step,key,value"]
        rows += ["500,mate/kl_dim_0,9.0", f"1000,mate/kl_dim_0,{0.1 * (seed + 1)}", "1000,mate/kl_dim_1,0.0"]
        rows += [f"1000,mate/active_units,{units}", f"1000,probe/accuracy,{acc}", "1000,probe/chance,0.125"]
        (run / "diagnostics.csv").write_text("\n".join(rows) + "\n")
    _write_run(root / "train" / "rware-tiny-2ag" / "fine-tune" / "seed0", "rware-tiny-2ag", "fine-tune", 0, level=0.5)
    path = write_report([root], tmp_path / "out", n_resamples=200)
    text = path.read_text()
    assert "## Embedding diagnostics" in text
    line = next(ln for ln in text.splitlines() if ln.startswith("| paper | train | rware-tiny-2ag | mix-mate | 2 |"))
    # the last value of each key, averaged over the two seeds
    assert "| 2.50 | 0.150 / 0.000 | 0.60 | 0.12 |" in line
    diag = json.loads((tmp_path / "out" / "results.json").read_text())["diagnostics"]
    assert [d["method"] for d in diag] == ["mix-mate"]  # MAA2C runs have none
    # a damaged diagnostics.csv is a clear error
    (root / "train" / "rware-tiny-2ag" / "mix-mate" / "seed0" / "diagnostics.csv").write_text("step,key,value\n1,probe/accuracy,abc\n")
    with pytest.raises(ReportError, match="diagnostics.csv holds a value that is not a number"):
        write_report([root], tmp_path / "out2", n_resamples=200)


def test_a_curve_file_reports_like_the_run_folders_it_came_from(tmp_path):
    from mate.report import curves

    root = make_grid(tmp_path / "grid")
    mix = root / "train" / "lbf-8x8-2p-2f" / "mix-mate"
    for seed in (0, 1, 2):  # diagnostics of the Mix-MATE training runs: the last step's values count
        rows = [
            f"{step},{key},{value + seed}"
            for step in (500, 1000)
            for key, value in (("mate/active_units", step / 1000), ("mate/kl_dim_0", 0.5))
        ]
        (mix / f"seed{seed}" / "diagnostics.csv").write_text("step,key,value\n" + "\n".join(rows) + "\n")
    _write_run(root / "train" / "lbf-8x8-4p-4f" / "ind-mate" / "seed0", "lbf-8x8-4p-4f", "ind-mate", 0, finished=False, level=0.3)
    # an unfinished run stops early: drop the episodes after the first half
    eps = root / "train" / "lbf-8x8-4p-4f" / "ind-mate" / "seed0" / "episodes.csv"
    eps.write_text("\n".join(eps.read_text().splitlines()[:21]) + "\n")
    csv_path, diag_path = tmp_path / "lbf.csv", tmp_path / "lbf-diagnostics.csv"
    curves.write_curves(curves.find_runs([root]), csv_path)
    assert curves.write_diagnostics(curves.find_runs([root]), diag_path) == 3 * 4
    from_dirs, from_csv = tmp_path / "a", tmp_path / "b"
    write_report([root], from_dirs, n_resamples=200)
    paper = Path(__file__).parents[3] / "docs/results/paper-table1.csv"
    write_report([diag_path, csv_path], from_csv, n_resamples=200, compare=paper)
    diag_a = json.loads((from_dirs / "results.json").read_text())["diagnostics"]
    diag_b = json.loads((from_csv / "results.json").read_text())["diagnostics"]
    assert diag_a == diag_b and diag_a[0]["mate/active_units"] == 2.0  # mean over seeds of 1, 2, 3
    with pytest.raises(ReportError, match="beside its curve file"):
        find_runs([diag_path, root])

    def finals(out):
        groups = json.loads((out / "results.json").read_text())["groups"]
        return {
            (g["phase"], g["train_task"], g["test_task"], g["method"]): (g["seeds"], g["total_steps"], g["final_returns"]) for g in groups
        }

    a, b = finals(from_dirs), finals(from_csv)
    assert a.keys() == b.keys() and len(a) == 2 * 5 + 4  # scratch is attached to its rows, as from folders
    for key in a:
        assert a[key][:2] == b[key][:2]
        assert np.allclose(a[key][2], b[key][2], rtol=1e-5)
    (run,) = [r for r in find_runs([csv_path]) if r.train_task == "lbf-8x8-4p-4f"]
    assert not run.finished and run.total_steps == STEPS and run.phase == "train"
    assert "Against the published Table 1" in (from_csv / "report.md").read_text()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("a,b\n1,2\n", "header must be"),
        ("phase,train_task,test_task,method,profile,seed,step,return\n", "holds no runs"),
        ("phase,train_task,test_task,method,profile,seed,step,return\ntraining,t,,fine-tune,paper,0,10\n", ":2: 7 fields"),
        ("phase,train_task,test_task,method,profile,seed,step,return\ntraining,t,,qmix,paper,0,10,1\n", "method one of"),
        ("phase,train_task,test_task,method,profile,seed,step,return\ntraining,t,,fine-tune,paper,x,10,1\n", "must be integers"),
        ("phase,train_task,test_task,method,profile,seed,step,return\ntraining,t,,fine-tune,paper,0,10,inf\n", "finite"),
        (
            "phase,train_task,test_task,method,profile,seed,step,return\ntraining,t,,fine-tune,paper,0,20,1\ntraining,t,,fine-tune,paper,0,10,1\n",
            "increasing steps",
        ),
    ],
)
def test_malformed_curve_files_are_refused_with_the_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ReportError, match=message):
        find_runs([path])


def test_malformed_diagnostics_files_are_refused_with_the_line(tmp_path):
    head = "phase,train_task,test_task,method,profile,seed,step,key,value\n"
    for body, message in (("training,t,,ind-mate,paper,0,10,k\n", ":2: 8 fields"), ("training,t,,ind-mate,paper,0,10,k,x\n", "a number")):
        path = tmp_path / "d.csv"
        path.write_text(head + body)
        with pytest.raises(ReportError, match=message):
            find_runs([path])


def test_the_training_phase_table(tmp_path):
    root = make_grid(tmp_path / "grid", seeds=(0, 1))
    _write_run(root / "train" / "lbf-8x8-4p-4f" / "cen-mate" / "seed0", "lbf-8x8-4p-4f", "cen-mate", 0, finished=False, level=0.3)
    md = write_report([root], tmp_path / "rep", n_resamples=200).read_text()
    table = md.split("## Training phase (profile `paper`)", 1)[1].split("###", 1)[0]
    assert "| training task (N_train) | MAA2C (Fine-tune) | Ind-MATE | Cen-MATE | Mix-MATE |" in table
    row = next(line for line in table.splitlines() if line.startswith("| lbf-8x8-2p-2f (1k) |"))
    # every training run ramps linearly to 0.5 at step 1000: 90 % of it (0.45) is first reached at step 900
    assert row.count("0.50 ± 0.00 (900), 2 seeds") == 4, row
    row = next(line for line in table.splitlines() if line.startswith("| lbf-8x8-4p-4f (1k) |"))
    assert "running (0.30 at 1k, 0/1 seeds finished)" in row and row.count("–") == 3  # its ramp ends at 0.3


def test_running_groups_are_drawn_as_far_as_their_runs_are(tmp_path):
    from mate.report.tables import running_curve

    root = tmp_path / "grid"
    for seed in (0, 1):
        run = root / "train" / "lbf-8x8-2p-2f" / "ind-mate" / f"seed{seed}"
        _write_run(run, "lbf-8x8-2p-2f", "ind-mate", seed, finished=False, level=0.5 + seed)
        eps = run / "episodes.csv"
        eps.write_text("\n".join(eps.read_text().splitlines()[:21]) + "\n")  # episodes up to step 500 of 1000
    (group,) = group_runs(find_runs([root]))
    curve = running_curve(group, bins=10, n_resamples=200)
    assert curve is not None and curve.running and curve.per_seed.shape == (10, 2)
    assert np.isnan(curve.iqm[5:]).all() and not np.isnan(curve.iqm[:5]).any()  # not carried past step 500
    assert np.allclose(curve.per_seed[4], [0.5 * 0.4625, 1.5 * 0.4625])  # window (400, 500]: steps 425..500, mean 462.5
    out = tmp_path / "rep"
    md = write_report([root], out, n_resamples=200).read_text()  # nothing finished, but the runs have started
    assert "running (0.50 at 500, 0/2 seeds finished)" in md and (out / "train-paper.png").is_file()  # 100 windows: the last is (490, 500]
    with pytest.raises(ReportError, match="nothing to report"):
        write_report([root], tmp_path / "rep2", source="eval-greedy")
