"""Run-folder safety: an exclusive lock, atomic writes, log records checked on resume, stale temps.

Nothing here imports torch: the CLI and the grid driver use these helpers too.

- :class:`RunLock` holds an exclusive ``flock`` on ``<folder>/.lock`` while a run (or a grid)
  writes there; a second writer gets a :class:`~mate.config.TrainingError` naming the folder and
  the holder's pid. The kernel drops the lock when its holder exits, even by ``kill -9``, so a
  lock is never stale; the lock file itself is left in place (removing it would let a third
  process lock a fresh inode while a second still waits on the old one).
- :func:`atomic_write_bytes` / :func:`atomic_write_text` write to a temporary file in the same
  folder, fsync it, rename it over the target and fsync the folder, so a reader (or a resumed run
  after a crash) sees the old file or the new one, never a mix. They refuse to replace anything
  that is not a regular file (a device node, a FIFO, a symbolic link, a folder).
- :func:`log_record` / :func:`check_logs` / :func:`truncate_logs`: the sizes and SHA-256 of a run's
  append-only logs at checkpoint time, checked on resume. A log shorter than recorded, missing, or
  whose recorded prefix changed is an error naming the file, never a silent repair; a log that is
  longer (rows written after the checkpoint) is cut back to the recorded size by the caller.
- :func:`clean_stale_temps` removes the ``*.tmp`` files that killed atomic writes leave behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import socket
import stat
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

from mate.config import TrainingError
from mate.errors import MateIOError

__all__ = [
    "LOCK_NAME",
    "TMP_SUFFIX",
    "RunLock",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_logs",
    "check_writable_folder",
    "clean_stale_temps",
    "log_record",
    "truncate_logs",
]

LOCK_NAME = ".lock"
"""The lock file of a run folder."""
TMP_SUFFIX = ".tmp"
"""Suffix of the temporary files of atomic writes (``<name>.<random>.tmp``)."""
_CHUNK = 1 << 20
_SHA256 = re.compile(r"[0-9a-f]{64}")


def _reason(err: OSError) -> str:
    return err.strerror or str(err)


def _io_error(message: str, err: OSError) -> MateIOError:
    out = MateIOError(message)
    out.errno = err.errno
    return out


# ---------------------------------------------------------------------------------------------
# folders and locks


def check_writable_folder(folder: str | Path, what: str = "run folder") -> Path:
    """`folder` as a Path after checking that it is (or can become) a writable folder.

    Creates it (with its parents) when missing. A path that is a file, a folder that cannot be
    created or written to: a `TrainingError` saying which and why.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise TrainingError(f"{what} {folder} is not a folder; choose a folder path")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise TrainingError(f"{what} {folder} is not a folder (a file is in its path); choose a folder path") from None
    except NotADirectoryError:
        raise TrainingError(f"{what} {folder}: a part of the path is a file, not a folder") from None
    except OSError as err:
        raise TrainingError(f"cannot create {what} {folder}: {_reason(err)}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise TrainingError(f"{what} {folder} is not writable; choose a folder you can write to")
    return folder


def _read_holder(fd: int) -> str:
    try:
        raw = os.pread(fd, 4096, 0)
        info = json.loads(raw.decode("utf-8"))
        pid = int(info["pid"])
        host = str(info.get("host", ""))
    except (OSError, ValueError, KeyError, TypeError):
        return "pid unknown"
    here = socket.gethostname()
    return f"pid {pid}" + (f" on {host}" if host and host != here else "")


class RunLock:
    """Exclusive lock of a run folder (or grid folder), as a context manager.

    ``with RunLock(run_dir): ...`` creates the folder if needed, takes a non-blocking exclusive
    ``flock`` on ``run_dir/.lock`` and writes the holder's pid and host into it. Locks of
    separate ``RunLock`` objects exclude each other also within one process. Raises
    `TrainingError` when another process holds the lock, or when the folder is not a writable
    folder.
    """

    def __init__(self, folder: str | Path, *, what: str = "run folder", name: str = LOCK_NAME):
        self.folder = Path(folder)
        self.what = what
        self.path = self.folder / name
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> RunLock:
        import fcntl

        if self._fd is not None:
            raise TrainingError(f"{self.what} {self.folder} is already locked by this RunLock")
        check_writable_folder(self.folder, self.what)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o644)
        except OSError as err:
            raise TrainingError(f"cannot create the lock file {self.path} of {self.what} {self.folder}: {_reason(err)}") from None
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise TrainingError(f"lock file {self.path} is not a regular file; remove it")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise TrainingError(
                    f"{self.what} {self.folder} is in use by another process ({_read_holder(fd)}); "
                    "wait for it to finish or stop it, or use another folder"
                ) from None
            except OSError as err:
                raise TrainingError(f"cannot lock {self.what} {self.folder}: {_reason(err)}") from None
            info = json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode() + b"\n"
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, info, 0)
            except OSError:
                pass  # the lock is what matters; the pid is only for the message of a second writer
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd
        return self

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        import fcntl

        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.release()

    def __del__(self) -> None:  # a lock object dropped without release: free the descriptor
        try:
            self.release()
        except Exception:
            pass


