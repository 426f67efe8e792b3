"""`mate analyse`, `tsne` and `mixing` from any working directory: a path that does not exist is
named as given and as the absolute path it was read from; a repository path given from
elsewhere gets the repository path it meant, and only a folder that exists but holds no bundle
is told to `mate export` one."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("sklearn")

from mate.cli.app import main  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
BUNDLE = "models/lbf-8x8-2p-2f-mix-mate"


def _error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("mate: error:") and err.count("\n") == 1, err
    return err


def test_a_repository_bundle_from_elsewhere_names_both_paths(tmp_path, monkeypatch, capsys):
    assert (REPO / BUNDLE / "manifest.json").is_file()
    monkeypatch.chdir(tmp_path)
    err = _error(["analyse", BUNDLE, "--out", "out"], capsys)
    assert f"{BUNDLE} ({tmp_path / BUNDLE})" in err and "does not exist" in err
    assert str(REPO / BUNDLE) in err  # the one meant
    assert "mate export" not in err  # not advice to write a bundle that exists


def test_a_path_that_exists_nowhere(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    err = _error(["analyse", "models/nothing-here", "--out", "out"], capsys)
    assert f"models/nothing-here ({tmp_path / 'models/nothing-here'}) does not exist" in err
    assert str(REPO / "models/nothing-here") not in err


def test_a_folder_without_a_manifest_is_told_to_export(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty").mkdir()
    err = _error(["analyse", "empty", "--out", "out"], capsys)
    assert f"empty ({tmp_path / 'empty'})" in err and "no manifest.json" in err and "mate export" in err


def test_a_missing_embedding_file_names_the_absolute_path(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    err = _error(["tsne", "emb.csv", "--task", "lbf-8x8-2p-2f", "--out", "out"], capsys)
    assert f"emb.csv ({tmp_path / 'emb.csv'})" in err
