"""Run-folder safety (mate.files, mate.training.rundir): the folder lock, atomic writes, stale temps, log records."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mate import files
from mate.errors import MateError, MateIOError, TrainingError
from mate.files import RunLock, atomic_write_bytes, atomic_write_text, clean_stale_temps
from mate.training import rundir
from mate.training.rundir import check_logs, log_record, truncate_logs

# ---------------------------------------------------------------------------------------------
# RunLock


def test_second_lock_on_a_folder_is_a_clear_error(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    with RunLock(folder) as lock:
        assert lock.held and (folder / ".lock").is_file()
        with pytest.raises(TrainingError, match=r"in use by another process \(pid \d+\)") as info:
            RunLock(folder).acquire()
        assert str(folder) in str(info.value)
    assert not lock.held
    with RunLock(folder):  # released: free again
        pass


def test_lock_of_another_process_blocks_until_it_dies_even_by_sigkill(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    code = textwrap.dedent(
        f"""
        import sys, time
        from mate.files import RunLock
        lock = RunLock({str(folder)!r}).acquire()
        print("locked", flush=True)
        time.sleep(60)
        """
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "locked"
        with pytest.raises(TrainingError, match=f"pid {child.pid}"):
            RunLock(folder).acquire()
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    with RunLock(folder) as lock:  # the kernel dropped the dead holder's lock
        assert lock.held


def test_lock_refuses_a_file_and_an_unwritable_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    file = tmp_path / "file"
    file.write_text("x")
    with pytest.raises(TrainingError, match="is not a folder"):
        RunLock(file).acquire()
    with pytest.raises(TrainingError, match="a part of the path is a file"):
        RunLock(file / "sub").acquire()
    monkeypatch.setattr(rundir.os, "access", lambda *a, **k: False)  # root ignores permission bits
    with pytest.raises(TrainingError, match="is not writable"):
        RunLock(tmp_path / "ro").acquire()


def test_lock_refuses_a_non_regular_lock_file(tmp_path: Path) -> None:
    (tmp_path / ".lock").mkdir()
    with pytest.raises(TrainingError, match="lock"):
        RunLock(tmp_path).acquire()


def test_lock_twice_on_one_object_is_an_error(tmp_path: Path) -> None:
    lock = RunLock(tmp_path).acquire()
    try:
        with pytest.raises(TrainingError, match="already locked"):
            lock.acquire()
    finally:
        lock.release()
    lock.release()  # idempotent


# ---------------------------------------------------------------------------------------------
# atomic writes


def test_atomic_write_replaces_content_and_keeps_mode(tmp_path: Path) -> None:
    path = tmp_path / "a.txt"
    atomic_write_text(path, "one\n")
    assert path.read_text() == "one\n"
    assert (path.stat().st_mode & 0o777) == 0o644
    path.chmod(0o600)
    atomic_write_text(path, "two ünïcode\n")
    assert path.read_text(encoding="utf-8") == "two ünïcode\n"
    assert (path.stat().st_mode & 0o777) == 0o600
    assert atomic_write_bytes(path, b"\x00\x01") == path and path.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


@pytest.mark.parametrize("kind", ["folder", "symlink", "fifo"])
def test_atomic_write_never_replaces_a_non_regular_file(tmp_path: Path, kind: str) -> None:
    target = tmp_path / "target"
    other = tmp_path / "other"
    other.write_text("keep")
    if kind == "folder":
        target.mkdir()
    elif kind == "symlink":
        target.symlink_to(other)
    else:
        os.mkfifo(target)
    with pytest.raises(MateIOError, match="refusing to replace"):
        atomic_write_text(target, "x")
    assert other.read_text() == "keep"
    assert not list(tmp_path.glob("*.tmp"))
    assert target.is_dir() if kind == "folder" else target.is_symlink() if kind == "symlink" else target.is_fifo()


def test_atomic_write_failure_keeps_the_old_file_and_leaves_no_temp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "a.txt"
    path.write_text("old")

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(rundir.os, "fsync", full)
    with pytest.raises(MateIOError, match="No space left on device") as info:
        atomic_write_text(path, "new")
    assert str(path) in str(info.value) and info.value.errno == errno.ENOSPC
    assert isinstance(info.value, MateError) and isinstance(info.value, OSError)
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_write_into_a_missing_folder_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(MateIOError, match="does not exist"):
        atomic_write_text(tmp_path / "missing" / "a.txt", "x")


def test_atomic_write_to_dev_full_is_refused_and_dev_full_survives() -> None:
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    with pytest.raises(MateIOError):
        atomic_write_text("/dev/full", "x")
    assert Path("/dev/full").is_char_device()


def test_clean_stale_temps_removes_only_temp_files(tmp_path: Path) -> None:
    (tmp_path / "checkpoint.pt.abc123.tmp").write_bytes(b"partial")
    (tmp_path / "status.json.x.tmp").write_text("{")
    (tmp_path / "keep.txt").write_text("k")
    (tmp_path / "dir.tmp").mkdir()
    (tmp_path / "link.tmp").symlink_to(tmp_path / "keep.txt")
    removed = clean_stale_temps(tmp_path)
    assert sorted(p.name for p in removed) == ["checkpoint.pt.abc123.tmp", "status.json.x.tmp"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.tmp", "keep.txt", "link.tmp"]
    assert clean_stale_temps(tmp_path / "missing") == []


def test_killed_atomic_write_leaves_a_temp_that_clean_stale_temps_removes(tmp_path: Path) -> None:
    target = tmp_path / "big.bin"
    target.write_bytes(b"old")
    code = textwrap.dedent(
        f"""
        import os
        from mate import files as rundir
        real = os.fsync
        def hang(fd):
            print("writing", flush=True)
            import time; time.sleep(60)
        rundir.os.fsync = hang
        rundir.atomic_write_bytes({str(target)!r}, b"x" * 1000)
        """
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None and child.stdout.readline().strip() == "writing"
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert target.read_bytes() == b"old"
    temps = list(tmp_path.glob("big.bin.*.tmp"))
    assert len(temps) == 1
    assert clean_stale_temps(tmp_path) == temps
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.bin"]


# ---------------------------------------------------------------------------------------------
# log records


def _logs(run: Path) -> list[str]:
    run.mkdir(exist_ok=True)
    (run / "episodes.csv").write_text("step,return\n1,0.5\n")
    (run / "eval.csv").write_text("step,greedy\n")
    return ["episodes.csv", "eval.csv"]


def test_log_record_is_plain_data_and_checks_back(tmp_path: Path) -> None:
    names = _logs(tmp_path)
    record = log_record(tmp_path, names)
    assert record["sizes"] == {"episodes.csv": len("step,return\n1,0.5\n"), "eval.csv": len("step,greedy\n")}
    assert all(len(h) == 64 for h in record["sha256"].values())
    assert json.loads(json.dumps(record)) == record
    assert check_logs(tmp_path, record, names) == {"episodes.csv": 0, "eval.csv": 0}
    assert check_logs(tmp_path, record) == {"episodes.csv": 0, "eval.csv": 0}


def test_rows_after_the_checkpoint_are_cut_back(tmp_path: Path) -> None:
    names = _logs(tmp_path)
    record = log_record(tmp_path, names)
    before = (tmp_path / "episodes.csv").read_bytes()
    with open(tmp_path / "episodes.csv", "a") as f:
        f.write("2,0.7\n3,0.")  # a torn row too
    assert check_logs(tmp_path, record, names) == {"episodes.csv": len("2,0.7\n3,0."), "eval.csv": 0}
    truncate_logs(tmp_path, record, names)
    assert (tmp_path / "episodes.csv").read_bytes() == before
    assert check_logs(tmp_path, record, names) == {"episodes.csv": 0, "eval.csv": 0}


def test_a_shorter_log_is_an_error_and_never_padded(tmp_path: Path) -> None:
    names = _logs(tmp_path)
    record = log_record(tmp_path, names)
    (tmp_path / "episodes.csv").write_text("step,return\n")
    with pytest.raises(TrainingError, match=r"episodes\.csv is shorter"):
        check_logs(tmp_path, record, names)
    with pytest.raises(TrainingError, match="shorter"):
        truncate_logs(tmp_path, record, names)
    assert (tmp_path / "episodes.csv").read_text() == "step,return\n"  # not padded with NULs


def test_an_edited_or_missing_log_is_an_error_naming_it(tmp_path: Path) -> None:
    names = _logs(tmp_path)
    record = log_record(tmp_path, names)
    (tmp_path / "episodes.csv").write_text("step,return\n1,0.9\nextra\n")
    with pytest.raises(TrainingError, match=r"episodes\.csv differs"):
        check_logs(tmp_path, record, names)
    (tmp_path / "episodes.csv").unlink()
    with pytest.raises(TrainingError, match=r"episodes\.csv is missing"):
        check_logs(tmp_path, record, names)
    with pytest.raises(TrainingError, match="missing"):
        log_record(tmp_path, names)


def test_malformed_records_and_names_are_errors(tmp_path: Path) -> None:
    names = _logs(tmp_path)
    record = log_record(tmp_path, names)
    with pytest.raises(TrainingError, match="records nothing"):
        check_logs(tmp_path, {}, names)
    bad = {"sizes": {"episodes.csv": -1}, "sha256": record["sha256"]}
    with pytest.raises(TrainingError, match="malformed record"):
        check_logs(tmp_path, bad, ["episodes.csv"])
    with pytest.raises(TrainingError, match="records nothing"):
        check_logs(tmp_path, {"sizes": record["sizes"]}, ["episodes.csv"])
    bad = {"sizes": {"episodes.csv": True}, "sha256": {"episodes.csv": "x"}}
    with pytest.raises(TrainingError, match="malformed record"):
        truncate_logs(tmp_path, bad, ["episodes.csv"])
    for name in ("../x.csv", "", "a/b.csv", ".."):
        with pytest.raises(TrainingError, match="plain file name"):
            log_record(tmp_path, [name])


def test_check_writable_folder_creates_and_refuses(tmp_path: Path) -> None:
    made = files.check_writable_folder(tmp_path / "a" / "b")
    assert made.is_dir()
    (tmp_path / "f").write_text("")
    with pytest.raises(TrainingError, match="not a folder"):
        files.check_writable_folder(tmp_path / "f", "grid folder")


def test_lock_is_fast(tmp_path: Path) -> None:
    start = time.perf_counter()
    for _ in range(100):
        with RunLock(tmp_path):
            pass
    assert time.perf_counter() - start < 2.0
