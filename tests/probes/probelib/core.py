"""The probe harness's machinery: cases, running a command under a timeout, classifying what
happened, watching folders for loss, and the shared fixtures (a tiny trained run, its bundle).

Outcomes (the four columns of the table):

- ``clean``: a typed error (a ``mate: error:`` / ``mate-rt: error:`` line, a clap usage error,
  or a `MateError` subclass in the Python API), a non-zero exit, nothing lost;
- ``accepted``: the case succeeded as it should (valid input, or a recovery that restored
  everything);
- ``crash``: a Python traceback, a Rust panic, death by a signal the probe did not send, an
  untyped failure, or a hang (the timeout ran out);
- ``wrong``: silently wrong or lost: an invalid input accepted, a valid one refused, a file that
  existed before and is gone or changed, a file created outside the case's folder, a resumed run
  that differs from the uninterrupted one, too much memory for a file that fails its hash.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[3]
VENV = REPO / ".venv"
PY = str(VENV / "bin" / "python")
MATE = str(VENV / "bin" / "mate")
MATE_RT = str(REPO / "target" / "release" / "mate-rt")

OUTCOMES = ("clean", "accepted", "crash", "wrong")
COLUMN_TITLES = {
    "clean": "clean errors",
    "accepted": "accepted",
    "crash": "panics/tracebacks/hangs",
    "wrong": "silently wrong or lost",
}

_TYPED = re.compile(r"^(mate: error: |mate-rt: error: |error: )", re.MULTILINE)
_CRASH_MARKERS = ("Traceback (most recent call last)", "panicked at", "thread 'main' panicked", "Fatal Python error", "core dumped")


def ort_dylib() -> str:
    found = sorted((VENV / "lib").glob("python3*/site-packages/onnxruntime/capi/libonnxruntime.so*"))
    return str(found[0]) if found else ""


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        {
            "VIRTUAL_ENV": str(VENV),
            "PATH": f"{VENV / 'bin'}:{env.get('PATH', '/usr/bin:/bin')}",
            "ORT_DYLIB_PATH": ort_dylib(),
            "PYTHONUNBUFFERED": "1",
            "OMP_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1",
            "PYTHONDONTWRITEBYTECODE": "1",
            "RUST_BACKTRACE": "0",
        }
    )
    env.pop("PYTHONPATH", None)
    if extra:
        env.update(extra)
    return env


# ---------------------------------------------------------------------------------------------
# cases and results


@dataclasses.dataclass
class Result:
    outcome: str
    detail: str = ""


@dataclasses.dataclass
class Case:
    """One probe: `run(case)` executes it and returns a Result."""

    id: str
    category: str
    command: str
    expected: str
    run: Callable[[Case], Result]
    weight: float = 1.0
    """rough cost in seconds (for ordering: expensive cases first)"""
    serial: bool = False
    """run alone (a case that measures memory or fills a disk)"""


# ---------------------------------------------------------------------------------------------
# running a command


@dataclasses.dataclass
class Proc:
    argv: list[str]
    rc: int | None
    out: str
    err: str
    wall: float
    timed_out: bool
    maxrss_kb: int = 0
    cpu: float = 0.0
    """user + system CPU seconds of the child (killed on timeout: what it used until then)"""

    @property
    def text(self) -> str:
        return self.err + "\n" + self.out

    def tail(self, n: int = 300) -> str:
        t = " | ".join(line.strip() for line in self.text.strip().splitlines() if line.strip())
        return t[-n:]


def _decode(b: bytes) -> str:
    return b.decode("utf-8", "replace")


def run(
    argv: list[str | bytes],
    *,
    cwd: str | Path | None = None,
    timeout: float = 60.0,
    env: dict[str, str] | None = None,
    stdin: Any = subprocess.DEVNULL,
    on_start: Callable[[subprocess.Popen], None] | None = None,
    limits: dict[str, int] | None = None,
) -> Proc:
    """Run `argv` in its own session; kill the whole group on timeout. `on_start(popen)` runs in
    a thread beside the child (used to send signals at chosen moments). Peak RSS from wait4.
    `limits`: resource limits set by prlimit(1) before it execs the command (e.g. {"as": bytes,
    "nofile": n}); a preexec_fn would not be safe here, the harness runs cases in threads."""
    if limits:
        argv = ["prlimit", *(f"--{k}={v}:{v}" for k, v in limits.items()), "--", *argv]
    with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe:
        start = time.monotonic()
        p = subprocess.Popen(
            argv,  # type: ignore[arg-type]
            cwd=cwd,
            env=env or child_env(),
            stdin=stdin,
            stdout=fo,
            stderr=fe,
            start_new_session=True,
        )
        helper = None
        if on_start is not None:
            helper = threading.Thread(target=on_start, args=(p,), daemon=True)
            helper.start()
        timed_out, rc, rss, cpu = False, None, 0, 0.0
        while True:
            pid, status, usage = os.wait4(p.pid, os.WNOHANG)
            if pid == p.pid:
                rc = os.waitstatus_to_exitcode(status)
                rss, cpu = usage.ru_maxrss, usage.ru_utime + usage.ru_stime
                p.returncode = rc
                break
            if time.monotonic() - start > timeout:
                timed_out = True
                _kill_group(p.pid)
                _, status, usage = os.wait4(p.pid, 0)
                rc = os.waitstatus_to_exitcode(status)
                rss, cpu = usage.ru_maxrss, usage.ru_utime + usage.ru_stime
                p.returncode = rc
                break
            time.sleep(0.02)
        wall = time.monotonic() - start
        _kill_group(p.pid)  # leftovers of the session (grid workers), if any
        if helper is not None:
            helper.join(timeout=5)
        fo.seek(0)
        fe.seek(0)
        out, err = _decode(fo.read()[-200_000:]), _decode(fe.read()[-200_000:])
    return Proc([a if isinstance(a, str) else repr(a) for a in argv], rc, out, err, wall, timed_out, rss, cpu)


def _kill_group(pgid: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signal.SIGKILL)


def crash_text(text: str) -> str | None:
    for marker in _CRASH_MARKERS:
        if marker in text:
            i = text.find(marker)
            lines = [line.strip() for line in text[i:].splitlines() if line.strip()]
            return f"{marker}: ... {lines[-1][:240] if lines else ''}"
    return None


def typed_error_line(text: str) -> str | None:
    m = _TYPED.search(text)
    if m is None:
        return None
    return text[m.start() :].splitlines()[0][:240]


def classify(p: Proc, expected: str) -> Result:
    """What a command's run was, by its exit code and output. `expected`: 'error' (an invalid
    input: must be refused), 'ok' (must succeed) or 'any' (either is right)."""
    if p.timed_out:
        return Result("crash", f"hang: no exit within {p.wall:.0f} s; {p.tail(200)}")
    crash = crash_text(p.text)
    if crash:
        return Result("crash", crash)
    if p.rc is not None and p.rc < 0:
        return Result("crash", f"killed by {signal.Signals(-p.rc).name}; {p.tail(200)}")
    if p.rc == 0:
        if expected == "error":
            return Result("wrong", f"invalid input accepted (exit 0): {p.tail(200)}")
        return Result("accepted", p.tail(160))
    line = typed_error_line(p.text)
    if line is None:
        return Result("crash", f"untyped failure, exit {p.rc}: {p.tail(240)}")
    if expected == "ok":
        return Result("wrong", f"valid input refused (exit {p.rc}): {line}")
    return Result("clean", f"exit {p.rc}: {line}")


# ---------------------------------------------------------------------------------------------
# watching folders for loss


def tree_state(root: Path, hashes: bool = True) -> dict[str, tuple]:
    """path -> (kind, size, sha256 or mtime) of everything under `root` (links not followed)."""
    out: dict[str, tuple] = {}
    root = Path(root)
    if not os.path.lexists(root):
        return out
    if root.is_symlink() or not root.is_dir():
        return {".": _entry(root, hashes)}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            out[str(p.relative_to(root))] = _entry(p, hashes)
    return out


def _entry(p: Path, hashes: bool) -> tuple:
    st = p.lstat()
    import stat as st_mod

    if st_mod.S_ISLNK(st.st_mode):
        return ("link", os.readlink(p))
    if st_mod.S_ISDIR(st.st_mode):
        return ("dir",)
    if st_mod.S_ISREG(st.st_mode):
        if hashes and st.st_size < 64 << 20:
            return ("file", st.st_size, hashlib.sha256(p.read_bytes()).hexdigest())
        return ("file", st.st_size, st.st_mtime_ns)
    return ("other", st.st_mode)


def listing(folder: Path) -> set[str]:
    try:
        return set(os.listdir(folder))
    except OSError:
        return set()


def lost_or_changed(before: dict[str, tuple], after: dict[str, tuple], *, allow_new: bool = True) -> str | None:
    gone = sorted(set(before) - set(after))
    changed = sorted(k for k in before if k in after and before[k] != after[k])
    new = sorted(set(after) - set(before))
    if gone or changed or (new and not allow_new):
        parts = []
        if gone:
            parts.append(f"gone: {gone[:5]}")
        if changed:
            parts.append(f"changed: {changed[:5]}")
        if new and not allow_new:
            parts.append(f"new: {new[:5]}")
        return "; ".join(parts)
    return None


class Watch:
    """Snapshots of protected trees (must not change) and of outside folders (must get no new
    entry), compared after a case."""

    def __init__(self, protected: Iterable[Path] = (), outside: Iterable[Path] = (), ignore: Iterable[str] = ()):
        self.ignore = set(ignore)
        self.protected = {Path(p): self._state(Path(p)) for p in protected}
        self.outside = {Path(p): listing(Path(p)) for p in outside}

    outside_is_output = False
    """True where an outside folder is the output folder the command was given (/etc as --out):
    new entries there are its outputs, not an escape; `remove_new` still clears them."""

    def check(self) -> str | None:
        for p, before in self.protected.items():
            diff = lost_or_changed(before, self._state(p))
            if diff:
                return f"{p}: {diff}"
        if self.outside_is_output:
            return None
        for p, before in self.outside.items():
            new = listing(p) - before
            if new:
                return f"new files outside the case folder in {p}: {sorted(new)[:5]}"
        return None

    def _state(self, p: Path) -> dict[str, tuple]:
        return {k: v for k, v in tree_state(p).items() if k not in self.ignore}

    def remove_new(self) -> list[str]:
        """Remove what a case created in an outside folder (after reporting it)."""
        removed = []
        for p, before in self.outside.items():
            for name in sorted(listing(p) - before):
                target = p / name
                removed.append(str(target))
                if target.is_dir() and not target.is_symlink():
                    shutil.rmtree(target, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        target.unlink()
        return removed


def with_watch(res: Result, watch: Watch) -> Result:
    loss = watch.check()
    if loss:
        return Result("wrong", f"lost/changed: {loss}; the command said: {res.detail[:200]}")
    return res


# ---------------------------------------------------------------------------------------------
# work folders and fixtures


class Work:
    """The harness's scratch root: one folder per case under it, and shared fixtures."""

    def __init__(self, root: Path | None, keep: bool, reuse_fixtures: bool = False):
        self.root = Path(root) if root else Path(tempfile.mkdtemp(prefix="mate-probe-"))
        self.root.mkdir(parents=True, exist_ok=True)
        self.keep = keep
        self.reuse_fixtures = reuse_fixtures
        self._lock = threading.Lock()
        self._fixtures: dict[str, Any] = {}
        self._fixture_locks: dict[str, threading.Lock] = {}

    def case_dir(self, case_id: str) -> Path:
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", case_id)[:120]
        d = self.root / "cases" / safe
        if d.exists():
            shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
        return d

    def done(self, d: Path) -> None:
        if not self.keep:
            _rmtree_force(d)

    def fixture(self, name: str, build: Callable[[Path], Any]) -> Any:
        """Build a fixture once (thread-safe); `build(folder)` returns its value."""
        with self._lock:
            lock = self._fixture_locks.setdefault(name, threading.Lock())
        with lock:
            if name not in self._fixtures:
                folder = self.root / "fixtures" / name
                marker = folder / ".fixture-path"
                if self.reuse_fixtures and marker.exists():
                    self._fixtures[name] = Path(marker.read_text())
                    return self._fixtures[name]
                if folder.exists():
                    shutil.rmtree(folder)
                folder.mkdir(parents=True)
                value = build(folder)
                if isinstance(value, Path):
                    marker.write_text(str(value))
                self._fixtures[name] = value
            return self._fixtures[name]


