"""Where `mate export --out` may write (Reliability round 2, item 6): never into, onto or above
the run folder it exports, and `--force` replaces only a previous team bundle (a manifest and
bundle files, nothing else): a folder holding a run lock or any other file is refused and left
as it was. A replaced bundle is swapped whole, and a failed export leaves the old one intact."""

from __future__ import annotations

import errno
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

pytest.importorskip("onnx")
pytest.importorskip("torch")

from mate import cli  # noqa: E402
from mate.errors import ExportError  # noqa: E402
from mate.export.bundle import CHECKSUMS_NAME, MANIFEST_NAME, load_manifest  # noqa: E402
from mate.export.onnx import export_run  # noqa: E402
from mate.files import LOCK_NAME, RunLock  # noqa: E402


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """One short MAA2C run on the fake env: `root/runs/maa2c`."""
    return fake_env.short_maa2c_run(tmp_path_factory.mktemp("export-out") / "runs" / "maa2c")


def _tree(folder: Path) -> dict[str, bytes | str]:
    """Every entry under `folder` (relative path -> bytes, or a marker for folders and links)."""
    out: dict[str, bytes | str] = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            key = str(p.relative_to(folder))
            out[key] = f"-> {os.readlink(p)}" if p.is_symlink() else "<dir>" if p.is_dir() else p.read_bytes()
    return out


def _cli_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("mate: error:") and "Traceback" not in err and err.count("\n") == 1, err
    return err


def test_force_onto_the_run_folder_is_refused_and_deletes_nothing(run, capsys):
    before = _tree(run.parent)
    err = _cli_error(["export", str(run), "--out", str(run), "--force"], capsys)
    assert f"--out {run} is the run folder being exported" in err
    # the same folder through the checkpoint path, a relative path and a symbolic link
    with pytest.raises(ExportError, match="is the run folder being exported"):
        export_run(run / "checkpoint.pt", run, overwrite=True)
    with pytest.raises(ExportError, match="is the run folder being exported"):
        export_run(run, Path(os.path.relpath(run)), overwrite=True)
    link = run.parent.parent / "link-to-runs"
    link.symlink_to(run.parent, target_is_directory=True)
    try:
        with pytest.raises(ExportError, match="is the run folder being exported"):
            export_run(run, link / run.name, overwrite=True)
    finally:
        link.unlink()
    assert _tree(run.parent) == before


def test_force_onto_a_folder_above_the_run_is_refused(run, capsys):
    before = _tree(run.parent.parent)
    err = _cli_error(["export", str(run), "--out", str(run.parent), "--force"], capsys)
    assert f"--out {run.parent} contains the run folder {run}" in err
    with pytest.raises(ExportError, match="contains the run folder"):
        export_run(run, run.parent.parent, overwrite=True)
    assert _tree(run.parent.parent) == before


def test_out_inside_the_run_folder_is_refused(run, capsys):
    before = _tree(run)
    err = _cli_error(["export", str(run), "--out", str(run / "bundle")], capsys)
    assert f"--out {run / 'bundle'} is inside the run folder {run}" in err
    with pytest.raises(ExportError, match="is inside the run folder"):
        export_run(run, run / "a" / "b", overwrite=True)
    assert _tree(run) == before


def test_force_onto_a_locked_run_folder_is_refused(run, tmp_path, capsys):
    """A `mate train` writing another run (its lock held) is never touched, nor is a folder that
    only holds a lock file, even with a bundle's files beside it."""
    bundle = export_run(run, tmp_path / "bundle")
    other = tmp_path / "other-run"
    with RunLock(other):
        (other / "checkpoint.pt").write_bytes(b"being written")
        before = _tree(other)
        err = _cli_error(["export", str(run), "--out", str(other), "--force"], capsys)
        assert f"{other} holds a run lock ({LOCK_NAME})" in err and "export into another folder" in err
        assert _tree(other) == before
    (bundle.path / LOCK_NAME).write_text("")
    before = _tree(bundle.path)
    with pytest.raises(ExportError, match=r"holds a run lock \(\.lock\)"):
        export_run(run, bundle.path, overwrite=True)
    assert _tree(bundle.path) == before


def test_force_refuses_a_folder_with_anything_but_bundle_files(run, tmp_path, capsys):
    out = tmp_path / "team"
    export_run(run, out)
    # one stray file beside a bundle
    (out / "notes.txt").write_text("my notes")
    before = _tree(out)
    err = _cli_error(["export", str(run), "--out", str(out), "--force"], capsys)
    assert f"{out} is not only a team bundle: it also holds notes.txt" in err and "--force replaces only a previous bundle" in err
    assert _tree(out) == before
    (out / "notes.txt").unlink()
    # a sub-folder, or a model file that is a symbolic link
    (out / "sub").mkdir()
    with pytest.raises(ExportError, match="it also holds sub"):
        export_run(run, out, overwrite=True)
    (out / "sub").rmdir()
    model = out / "policy_0.onnx"
    (tmp_path / "elsewhere.onnx").write_bytes(model.read_bytes())
    model.unlink()
    model.symlink_to(tmp_path / "elsewhere.onnx")
    with pytest.raises(ExportError, match="policy_0.onnx is not a regular file"):
        export_run(run, out, overwrite=True)
    assert (tmp_path / "elsewhere.onnx").exists()
    # a folder of other files, no manifest at all
    data = tmp_path / "data"
    data.mkdir()
    (data / "results.csv").write_text("a,b\n")
    with pytest.raises(ExportError, match=rf"{data} is not a team bundle \(no {MANIFEST_NAME}\)"):
        export_run(run, data, overwrite=True)
    assert (data / "results.csv").read_text() == "a,b\n"
    # a manifest that is not a bundle's
    (data / MANIFEST_NAME).write_text('{"name": "something else"}')
    with pytest.raises(ExportError, match="not a team bundle's manifest"):
        export_run(run, data, overwrite=True)
    assert sorted(p.name for p in data.iterdir()) == [MANIFEST_NAME, "results.csv"]


def test_force_replaces_a_previous_bundle_whole(run, tmp_path):
    out = tmp_path / "team"
    first = export_run(run, out)
    (out / "policy_0.onnx").write_bytes(b"damaged")  # a damaged bundle is still a bundle to replace
    second = export_run(run, out, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == sorted([MANIFEST_NAME, CHECKSUMS_NAME, *first.hashes])
    assert second.hashes == load_manifest(out).hashes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["team"], "no temporary or old folders left"
    # a format-1 bundle (the committed team's layout) is a previous bundle too
    committed = Path(__file__).resolve().parents[3] / "models" / "lbf-8x8-2p-2f-mix-mate"
    old = tmp_path / "old-team"
    old.mkdir()
    for f in committed.iterdir():
        (old / f.name).write_bytes(f.read_bytes())
    export_run(run, old, overwrite=True)
    assert load_manifest(old).manifest["format_version"] == 2


def test_a_failed_swap_leaves_the_previous_bundle(run, tmp_path, monkeypatch):
    import mate.export.onnx as export_mod

    out = tmp_path / "team"
    export_run(run, out)
    before = _tree(out)
    real_replace = os.replace

    def failing_replace(src, dst, *args, **kwargs):
        if Path(dst) == out and ".tmp-" in Path(src).name:
            raise OSError(errno.EIO, "Input/output error", str(dst))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(export_mod.os, "replace", failing_replace)
    with pytest.raises(ExportError, match="cannot write the bundle .*Input/output error"):
        export_run(run, out, overwrite=True)
    monkeypatch.undo()
    assert _tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["team"]
