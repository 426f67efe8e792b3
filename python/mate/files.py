"""Safe file writing: an exclusive folder lock, atomic writes, stale temporary files.

A leaf module (it imports nothing of mate but the errors, and not torch): training, the grid,
export, reports and figures all write through it.

- :class:`RunLock` holds an exclusive ``flock`` on ``<folder>/.lock`` while a run (or a grid)
  writes there; a second writer gets a :class:`~mate.config.TrainingError` naming the folder and
  the holder's pid. The kernel drops the lock when its holder exits, even by ``kill -9``, so a
  lock is never stale; the lock file itself is left in place (removing it would let a third
  process lock a fresh inode while a second still waits on the old one).
- :func:`atomic_write_bytes` / :func:`atomic_write_text` write to a temporary file in the same
  folder, fsync it, rename it over the target and fsync the folder, so a reader (or a resumed run
  after a crash) sees the old file or the new one, never a mix. They refuse to replace anything
  that is not a regular file (a device node, a FIFO, a symbolic link, a folder).
- :func:`clean_stale_temps` removes the ``*.tmp`` files that killed atomic writes leave behind.
- :func:`shown_path` and :func:`repo_hint` word errors about a path that is not there: the path
  as given and the absolute path it was read from, and the repository's file a relative path
  meant when the working directory is not the repository root (:data:`REPO_ROOT`).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import socket
import stat
import tempfile
from pathlib import Path
from types import TracebackType

from mate.errors import MateIOError, TrainingError

__all__ = [
    "LOCK_NAME",
    "TMP_SUFFIX",
    "describe_os_error",
    "RunLock",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_writable_folder",
    "clean_stale_temps",
    "REPO_ROOT",
    "shown_path",
    "repo_hint",
]

LOCK_NAME = ".lock"
"""The lock file of a run folder."""
TMP_SUFFIX = ".tmp"
"""Suffix of the temporary files of atomic writes (``<name>.<random>.tmp``)."""
_CHUNK = 1 << 20

MAX_CONFIG_BYTES = 16 << 20
"""The largest config.json or summary.json that mate reads (they are a few KB)."""
MAX_LOG_BYTES = 1 << 30
"""The largest run log (episodes.csv, metrics.csv, ...) that mate reads: a 20M-step run writes
some 20 MB. A larger file is refused before it is read, not loaded into memory."""
MAX_TABLE_BYTES = 1 << 30
"""The largest CSV / JSON-lines input table mate reads (embedding files, comparison tables)."""


def open_capped(path: str | Path, cap: int, what: str, encoding: str | None = None) -> io.TextIOWrapper:
    """`path` opened for reading text (newline=""), once it is known to be a regular file of at
    most `cap` bytes: a FIFO, device or folder (opened without blocking) or a larger file is a
    `MateIOError` (an OSError) naming `what`, before anything is read. A missing file raises
    FileNotFoundError as `open` does."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise MateIOError(f"{path} is not a regular file (a {what} must be one)")
        if st.st_size > cap:
            raise MateIOError(f"{path} is {st.st_size:,} bytes, more than any {what} of mate ({cap:,} bytes); is it the right file?")
        os.set_blocking(fd, True)
        return open(fd, newline="", encoding=encoding, closefd=True)  # noqa: SIM115 (the caller's with block closes it)
    except BaseException:
        os.close(fd)
        raise


def missing_folders(folder: str | Path) -> list[Path]:
    """The folders of `folder`'s path that do not exist yet, deepest first (what a
    `mkdir(parents=True)` of it would create)."""
    out, p = [], Path(folder)
    while not os.path.lexists(p) and p.parent != p:
        out.append(p)
        p = p.parent
    return out


def remove_empty_folders(folders: list[Path]) -> None:
    """Remove `folders` (deepest first, as `missing_folders` gives them) while they are empty: a
    command that failed takes back the output folders it created and left empty."""
    for f in folders:
        try:
            os.rmdir(f)
        except OSError:
            return