def _rmtree_force(d: Path) -> None:
    def onerror(func: Any, path: str, exc: Any) -> None:  # noqa: ARG001
        try:
            os.chmod(os.path.dirname(path), 0o755)
            os.chmod(path, 0o755)
            func(path)
        except OSError:
            pass

    shutil.rmtree(d, onerror=onerror)


class FixtureError(RuntimeError):
    pass


def train_run(work: Work, name: str, args: list[str]) -> Path:
    """A finished tiny training run, built once."""

    def build(folder: Path) -> Path:
        run_dir = folder / "run"
        p = run([MATE, "train", *args, "--run-dir", str(run_dir), "--no-progress"], cwd=folder, timeout=600)
        if p.rc != 0:
            raise FixtureError(f"fixture {name}: mate train failed: {p.tail(600)}")
        return run_dir

    return work.fixture(name, build)


def export_bundle(work: Work, name: str, run_dir: Path) -> Path:
    def build(folder: Path) -> Path:
        out = folder / "bundle"
        p = run([MATE, "export", str(run_dir), "--out", str(out)], cwd=folder, timeout=600)
        if p.rc != 0:
            raise FixtureError(f"fixture {name}: mate export failed: {p.tail(600)}")
        return out

    return work.fixture(name, build)


def embed_file(work: Work, name: str, bundle: Path, fmt: str = "csv") -> Path:
    def build(folder: Path) -> Path:
        out = folder / f"embed.{fmt}"
        p = run(
            [MATE_RT, "embed", str(bundle), "--episodes", "4", "--greedy", "--backend", "native", "--out", str(out)],
            cwd=folder,
            timeout=300,
        )
        if p.rc != 0:
            raise FixtureError(f"fixture {name}: mate-rt embed failed: {p.tail(600)}")
        return out

    return work.fixture(name, build)


