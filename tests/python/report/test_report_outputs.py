"""Output files of `mate report` and the shared figure writer (Reliability round 2, item 7):
regular files only, written atomically, and every output path checked before any work, so a
symbolic link, a FIFO or a folder in the way is a typed error that writes nothing (no figure
through the link, no new PNG beside an old PDF, no report half replaced)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")

from mate.config.train import make_config  # noqa: E402
from mate.errors import MateIOError, ReportError  # noqa: E402
from mate.report import figures  # noqa: E402
from mate.report.figures import check_outputs, save_figure  # noqa: E402
from mate.report.tables import write_report  # noqa: E402


class _CountingFigure:
    """Stands in for a Matplotlib figure: counts renders, writes a fixed payload."""

    def __init__(self, fail: bool = False):
        self.renders = 0
        self.fail = fail

    def savefig(self, buf, **_kw):
        self.renders += 1
        if self.fail:
            raise RuntimeError("render failed")
        buf.write(b"new figure")


def _victim(tmp_path: Path) -> Path:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    return victim


def test_save_figure_refuses_links_and_special_files_before_rendering(tmp_path):
    victim = _victim(tmp_path)
    link = tmp_path / "fig.png"
    link.symlink_to(victim)
    dangling = tmp_path / "dangling.pdf"
    dangling.symlink_to(tmp_path / "nowhere.pdf")
    fifo = tmp_path / "fifo.png"
    os.mkfifo(fifo)
    folder = tmp_path / "folder.png"
    folder.mkdir()
    for path, kind in ((link, "a symbolic link"), (dangling, "a symbolic link"), (fifo, "not a regular file"), (folder, "a folder")):
        fig = _CountingFigure()
        with pytest.raises(MateIOError, match=f"refusing to replace {path}: it is {kind}; choose a path to a regular file"):
            save_figure(fig, path)
        assert fig.renders == 0, f"{path}: refused only after rendering"
    assert victim.read_text() == "precious" and not (tmp_path / "nowhere.pdf").exists()
    assert link.is_symlink() and dangling.is_symlink() and folder.is_dir()


def test_save_figure_replaces_a_regular_file_atomically(tmp_path):
    path = tmp_path / "fig.png"
    path.write_bytes(b"old figure")
    with pytest.raises(RuntimeError, match="render failed"):
        save_figure(_CountingFigure(fail=True), path)
    assert path.read_bytes() == b"old figure"
    save_figure(_CountingFigure(), path)
    assert path.read_bytes() == b"new figure"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png"], "no temporary file left"


def test_check_outputs_names_every_problem_path(tmp_path):
    victim = _victim(tmp_path)
    (tmp_path / "b.pdf").symlink_to(victim)
    check_outputs([tmp_path / "a.png", victim])  # absent or regular: fine
    with pytest.raises(MateIOError, match="b.pdf: it is a symbolic link"):
        check_outputs([tmp_path / "a.png", tmp_path / "b.pdf"])


# ------------------------------------------------------------------------------------ mate report


def _write_run(path: Path, task: str = "lbf-8x8-2p-2f", steps: int = 1000) -> None:
    cfg = make_config(task, "mix-mate", total_steps=steps, seed=0)
    path.mkdir(parents=True)
    (path / "config.json").write_text(cfg.to_json() + "\n")
    lines = ["step,env,variant,length,return,return_agent_0,return_agent_1"]
    lines += [f"{25 * k},0,0,50,{k / 40},{k / 80},{k / 80}" for k in range(1, 41)]
    (path / "episodes.csv").write_text("\n".join(lines) + "\n")
    (path / "eval.csv").write_text(f"step,mode,episodes,mean_return,std_return,mean_length,returns\n{steps},greedy,2,1,0,50,1;1\n")
    (path / "summary.json").write_text(json.dumps({"global_step": steps}) + "\n")


@pytest.mark.parametrize("name", ["report.md", "results.json", "train-paper.pdf"])
def test_report_with_a_linked_output_writes_nothing(tmp_path, name):
    run = tmp_path / "grid" / "train" / "lbf-8x8-2p-2f" / "mix-mate" / "seed0"
    _write_run(run)
    victim = _victim(tmp_path)
    out = tmp_path / "rep"
    out.mkdir()
    (out / name).symlink_to(victim)
    with pytest.raises(MateIOError, match=f"refusing to replace {out / name}: it is a symbolic link"):
        write_report([tmp_path / "grid"], out, n_resamples=50)
    assert [p.name for p in out.iterdir()] == [name], "nothing written before the refusal"
    assert victim.read_text() == "precious"
    (out / name).unlink()
    write_report([tmp_path / "grid"], out, n_resamples=50)
    assert {"report.md", "results.json", "curves.csv", "train-paper.png", "train-paper.pdf"} <= {p.name for p in out.iterdir()}


def test_report_out_that_is_a_file_is_a_typed_error(tmp_path):
    _write_run(tmp_path / "grid" / "train" / "lbf-8x8-2p-2f" / "mix-mate" / "seed0")
    victim = _victim(tmp_path)
    with pytest.raises(ReportError, match=f"output folder {victim} is not a folder"):
        write_report([tmp_path / "grid"], victim, n_resamples=50)
    assert victim.read_text() == "precious"


def test_plot_figures_check_both_files_first(tmp_path, monkeypatch):
    """A PNG and its PDF are one output: a refused PDF leaves the old PNG, not a new one."""
    from matplotlib.figure import Figure

    png, pdf = tmp_path / "f.png", tmp_path / "f.pdf"
    png.write_bytes(b"old png")
    pdf.symlink_to(_victim(tmp_path))
    with pytest.raises(MateIOError, match="f.pdf: it is a symbolic link"):
        figures.save_figures(Figure(), [png, pdf])
    assert png.read_bytes() == b"old png"


def _disk_full(*_a, **_kw):
    import errno

    raise MateIOError(f"cannot write: {os.strerror(errno.ENOSPC)}")


def test_a_report_that_fails_takes_back_the_output_folders_it_made(tmp_path, monkeypatch):
    """On a full disk `mate report` left an empty output folder behind its error."""
    _write_run(tmp_path / "grid" / "train" / "lbf-8x8-2p-2f" / "mix-mate" / "seed0")
    monkeypatch.setattr(figures, "atomic_write_bytes", _disk_full)
    with pytest.raises(MateIOError, match="No space left on device"):
        write_report([tmp_path / "grid"], tmp_path / "new" / "rep", n_resamples=50)
    assert not (tmp_path / "new").exists()
    (tmp_path / "mine").mkdir()  # a folder that was there before stays
    with pytest.raises(MateIOError):
        write_report([tmp_path / "grid"], tmp_path / "mine", n_resamples=50)
    assert (tmp_path / "mine").is_dir()


def test_curves_of_folders_holding_no_runs_is_an_error(tmp_path, capsys):
    """An empty curves.csv and exit 0 for a mistyped folder, a file or a FIFO."""
    from mate.cli import main

    (tmp_path / "empty").mkdir()
    (tmp_path / "afile").write_text("x\n")
    for root in ("empty", "afile"):
        assert main(["curves", str(tmp_path / root), "--out", str(tmp_path / "c.csv")]) == 2
        assert "no run folders" in capsys.readouterr().err
    assert not (tmp_path / "c.csv").exists()


def test_a_comparison_table_without_rows_is_refused_before_the_report(tmp_path):
    """Any one-line file (its only line taken as the header) was compared with nothing, silently."""
    _write_run(tmp_path / "grid" / "train" / "lbf-8x8-2p-2f" / "mix-mate" / "seed0")
    table = tmp_path / "table.csv"
    table.write_text("root:x:0:0:decoy\n")
    with pytest.raises(ReportError, match="holds no rows of train_task,test_task,method"):
        write_report([tmp_path / "grid"], tmp_path / "rep", n_resamples=50, compare=table)
    assert not (tmp_path / "rep").exists()