# ---------------------------------------------------------------------------------------------
# atomic writes


def _check_replaceable(path: Path) -> None:
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as err:
        raise _io_error(f"cannot write {path}: {_reason(err)}", err) from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "a symbolic link" if stat.S_ISLNK(st.st_mode) else "not a regular file"
        raise MateIOError(f"refusing to replace {path}: it is {kind}; choose a path to a regular file")


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return  # some file systems cannot open folders; the rename itself is still atomic
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes | bytearray | memoryview, *, mode: int | None = None) -> Path:
    """Write `data` to `path` atomically: temp file in the same folder, fsync, rename, fsync folder.

    An existing target keeps its permission bits (`mode` overrides; new files get 0o644). Refuses
    to replace anything that is not a regular file. On any failure (disk full, permission, a
    signal) the temporary file is removed and the old file, if any, is untouched; the error is a
    `MateIOError` naming the path.
    """
    path = Path(path)
    _check_replaceable(path)
    if mode is None:
        try:
            mode = stat.S_IMODE(os.stat(path).st_mode)
        except OSError:
            mode = 0o644
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=path.name + ".", suffix=TMP_SUFFIX, dir=path.parent)
    except FileNotFoundError as err:
        raise _io_error(f"cannot write {path}: its folder {path.parent} does not exist", err) from None
    except OSError as err:
        raise _io_error(f"cannot write {path}: {_reason(err)}", err) from None
    tmp = Path(tmp_name)
    try:
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fchmod(f.fileno(), mode)
                os.fsync(f.fileno())
            _check_replaceable(path)  # again: the target may have changed while we wrote
            os.replace(tmp, path)
        except MateIOError:
            raise
        except OSError as err:
            raise _io_error(f"cannot write {path}: {_reason(err)}", err) from None
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    _fsync_folder(path.parent)
    return path


def atomic_write_text(path: str | Path, text: str, *, encoding: str = "utf-8", mode: int | None = None) -> Path:
    """:func:`atomic_write_bytes` of `text` encoded with `encoding`."""
    return atomic_write_bytes(path, text.encode(encoding), mode=mode)


def clean_stale_temps(folder: str | Path) -> list[Path]:
    """Remove the ``*.tmp`` regular files directly in `folder` (left by killed atomic writes).

    Call it only while holding the folder's :class:`RunLock`: a concurrent writer's temporary
    file would be removed too. Returns the removed paths; a missing folder removes nothing.
    """
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except FileNotFoundError:
        return removed
    except OSError as err:
        raise _io_error(f"cannot list {folder}: {_reason(err)}", err) from None
    for entry in entries:
        if entry.name.endswith(TMP_SUFFIX) and entry.is_file(follow_symlinks=False):
            try:
                os.unlink(entry.path)
            except FileNotFoundError:
                continue
            except OSError as err:
                raise _io_error(f"cannot remove the stale temporary file {entry.path}: {_reason(err)}", err) from None
            removed.append(Path(entry.path))
    return removed


# ---------------------------------------------------------------------------------------------
# log records


