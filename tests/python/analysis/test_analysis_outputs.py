"""Output files of `mate tsne`, `mate mixing` and `mate analyse` (Reliability round 2, item 7):
regular files only, checked before any work, inside `--out` only, typed errors."""

from __future__ import annotations

import csv
import stat
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
pytest.importorskip("sklearn")
pytest.importorskip("mate.envs")

from mate import cli  # noqa: E402
from mate.analysis import embeddings as analysis  # noqa: E402
from mate.errors import AnalysisError  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
TASK = "rware-tiny-2ag"  # 2 agents, 8 variants


@pytest.fixture
def embed_csv(tmp_path: Path) -> Path:
    """A small `mate-rt embed` file: 2 variants x 2 episodes x 8 steps x 2 agents, latent 2."""
    rng = np.random.default_rng(0)
    path = tmp_path / "emb.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "step", "agent", "variant", "action", "mu_0", "mu_1", "logvar_0", "logvar_1"])
        for ep in range(4):
            for t in range(8):
                for a in range(2):
                    w.writerow([ep, t, a, ep % 2, 0, *(rng.normal(5.0 * (ep % 2), 0.5, 2)), -1.0, -1.0])
    return path


def _victim(tmp_path: Path) -> Path:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    return victim


def _tsne(embed_csv: Path, out: Path, *extra: str) -> list[str]:
    return ["tsne", str(embed_csv), "--task", TASK, "--out", str(out), "--max-points", "40", *extra]


def test_tsne_onto_a_linked_pdf_writes_neither_file(embed_csv, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "tsne.png").write_bytes(b"old png")
    (out / "tsne.pdf").symlink_to(_victim(tmp_path))
    assert cli.main(_tsne(embed_csv, out)) == 2
    err = capsys.readouterr().err
    assert err.startswith("mate: error:") and f"refusing to replace {out / 'tsne.pdf'}: it is a symbolic link" in err, err
    assert (out / "tsne.png").read_bytes() == b"old png", "the PNG was replaced although its PDF was refused"
    assert (tmp_path / "victim.txt").read_text() == "precious"
    assert sorted(p.name for p in out.iterdir()) == ["tsne.pdf", "tsne.png"]


def test_tsne_onto_a_linked_png_is_refused_before_the_projection(embed_csv, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.png").symlink_to(_victim(tmp_path))
    calls = []
    monkeypatch.setattr(analysis, "_check_fits", lambda *a: calls.append(a) or pytest.fail("input read before the outputs were checked"))
    with pytest.raises(AnalysisError, match="mine.png: it is a symbolic link"):
        analysis.tsne_figure(embed_csv, TASK, out, name="mine")
    assert not calls and (tmp_path / "victim.txt").read_text() == "precious"


@pytest.mark.parametrize("name", ["../escaped", "sub/fig", "", ".", ".."])
def test_figure_name_is_a_file_name_inside_out(embed_csv, tmp_path, capsys, name):
    out = tmp_path / "out"
    assert cli.main(_tsne(embed_csv, out, "--name", name)) == 2
    err = capsys.readouterr().err
    assert err.startswith("mate: error: figure name") and "a plain file name" in err, err
    assert not (tmp_path / "escaped.png").exists() and not (tmp_path / "escaped.pdf").exists()
    assert not out.exists() or not any(out.rglob("*.p*"))


def test_out_that_is_a_file_is_a_typed_error(embed_csv, tmp_path):
    victim = _victim(tmp_path)
    with pytest.raises(AnalysisError, match=f"output folder {victim} is not a folder"):
        analysis.tsne_figure(embed_csv, TASK, victim)
    with pytest.raises(AnalysisError, match="is not a folder"):
        analysis.tsne_figure(embed_csv, TASK, victim / "sub")
    assert victim.read_text() == "precious"


def test_analyse_checks_its_outputs_before_running_mate_rt(tmp_path):
    """`mate analyse` refuses a linked `embeddings.csv` (or figure) before minutes of mate-rt work."""
    marker = tmp_path / "mate-rt-ran"
    fake = tmp_path / "mate-rt"
    fake.write_text(f"#!/bin/sh\ntouch {marker}\nexit 1\n")
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    bundle = REPO / "models" / "lbf-8x8-2p-2f-mix-mate"
    for name in ("embeddings.csv", "tsne.pdf", "episode_0.gif", "mixing.png"):
        out = tmp_path / f"out-{name}"
        out.mkdir()
        (out / name).symlink_to(_victim(tmp_path))
        with pytest.raises(AnalysisError, match=f"{name}: it is a symbolic link"):
            analysis.analyse_bundle(bundle, None, out, episodes=2, mate_rt=fake)
        assert not marker.exists(), f"mate-rt ran although {name} was refused"


@pytest.mark.parametrize(
    "manifest,match",
    [
        ("[1]", "a manifest is a JSON object, this is a list"),  # was AttributeError: 'list' object has no attribute 'get'
        ('"x"', "a manifest is a JSON object, this is a str"),
        (b"\xff\xfe{}", "not valid JSON"),
        ("{", "not valid JSON"),
    ],
)
def test_analyse_refuses_a_manifest_that_is_not_a_json_object(tmp_path, manifest, match):
    bundle = tmp_path / "bundle"
    bundle.mkdir()
    (bundle / "manifest.json").write_bytes(manifest if isinstance(manifest, bytes) else manifest.encode())
    with pytest.raises(AnalysisError, match=match):
        analysis.analyse_bundle(bundle, None, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_analyse_refuses_a_manifest_that_is_a_fifo_at_once(tmp_path):
    import os

    bundle = tmp_path / "bundle"
    bundle.mkdir()
    os.mkfifo(bundle / "manifest.json")
    with pytest.raises(AnalysisError, match="is not a regular file"):
        analysis.analyse_bundle(bundle, None, tmp_path / "out")


def test_tsne_that_cannot_write_its_figure_leaves_no_folder_or_half_figure(embed_csv, tmp_path, monkeypatch, capsys):
    """On a full disk `mate tsne` left an empty output folder (or a PNG without its PDF)."""
    from mate.report import figures

    real = figures.atomic_write_bytes

    def pdf_fails(path, data):
        if str(path).endswith(".pdf"):
            raise OSError(28, "No space left on device")
        return real(path, data)

    monkeypatch.setattr(figures, "atomic_write_bytes", pdf_fails)
    out = tmp_path / "new" / "ts"
    assert cli.main(_tsne(embed_csv, out)) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()


def test_tsne_refuses_an_embedding_file_over_the_cap_before_reading_it(tmp_path, capsys):
    from mate.files import MAX_TABLE_BYTES

    big = tmp_path / "big.csv"
    with open(big, "wb") as f:
        f.truncate(MAX_TABLE_BYTES + 1)
    assert cli.main(_tsne(big, tmp_path / "ts")) == 2
    assert "more than any embedding file of mate" in capsys.readouterr().err


def test_tsne_takes_the_largest_seed(embed_csv, tmp_path):
    """--seed 2^63-1 is a valid seed; scikit-learn's t-SNE takes seeds below 2^32 only (it was an
    InvalidParameterError traceback): the seed goes in mod 2^32."""
    assert cli.main(_tsne(embed_csv, tmp_path / "a", "--seed", str(2**63 - 1))) == 0
    assert (tmp_path / "a" / "tsne.png").is_file() and (tmp_path / "a" / "tsne.pdf").is_file()
