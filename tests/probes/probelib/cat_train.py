"""`train-interrupt`: `mate train` on a small task of every family (lbf-8x8-2p-2f,
mpe-navigation-pen1, bpush-small-2ag, rware-tiny-2ag) with maa2c and mix-mate, stopped by
SIGINT, SIGTERM or SIGKILL at a chosen moment, resumed with the command the stop message names
(`mate train --resume DIR` after a SIGKILL), and compared with an uninterrupted run of the same
config in every file (compare.py). Moments, each detected by watching the run folder:

- `before-ckpt`: training has logged metrics, no checkpoint yet;
- `after-eval`: the first periodic evaluation is in eval.csv;
- `after-ckpt`: the first periodic checkpoint has just appeared;
- `final-eval`: the last update is logged, the final evaluation (many episodes) runs; SIGINT /
  SIGTERM must end with 130 / 143 and a message, the run complete (summary.json, finished
  checkpoint); SIGKILL must resume into the same final evaluation;
- `post-final`: a finished run whose summary.json was deleted (a kill between the finished
  checkpoint and the summary), resumed.

SIGINT / SIGTERM must exit 130 / 143 with a plain `mate: ...` line (no `mate: error:`) naming a
command that parses and works. Any difference from the uninterrupted run, a refused resume, a
swallowed signal or a wrong exit code is 'wrong'.
"""

from __future__ import annotations

import os
import random
import re
import shlex
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from probelib import core
from probelib.compare import compare_runs
from probelib.core import MATE, Case, Result, Work

TASKS = ["lbf-8x8-2p-2f", "mpe-navigation-pen1", "bpush-small-2ag", "rware-tiny-2ag"]
ALGOS = ["maa2c", "mix-mate"]
SIGNALS = {"INT": signal.SIGINT, "TERM": signal.SIGTERM, "KILL": signal.SIGKILL}
FINAL_EVAL_EPISODES = {"lbf-8x8-2p-2f": 1500, "mpe-navigation-pen1": 2500, "bpush-small-2ag": 1500, "rware-tiny-2ag": 150}


def _steps(algo: str) -> int:
    return 4000 if algo == "maa2c" else 2000


