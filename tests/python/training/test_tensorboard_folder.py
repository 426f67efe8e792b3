"""The run's TensorBoard folder (`tb`) must be a real folder of the run: a symbolic link (to a
folder elsewhere) or a file there is a TrainingError before any event file is written, and the
link's target stays untouched."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch")

from mate.errors import TrainingError  # noqa: E402
from mate.training.rundir import TENSORBOARD_DIR  # noqa: E402
from mate.training.state import RunLog  # noqa: E402


def test_a_linked_or_file_tensorboard_folder_is_refused(tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run = tmp_path / "run"
    run.mkdir()
    (run / TENSORBOARD_DIR).symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(TrainingError, match="symbolic link"):
        RunLog(run, 2, tensorboard=True)
    assert list(elsewhere.iterdir()) == []
    (run / TENSORBOARD_DIR).unlink()
    (run / TENSORBOARD_DIR).write_text("not a folder")
    with pytest.raises(TrainingError, match="not a folder"):
        RunLog(run, 2, tensorboard=True)
    RunLog(run, 2, tensorboard=False).close()  # without TensorBoard the folder is not used


def test_a_real_tensorboard_folder_is_used(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    log = RunLog(tmp_path, 2, tensorboard=True)
    log.scalar("x", 1.0, 0)
    log.writer.flush()
    log.close()
    assert any((tmp_path / TENSORBOARD_DIR).iterdir())
