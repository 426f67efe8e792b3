"""A bundle `mate export` writes takes the user's umask, like any file the user writes: not the
0700 of the temporary folder it is built in (tempfile.mkdtemp), so a team bundle exported under
umask 022 can be read by the other users of a shared machine, and one under 077 cannot."""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

pytest.importorskip("onnx")
pytest.importorskip("torch")

from mate import cli  # noqa: E402


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """One short MAA2C run on the fake env."""
    return fake_env.short_maa2c_run(tmp_path_factory.mktemp("export-perm") / "runs" / "maa2c")


def _mode(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize(("umask", "folder_mode", "file_mode"), [(0o022, 0o755, 0o644), (0o077, 0o700, 0o600)])
def test_export_follows_the_umask(run, tmp_path, umask, folder_mode, file_mode):
    out = tmp_path / "bundle"
    old = os.umask(umask)
    try:
        assert cli.main(["export", str(run), "--out", str(out)]) == 0
    finally:
        os.umask(old)
    assert _mode(out) == folder_mode, oct(_mode(out))
    files = [p for p in out.iterdir() if p.is_file()]
    assert files
    for p in files:
        assert _mode(p) == file_mode, (p.name, oct(_mode(p)))