def config_args(task: str, algo: str, kind: str) -> list[str]:
    s = _steps(algo)
    common = ["--task", task, "--algorithm", algo, "--steps", str(s), "--seed", "3", "--log-interval", "500", "--save-seconds", "0"]
    common += ["--no-tensorboard", "--no-progress", "--probe-episodes", "8"]
    if kind == "A":  # periodic evaluations and checkpoints
        return [*common, "--eval-interval", str(s // 3), "--save-interval", str(s // 2), "--eval-episodes", "4"]
    # F: one long final evaluation, no periodic checkpoint
    return [*common, "--eval-interval", "0", "--save-interval", "0", "--eval-episodes", str(FINAL_EVAL_EPISODES[task])]


def baseline(work: Work, task: str, algo: str, kind: str) -> Path:
    return core.train_run(work, f"train-base-{task}-{algo}-{kind}", config_args(task, algo, kind))


def _rows(path: Path) -> list[str]:
    try:
        return path.read_text().splitlines()[1:]
    except OSError:
        return []


def _moment_reached(run_dir: Path, moment: str, steps: int) -> bool:
    if moment == "before-ckpt":
        return len(_rows(run_dir / "metrics.csv")) > 0 and not (run_dir / "checkpoint.pt").exists()
    if moment == "after-eval":
        return len(_rows(run_dir / "eval.csv")) >= 2
    if moment == "after-ckpt":
        return (run_dir / "checkpoint.pt").exists()
    if moment == "final-eval":
        return any(r.startswith(f"{steps},") for r in _rows(run_dir / "metrics.csv"))
    raise ValueError(moment)


def interrupt_when(run_dir: Path, moment: str, steps: int, sig: int, note: list[str]) -> Callable[[subprocess.Popen], None]:
    def watcher(p: subprocess.Popen) -> None:
        start = time.monotonic()
        while p.poll() is None and time.monotonic() - start < 300:
            if _moment_reached(run_dir, moment, steps):
                had_ckpt = (run_dir / "checkpoint.pt").exists()
                evals = len(_rows(run_dir / "eval.csv"))
                try:
                    os.kill(p.pid, sig)
                except ProcessLookupError:
                    note.append("process ended before the signal")
                    return
                note.append(
                    f"signal sent at {time.monotonic() - start:.1f}s (checkpoint {'present' if had_ckpt else 'absent'}, {evals} eval rows)"
                )
                return
            time.sleep(0.01)
        note.append("moment never reached")

    return watcher


_CONTINUE = re.compile(r"continue with `([^`]+)`")


def check_stop(p: core.Proc, sig_name: str, *, completed: bool) -> tuple[str | None, list[str] | None]:
    """The problem with a SIGINT/SIGTERM stop (None: fine) and the command it names."""
    want = 128 + SIGNALS[sig_name]
    if p.timed_out:
        return f"no exit within {p.wall:.0f} s after the signal", None
    crash = core.crash_text(p.text)
    if crash:
        return f"traceback on the stop: {crash}", None
    if p.rc != want:
        return f"exit code {p.rc}, expected {want} (SIG{sig_name}); {p.tail(200)}", None
    if "mate: error:" in p.err:
        return f"the stop message is an error line: {p.tail(200)}", None
    lines = [x for x in p.err.splitlines() if x.startswith("mate: ")]
    if not lines:
        return f"no 'mate: ...' message on stderr: {p.tail(200)}", None
    if completed:
        if _CONTINUE.search(p.err):
            return f"a completed run names a command to continue: {lines[-1][:200]}", None
        return None, None
    m = _CONTINUE.search(p.err)
    if not m:
        return f"the stop message names no command to continue: {lines[-1][:200]}", None
    try:
        argv = shlex.split(m.group(1))
    except ValueError as err:
        return f"the named command does not parse ({err}): {m.group(1)}", None
    if argv[:3] != ["mate", "train", "--resume"] or len(argv) != 4:
        return f"the named command is not `mate train --resume DIR`: {m.group(1)}", None
    return None, argv


def _resume(argv: list[str], cwd: Path) -> core.Proc:
    return core.run([MATE, *argv[1:]], cwd=cwd, timeout=300)


def _case(work: Work, task: str, algo: str, moment: str, sig_name: str | None) -> Callable[[Case], Result]:
    def go(case: Case) -> Result:
        kind = "F" if moment == "final-eval" else "A"
        base = baseline(work, task, algo, kind)
        d = work.case_dir(case.id)
        try:
            run_dir = d / "run"
            detail: list[str] = []
            if moment == "post-final":
                core.copy_tree(base, run_dir)
                (run_dir / "summary.json").unlink()
                argv = ["mate", "train", "--resume", str(run_dir)]
            else:
                sig = SIGNALS[sig_name or "INT"]
                note: list[str] = []
                p = core.run(
                    [MATE, "train", *config_args(task, algo, kind), "--run-dir", str(run_dir)],
                    cwd=d,
                    timeout=300,
                    on_start=interrupt_when(run_dir, moment, _steps(algo), sig, note),
                )
                detail.append("; ".join(note))
                if "moment never reached" in note or "process ended before the signal" in note:
                    return Result("harness", f"the moment was not caught: {note}; exit {p.rc}")
                if sig_name == "KILL":
                    if p.rc != -signal.SIGKILL:
                        return Result("crash" if core.crash_text(p.text) else "wrong", f"after SIGKILL: exit {p.rc}; {p.tail(200)}")
                    argv = ["mate", "train", "--resume", str(run_dir)]
                else:
                    problem, named = check_stop(p, sig_name or "INT", completed=moment == "final-eval")
                    if problem:
                        return Result("crash" if "traceback" in problem or "no exit" in problem else "wrong", problem)
                    detail.append(f"stopped with exit {p.rc}: {p.err.strip().splitlines()[-1][:160]}")
                    if moment == "final-eval":
                        if not (run_dir / "summary.json").exists():
                            return Result("wrong", f"signal in the final evaluation: exit {p.rc} but no summary.json (run not complete)")
                        argv = ["mate", "train", "--resume", str(run_dir)]
                    else:
                        assert named is not None
                        argv = named
            r = _resume(argv, d)
            if r.timed_out or core.crash_text(r.text) or (r.rc or 0) < 0:
                return Result("crash", f"resume `{shlex.join(argv)}`: {core.classify(r, 'ok').detail}")
            if r.rc != 0:
                return Result("wrong", f"resume `{shlex.join(argv)}` refused (exit {r.rc}): {r.tail(240)}")
            diffs = compare_runs(base, run_dir)
            if diffs:
                return Result("wrong", f"resumed run differs from the uninterrupted one: {'; '.join(diffs)[:500]} [{'; '.join(detail)}]")
            return Result("accepted", f"identical to the uninterrupted run [{'; '.join(detail)[:300]}]")
        finally:
            work.done(d)

    return go


def plan(rng: random.Random) -> list[tuple[str, str, str, str | None]]:
    """(task, algo, moment, signal): one signal moment per task x algorithm and two more (a
    seeded rotation covering all 9 moment x signal pairs), a final-evaluation stop and a lost
    summary per task."""
    pairs = [(m, s) for m in ("before-ckpt", "after-eval", "after-ckpt") for s in ("INT", "TERM", "KILL")]
    rng.shuffle(pairs)
    pairs.append(pairs[0])
    combos = [(t, a) for t in TASKS for a in ALGOS]
    combos += combos[:2]
    out: list[tuple[str, str, str, str | None]] = [(t, a, m, s) for (t, a), (m, s) in zip(combos, pairs, strict=True)]
    final_sigs = ["INT", "TERM", "KILL", "INT"]
    for j, task in enumerate(TASKS):
        out.append((task, ALGOS[j % 2], "final-eval", final_sigs[j]))
        out.append((task, ALGOS[(j + 1) % 2], "post-final", None))
    return out


def cases(work: Work, rng: random.Random) -> list[Case]:
    out = []
    for task, algo, moment, sig in plan(rng):
        cid = f"{task}:{algo}:{moment}:{sig or 'none'}"
        kind = "F" if moment == "final-eval" else "A"
        cmd = f"mate train {' '.join(config_args(task, algo, kind))} --run-dir RUN; " + (
            "rm RUN/summary.json; mate train --resume RUN" if moment == "post-final" else f"kill -{sig} at {moment}; <the named command>"
        )
        exp = "resumed run equal to the uninterrupted one in every file"
        out.append(Case(cid, "train-interrupt", cmd, exp, _case(work, task, algo, moment, sig), 30 if algo == "mix-mate" else 20))
    return out