def read_text_capped(path: str | Path, cap: int, what: str, encoding: str | None = None) -> str:
    """The text of `path`, read through `open_capped`."""
    with open_capped(path, cap, what, encoding) as f:
        return f.read()


_SHA256 = re.compile(r"[0-9a-f]{64}")


REPO_ROOT = Path(__file__).resolve().parents[2]
"""The source checkout this package is imported from (``python/mate/files.py``, two folders up):
the folder of ``docs/`` and ``models/``. In an installed wheel it is not a checkout, and the files
below it that a command looks for are not there."""


def shown_path(path: str | os.PathLike[str]) -> str:
    """``path`` as given, then the absolute path it resolves to when that reads differently:
    ``models/x (/home/u/models/x)``, so an error shows where the file was looked for."""
    given = os.fspath(path)
    absolute = os.path.abspath(given)
    return given if absolute == given else f"{given} ({absolute})"


def repo_hint(path: str | os.PathLike[str]) -> str:
    """For a relative ``path`` that is not there from the working directory but is from the
    repository root: ``"; relative paths start at the working directory ..., did you mean ...?"``,
    else an empty string (append it to the error)."""
    given = Path(path)
    if given.is_absolute() or os.path.lexists(given):
        return ""
    meant = REPO_ROOT / given
    if Path.cwd().resolve() == REPO_ROOT or not meant.exists():
        return ""
    return f"; relative paths start at the working directory {Path.cwd()}, not the repository: did you mean {meant}?"


def describe_os_error(err: OSError) -> str:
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
        raise TrainingError(f"cannot create {what} {folder}: {describe_os_error(err)}") from None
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


def _same_file(fd: int, path: Path) -> bool:
    """`path` still names the file open as `fd` (not removed, not replaced)."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    own = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)


class RunLock:
    """Exclusive lock of a run folder (or grid folder), as a context manager.

    ``with RunLock(run_dir): ...`` creates the folder if needed, takes a non-blocking exclusive
    ``flock`` on ``run_dir/.lock`` and writes the holder's pid and host into it; releasing it
    removes the file (a folder keeps no lock file after a command that ended normally). Locks of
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
            raise TrainingError(f"cannot create the lock file {self.path} of {self.what} {self.folder}: {describe_os_error(err)}") from None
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
                raise TrainingError(f"cannot lock {self.what} {self.folder}: {describe_os_error(err)}") from None
            if not _same_file(fd, self.path):
                # the holder we waited for removed the file as it released it: a newer lock file
                # may be held by someone else now, so this one locks nothing
                raise TrainingError(f"{self.what} {self.folder} was just released and taken again by another process; try again")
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
            # removed while still held, so no folder is left with a lock file of a finished
            # command (a process that opened this file before the unlink and locks it after
            # sees, by `_same_file`, that it locks nothing)
            with contextlib.suppress(OSError):
                if _same_file(fd, self.path):
                    os.unlink(self.path)
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.release()

    def __del__(self) -> None:  # a lock object dropped without release: free the descriptor
        with contextlib.suppress(Exception):
            self.release()


# ---------------------------------------------------------------------------------------------
# atomic writes


def _check_replaceable(path: Path) -> None:
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as err:
        raise _io_error(f"cannot write {path}: {describe_os_error(err)}", err) from None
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
        raise _io_error(f"cannot write {path}: {describe_os_error(err)}", err) from None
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
            raise _io_error(f"cannot write {path}: {describe_os_error(err)}", err) from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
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
        raise _io_error(f"cannot list {folder}: {describe_os_error(err)}", err) from None
    for entry in entries:
        if entry.name.endswith(TMP_SUFFIX) and entry.is_file(follow_symlinks=False):
            try:
                os.unlink(entry.path)
            except FileNotFoundError:
                continue
            except OSError as err:
                raise _io_error(f"cannot remove the stale temporary file {entry.path}: {describe_os_error(err)}", err) from None
            removed.append(Path(entry.path))
    return removed