def _hash_prefix(path: Path, size: int) -> tuple[int, str]:
    """(file size, SHA-256 of its first `size` bytes); fewer bytes than `size`: hash of all."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        total = os.fstat(f.fileno()).st_size
        left = size
        while left > 0:
            chunk = f.read(min(_CHUNK, left))
            if not chunk:
                break
            h.update(chunk)
            left -= len(chunk)
    return total, h.hexdigest()


def _log_path(run_dir: Path, name: str) -> Path:
    if not name or Path(name).name != name or name in (".", ".."):
        raise TrainingError(f"log name {name!r} is not a plain file name")
    return run_dir / name


def log_record(run_dir: str | Path, names: Iterable[str]) -> dict[str, dict[str, Any]]:
    """Sizes and SHA-256 of the run's log files, to store in a checkpoint.

    Returns ``{"sizes": {name: bytes}, "sha256": {name: hex}}`` (plain JSON data). Flush the
    open log files first. A missing log is a `TrainingError`: the run should have created it.
    """
    run_dir = Path(run_dir)
    out: dict[str, dict[str, Any]] = {"sizes": {}, "sha256": {}}
    for name in names:
        path = _log_path(run_dir, name)
        try:
            if not stat.S_ISREG(os.stat(path).st_mode):
                raise TrainingError(f"log {path} is not a regular file")
            size, digest = _hash_prefix(path, 1 << 62)
        except FileNotFoundError:
            raise TrainingError(f"log {path} is missing; it was deleted while the run was writing it") from None
        except OSError as err:
            raise TrainingError(f"cannot read log {path}: {_reason(err)}") from None
        out["sizes"][name], out["sha256"][name] = size, digest
    return out


def _names(record: Mapping[str, Any], names: Iterable[str] | None) -> list[str]:
    if names is not None:
        return list(names)
    sizes = record.get("sizes") if isinstance(record, Mapping) else None
    return list(sizes) if isinstance(sizes, Mapping) else []


def _recorded(record: Mapping[str, Any], name: str, where: Path) -> tuple[int, str]:
    sizes = record.get("sizes") if isinstance(record, Mapping) else None
    hashes = record.get("sha256") if isinstance(record, Mapping) else None
    if not isinstance(sizes, Mapping) or not isinstance(hashes, Mapping) or name not in sizes:
        raise TrainingError(f"the checkpoint of {where} records nothing for log {name}; the checkpoint is not from this run layout")
    size, digest = sizes.get(name), hashes.get(name)
    if isinstance(size, bool) or not isinstance(size, int) or size < 0 or not isinstance(digest, str) or not _SHA256.fullmatch(digest):
        raise TrainingError(f"the checkpoint of {where} holds a malformed record for log {name}: size {size!r}, sha256 {digest!r}")
    return size, digest


def check_logs(run_dir: str | Path, record: Mapping[str, Any], names: Iterable[str] | None = None) -> dict[str, int]:
    """Check the run's logs against a :func:`log_record` taken at checkpoint time.

    Raises `TrainingError` naming the file when a log is missing, shorter than recorded, or its
    first `size` bytes hash differently: the run folder was edited or damaged, and resuming
    would silently lose or corrupt rows. Returns ``{name: bytes beyond the record}`` (0 when the
    file is exactly as recorded); the caller cuts longer logs back (:func:`truncate_logs`).
    `names` defaults to every log in the record.
    """
    run_dir = Path(run_dir)
    names = _names(record, names)
    extra: dict[str, int] = {}
    for name in names:
        size, digest = _recorded(record, name, run_dir)
        path = _log_path(run_dir, name)
        hint = "restore the folder from a backup, or start a new run in another folder"
        try:
            if not stat.S_ISREG(os.stat(path).st_mode):
                raise TrainingError(f"log {path} is not a regular file; {hint}")
            total, got = _hash_prefix(path, size)
        except FileNotFoundError:
            raise TrainingError(f"log {path} is missing (the checkpoint recorded {size} bytes); {hint}") from None
        except OSError as err:
            raise TrainingError(f"cannot read log {path}: {_reason(err)}") from None
        if total < size:
            raise TrainingError(f"log {path} is shorter ({total} bytes) than the checkpoint recorded ({size} bytes); {hint}")
        if got != digest:
            raise TrainingError(f"log {path} differs from what the checkpoint recorded (its first {size} bytes changed); {hint}")
        extra[name] = total - size
    return extra


def truncate_logs(run_dir: str | Path, record: Mapping[str, Any], names: Iterable[str] | None = None) -> None:
    """Cut each log back to its recorded size (after :func:`check_logs` passed) and fsync it."""
    run_dir = Path(run_dir)
    for name in _names(record, names):
        size, _ = _recorded(record, name, run_dir)
        path = _log_path(run_dir, name)
        try:
            with open(path, "r+b") as f:
                if os.fstat(f.fileno()).st_size < size:
                    raise TrainingError(f"log {path} is shorter than the checkpoint recorded; run check_logs first")
                f.truncate(size)
                f.flush()
                os.fsync(f.fileno())
        except OSError as err:
            raise TrainingError(f"cannot cut log {path} back to {size} bytes: {_reason(err)}") from None