# the fixtures every category shares
MAA2C_ARGS = ["--task", "lbf-8x8-2p-2f", "--algorithm", "maa2c", "--steps", "1000", "--eval-episodes", "2", "--no-tensorboard"]
MIX_ARGS = ["--task", "lbf-8x8-2p-2f", "--algorithm", "mix-mate", "--steps", "1000", "--eval-episodes", "2", "--no-tensorboard"]


def maa2c_run(work: Work) -> Path:
    return train_run(work, "run-maa2c", MAA2C_ARGS)


def mix_run(work: Work) -> Path:
    return train_run(work, "run-mix", MIX_ARGS)


def mix_bundle(work: Work) -> Path:
    return export_bundle(work, "bundle-mix", mix_run(work))


def maa2c_bundle(work: Work) -> Path:
    return export_bundle(work, "bundle-maa2c", maa2c_run(work))


def copy_tree(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, symlinks=True)
    return dst


def make_fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def sparse_file(path: Path, size: int) -> Path:
    with open(path, "wb") as f:
        f.truncate(size)
    return path


def shell_quote(argv: Iterable[str | bytes]) -> str:
    import shlex

    return " ".join(shlex.quote(a) if isinstance(a, str) else repr(a) for a in argv)


def py_argv(code: str) -> list[str]:
    return [PY, "-c", code]


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)
