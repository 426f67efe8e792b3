"""Task files are read with a type and size check (Reliability round 2, item 11): `--tasks-file`
with a device, a FIFO, a folder or a file over `MAX_TASK_FILE_BYTES` is a clean `TaskFileError`
at once, never an endless read or a blocking open (the check is in Rust,
`Registry::load_task_file`, shared by `mate`, `mate-rt` and `mate.envs.register_task_file`)."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time

import pytest

from mate import _core, cli, envs
from mate.errors import TaskFileError

MAX_TASK_FILE_BYTES = 1 << 20  # rust/mate-envs/src/registry.rs
GOOD = '[[task]]\nid = "{id}"\nenv = "mpe"\ncollision_pen = 1\n'


def _one_clean_error(capsys: pytest.CaptureFixture[str], needle: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith("mate: error: task definition error in "), err
    assert needle in err and "Traceback" not in err and err.count("\n") == 1, err
    return err


def test_dev_zero_as_tasks_file_is_a_clean_error(capsys):
    start = time.monotonic()
    assert cli.main(["--tasks-file", "/dev/zero", "tasks"]) == 2
    assert time.monotonic() - start < 5
    err = _one_clean_error(capsys, "/dev/zero: a task file must be a regular file, this is a device")
    assert "tasks" not in capsys.readouterr().out, err


def _run_mate(args: list[str], timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """`python -m mate ARGS` with a memory cap, so a regression fails instead of hanging or
    eating the machine's memory."""

    def cap_memory() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))

    return subprocess.run(
        [sys.executable, "-m", "mate", *args], capture_output=True, text=True, timeout=timeout, preexec_fn=cap_memory, check=False
    )


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_fifo_as_tasks_file_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "tasks.toml"
    os.mkfifo(fifo)
    try:
        done = _run_mate(["--tasks-file", str(fifo), "tasks"])
    except subprocess.TimeoutExpired:
        pytest.fail(f"mate --tasks-file {fifo} blocked on the FIFO")
    assert done.returncode == 2, done
    assert done.stderr.startswith("mate: error:") and "this is a FIFO" in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_sparse_and_oversized_files_and_folders_are_refused(tmp_path, tmp_task_id, capsys):
    sparse = tmp_path / "huge.toml"
    with open(sparse, "wb") as f:
        f.truncate(2 << 30)  # 2 GiB of holes
    start = time.monotonic()
    assert cli.main(["--tasks-file", str(sparse), "tasks"]) == 2
    assert time.monotonic() - start < 5
    _one_clean_error(capsys, f"2147483648 bytes, more than the limit of {MAX_TASK_FILE_BYTES} bytes for a task file")

    assert cli.main(["--tasks-file", str(tmp_path), "tasks"]) == 2
    _one_clean_error(capsys, "this is a folder")

    big = tmp_path / "big.toml"
    big_id = tmp_task_id("limits-big")
    big.write_text(GOOD.format(id=big_id) + "#" * MAX_TASK_FILE_BYTES)
    with pytest.raises(TaskFileError, match="more than the limit of 1048576 bytes"):
        _core.register_task_file(str(big))
    assert big_id not in [t.id for t in envs.list_tasks()]


def test_a_good_task_file_at_the_cap_still_loads(tmp_path, tmp_task_id, capsys):
    task_id = tmp_task_id("limits-good")
    text = GOOD.format(id=task_id)
    good = tmp_path / "good.toml"
    good.write_text(text + "\n" * (MAX_TASK_FILE_BYTES - len(text)))
    assert good.stat().st_size == MAX_TASK_FILE_BYTES
    assert cli.main(["--tasks-file", str(good), "tasks"]) == 0
    assert task_id in capsys.readouterr().out
