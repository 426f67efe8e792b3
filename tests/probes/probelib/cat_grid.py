"""`grid-interrupt`: `mate table1-row` and `mate grid` (LBF row lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop,
methods fine-tune (+ scratch for the grid), tiny --train-steps/--test-steps) stopped by SIGINT,
SIGTERM or SIGKILL during the training phase or the testing phase, then run again with the same
command line (the one the stop message names, for SIGINT/SIGTERM). The rerun must finish, and
every phase's run folder must equal the uninterrupted grid's (compare.py). After a SIGKILL of
the grid its workers must checkpoint and exit on their own (the rerun waits until no run lock
is held, at most 60 s; a worker still running then is 'wrong'). Leftover worker processes are
found by an environment marker and killed by their pid.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import random
import re
import shlex
import signal
import time
from collections.abc import Callable
from pathlib import Path

from probelib import core
from probelib.compare import compare_runs
from probelib.core import MATE, Case, Result, Work

ROW = "lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop"
STEPS = ["--train-steps", "3000", "--test-steps", "3000"]
COMMON = [
    "--no-progress",
    "--no-tensorboard",
    "--eval-episodes",
    "4",
    "--eval-interval",
    "1000",
    "--save-interval",
    "1000",
    "--save-seconds",
    "0",
    "--log-interval",
    "500",
    "--seed",
    "2",
]
SIGNALS = {"INT": signal.SIGINT, "TERM": signal.SIGTERM, "KILL": signal.SIGKILL}
TRAIN_DIR = "train/lbf-8x8-2p-2f/fine-tune/seed2"
TEST_DIR = "test/lbf-8x8-2p-2f--lbf-10x10-2p-2f-coop/fine-tune/seed2"


def command(tool: str, out: Path) -> list[str]:
    if tool == "table1-row":
        return [MATE, "table1-row", "--row", ROW, "--method", "fine-tune", "--out", str(out), *STEPS, *COMMON]
    grid_common = COMMON[:-2]  # the grid takes --seed-list, not --seed
    return [
        MATE,
        "grid",
        "--rows",
        ROW,
        "--methods",
        "fine-tune",
        "scratch",
        "--seed-list",
        "2",
        "--out",
        str(out),
        "--workers",
        "1",
        *STEPS,
        *grid_common,
    ]


def run_dirs(out: Path) -> list[Path]:
    return sorted(p.parent.relative_to(out) for p in out.rglob("config.json"))


def _marker_env(marker: str) -> dict[str, str]:
    return core.child_env({"MATE_PROBE_CASE": marker})


def kill_marked(marker: str) -> list[int]:
    """Kill (by pid) leftover processes this case started: their environment holds the marker."""
    killed = []
    needle = f"MATE_PROBE_CASE={marker}".encode()
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes()
        except OSError:
            continue
        if needle in env.split(b"\0"):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(int(pid), signal.SIGKILL)
                killed.append(int(pid))
    return killed


def marked_alive(marker: str) -> list[int]:
    needle = f"MATE_PROBE_CASE={marker}".encode()
    out = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes()
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        if needle in env.split(b"\0") and ") Z" not in stat:
            out.append(int(pid))
    return out


def locks_held(out: Path) -> list[str]:
    held = []
    for lock in out.rglob(".lock"):
        try:
            fd = os.open(lock, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
        except OSError:
            held.append(str(lock.relative_to(out)))
        finally:
            os.close(fd)
    return held


def baseline(work: Work, tool: str) -> Path:
    def build(folder: Path) -> Path:
        out = folder / "out"
        p = core.run(command(tool, out), cwd=folder, timeout=600)
        if p.rc != 0:
            raise core.FixtureError(f"baseline {tool} failed: {p.tail(600)}")
        return out

    return work.fixture(f"grid-base-{tool}", build)


def _watch(out: Path, phase: str, sig: int, note: list[str]) -> Callable:
    sub = TRAIN_DIR if phase == "train" else TEST_DIR

    def watcher(p: object) -> None:
        start = time.monotonic()
        metrics = out / sub / "metrics.csv"
        while getattr(p, "poll")() is None and time.monotonic() - start < 400:  # noqa: B009
            try:
                rows = metrics.read_text().splitlines()[1:]
            except OSError:
                rows = []
            if rows:
                try:
                    os.kill(getattr(p, "pid"), sig)  # noqa: B009
                except ProcessLookupError:
                    note.append("process ended before the signal")
                    return
                note.append(f"signal sent at {time.monotonic() - start:.1f}s in the {phase} phase ({len(rows)} metrics rows)")
                return
            time.sleep(0.01)
        note.append("moment never reached")

    return watcher


_AGAIN = re.compile(r"running the same command again: `([^`]+)`")


def _case(work: Work, tool: str, phase: str, sig_name: str) -> Callable[[Case], Result]:
    def go(case: Case) -> Result:
        base = baseline(work, tool)
        d = work.case_dir(case.id)
        marker = f"{os.getpid()}-{case.id}"
        try:
            out = d / "out"
            argv = command(tool, out)
            note: list[str] = []
            p = core.run(argv, cwd=d, timeout=400, env=_marker_env(marker), on_start=_watch(out, phase, SIGNALS[sig_name], note))
            if "moment never reached" in note or "process ended before the signal" in note:
                return Result("harness", f"the moment was not caught: {note}; exit {p.rc}: {p.tail(200)}")
            crash = core.crash_text(p.text)
            if crash:
                return Result("crash", f"on the stop: {crash}")
            rerun = argv
            if sig_name == "KILL":
                if p.rc != -signal.SIGKILL:
                    return Result("wrong", f"after SIGKILL: exit {p.rc}")
                # the workers must notice, checkpoint and exit by themselves
                start = time.monotonic()
                while time.monotonic() - start < 60 and (marked_alive(marker) or locks_held(out)):
                    time.sleep(0.2)
                alive, held = marked_alive(marker), locks_held(out)
                if alive or held:
                    kill_marked(marker)
                    return Result("wrong", f"60 s after kill -9 of the {tool}, workers still run (pids {alive}) / locks held {held}")
            else:
                want = 128 + SIGNALS[sig_name]
                if p.timed_out:
                    return Result("crash", f"hang: no exit within {p.wall:.0f} s after SIG{sig_name}")
                if p.rc != want:
                    return Result("wrong", f"exit {p.rc}, expected {want}; {p.tail(240)}")
                if "mate: error:" in p.err:
                    return Result("wrong", f"the stop message is an error line: {p.tail(240)}")
                m = _AGAIN.search(p.err)
                if not m:
                    return Result("wrong", f"the stop message names no command: {p.tail(240)}")
                named = shlex.split(m.group(1))
                if named[0] != "mate" or named[1:] != argv[1:]:
                    return Result("wrong", f"the named command is not the command that ran: {m.group(1)[:300]}")
                rerun = [MATE, *named[1:]]
                kill_marked(marker)
            r = core.run(rerun, cwd=d, timeout=400, env=_marker_env(marker))
            kill_marked(marker)
            if r.timed_out or core.crash_text(r.text):
                return Result("crash", f"rerun: {core.classify(r, 'ok').detail}")
            if r.rc != 0:
                return Result("wrong", f"rerun refused (exit {r.rc}): {r.tail(300)}")
            dirs_base, dirs = run_dirs(base), run_dirs(out)
            if dirs_base != dirs:
                return Result("wrong", f"phases differ: {[str(x) for x in dirs]} vs {[str(x) for x in dirs_base]}")
            diffs = []
            for sub in dirs:
                diffs += [f"{sub}: {x}" for x in compare_runs(base / sub, out / sub, roots=(base, out))]
            if diffs:
                return Result("wrong", f"rerun differs from the uninterrupted {tool}: {'; '.join(diffs)[:600]} [{'; '.join(note)}]")
            return Result("accepted", f"every phase identical [{'; '.join(note)}]")
        finally:
            kill_marked(marker)
            work.done(d)

    return go


def cases(work: Work, rng: random.Random) -> list[Case]:  # noqa: ARG001
    plan = [
        ("grid", "train", "INT"),
        ("grid", "train", "TERM"),
        ("grid", "train", "KILL"),
        ("grid", "test", "INT"),
        ("grid", "test", "KILL"),
        ("table1-row", "train", "TERM"),
        ("table1-row", "train", "KILL"),
        ("table1-row", "test", "INT"),
        ("table1-row", "test", "KILL"),
    ]
    out = []
    for tool, phase, sig in plan:
        cmd = core.shell_quote(command(tool, Path("OUT"))) + f"  # kill -{sig} in the {phase} phase, then the same command again"
        out.append(
            Case(
                f"{tool}:{phase}:{sig}",
                "grid-interrupt",
                cmd,
                "rerun finishes, every phase equal to the uninterrupted run",
                _case(work, tool, phase, sig),
                40,
            )
        )
    return out
