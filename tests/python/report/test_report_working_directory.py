"""`mate report` from any working directory: the paper's Table 1, which ships with the
repository, is `--compare paper` (found from the package, not from the working directory), and
a path that does not exist is named as given and as the absolute path it was read from, with
the fix (`--compare paper`, or the repository path meant)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("scipy")
pytest.importorskip("matplotlib")

from mate.cli.app import main  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
CURVES = REPO / "docs" / "results" / "curves" / "bpush.csv"
PAPER = REPO / "docs" / "results" / "paper-table1.csv"


def _error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("mate: error:") and err.count("\n") == 1, err
    return err


def test_compare_paper_from_another_working_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "report"
    assert main(["report", str(CURVES), "--out", str(out), "--compare", "paper", "--bootstrap-samples", "200"]) == 0
    text = (out / "report.md").read_text()
    assert "### Against the published Table 1 (paper-table1.csv)" in text
    capsys.readouterr()


def test_a_repository_path_from_elsewhere_names_both_paths_and_the_fix(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    err = _error(["report", str(CURVES), "--out", "report", "--compare", "docs/results/paper-table1.csv"], capsys)
    assert "docs/results/paper-table1.csv" in err
    assert str(tmp_path / "docs" / "results" / "paper-table1.csv") in err  # where it was looked for
    assert "--compare paper" in err and str(PAPER) in err  # and what was meant
    assert not (tmp_path / "report").exists()


def test_a_missing_run_folder_names_the_absolute_path(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    err = _error(["report", "runs/grid", "--out", "report"], capsys)
    assert "runs/grid" in err and str(tmp_path / "runs" / "grid") in err
    err = _error(["report", "docs/results/curves/bpush.csv", "--out", "report"], capsys)
    assert str(tmp_path / "docs/results/curves/bpush.csv") in err and str(CURVES) in err
