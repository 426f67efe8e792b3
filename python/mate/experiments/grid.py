"""The grid runner behind `mate grid`: Table-1 rows × methods × seeds, as a graph of phases.

Every (row, method, seed) is a training phase (absent for scratch) and a testing phase
(`mate.experiments.protocol.Phase`). A training phase is shared by all rows with that training task, so
the grid is a small dependency graph: testing phases wait for the training run they load. The
graph runs on one of two backends, both feeding one shared output folder:

- `local` (default): a process pool (`spawn`) of `workers` processes on this machine;
- `ray`: each phase a Ray task with its own CPU reservation (`cpus_per_run`), on the cluster at
  `ray_address` (`auto` joins a running one; `local` starts a private instance).

Resumable: a phase whose folder holds `summary.json` is skipped (after checking that it was run
with the settings asked for now), one interrupted after a checkpoint resumes from it, and one killed
before its first checkpoint starts again (`mate.training.loop.train(resume=True)`), so running the same
command again always makes progress. The grid's settings are written to `grid.json` in the output
folder; a later grid into the same folder must use the same training budget, profile and settings
(rows, methods and seeds may differ), and the same N_test for any row whose testing phases both run.
So a training-only grid (the learning curves) and Table-1 grids with their own N_test per row can
share one folder, and with it every training run. While a grid runs it holds the folder's lock
(`<out>/.lock`, a `mate.files.RunLock`): a second grid into the same folder is refused with a
clear error instead of running every phase twice. The grid's own files (`grid.json`, and `grid-status.json`: each phase's
last outcome, rewritten after every phase) are written atomically.

A phase that fails is reported with its error and its dependants are skipped; the others go on.

SIGINT or SIGTERM to the grid process (`GridStop`) starts no new phase and is passed on once to
the local workers, whose runs checkpoint at the end of their current update and report
`interrupted`; the grid then exits (130 / 143), and the same command continues. The workers sit
in their own session (a terminal's Ctrl-C reaches only the grid, which forwards it once) and
watch the grid process: when it dies (`kill -9`), each running phase checkpoints and stops and
the worker exits, so a killed grid leaves no run training on unobserved.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing
import os
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from types import FrameType
from typing import Any

from mate.config.registry import METHODS
from mate.config.table1 import BLOCKS, TABLE1_ROWS, find_row
from mate.config.train import TrainConfig
from mate.errors import TrainingError, TrainingInterrupted
from mate.experiments.layout import TRAIN, find_run_dirs, parse_run_dir
from mate.experiments.protocol import Phase, check_reusable, plan_phases
from mate.files import RunLock, atomic_write_bytes, atomic_write_text, clean_stale_temps
from mate.training.rundir import CHECKPOINT_NAME, CONFIG_NAME, EVAL_LOG, SOURCE_NAME, SUMMARY_NAME, clear_unstarted
from mate.training.signals import StopSignals

GRID_FILE = "grid.json"
STATUS_FILE = "grid-status.json"
_SHARED_SETTINGS = ("train_steps", "profile", "profile_overrides", "overrides")
"""Settings every grid into one folder must share; N_test is checked per row (`test_budgets`)."""


def select_rows(names: Iterable[str]) -> list[str]:
    """Row names from block names (`bpush`, `lbf`, ..., `all`), row names or testing tasks."""
    rows: list[str] = []
    for name in names:
        if name == "all":
            picked = [r.name for r in TABLE1_ROWS]
        elif name in BLOCKS:
            picked = [r.name for r in TABLE1_ROWS if r.block == name]
        else:
            try:
                picked = [find_row(name).name]
            except TrainingError as err:
                raise TrainingError(f"{err}\nor a block: {', '.join(BLOCKS)}, all") from None
        rows += [r for r in picked if r not in rows]
    if not rows:
        raise TrainingError("the grid selects no rows; name blocks (" + ", ".join(BLOCKS) + ", all), rows or testing tasks")
    return rows


@dataclass(frozen=True)
class GridSpec:
    """What a grid runs. Budgets default to the published N_train / N_test."""

    rows: tuple[str, ...]
    methods: tuple[str, ...] = METHODS
    seeds: tuple[int, ...] = (0, 1, 2)
    out: str = "runs/grid"
    train_steps: int | None = None
    test_steps: int | None = None
    profile: str = "paper"
    profile_overrides: tuple[tuple[str, Any], ...] = ()
    overrides: tuple[tuple[str, Any], ...] = ()
    only: str = "all"
    """`all` phases, or `train`: only the training phases (the training-phase learning curves;
    `scratch` has none)."""

    def __post_init__(self) -> None:
        if self.only not in ("all", "train"):
            raise TrainingError(f"unknown phase selection {self.only!r}; valid: all, train")
        if not self.rows:
            raise TrainingError("the grid selects no rows")
        if not self.methods:
            raise TrainingError(f"the grid selects no methods; valid methods: {', '.join(METHODS)}")
        if not self.seeds:
            raise TrainingError("the grid selects no seeds")
        for m in self.methods:
            if m not in METHODS:
                raise TrainingError(f"unknown method {m!r}; valid methods: {', '.join(METHODS)}")
        for r in self.rows:
            find_row(r)

    def phases(self) -> list[Phase]:
        """Every phase once, seed-major, and within a seed by training task (in the order of the
        rows), its training phases before its testing phases: so whole seeds, and within one the
        rows of one training task, finish early (a reproduction that stops part-way has whole rows
        on record, not every training run and no row)."""
        seen: dict[Path, Phase] = {}
        for seed in self.seeds:
            for row in self.rows:
                for method in self.methods:
                    for phase in plan_phases(
                        row,
                        method,
                        seed,
                        self.out,
                        train_steps=self.train_steps,
                        test_steps=self.test_steps,
                        profile=self.profile,
                        profile_overrides=dict(self.profile_overrides),
                        **dict(self.overrides),
                    ):
                        if self.only == "all" or phase.kind == "train":
                            seen.setdefault(phase.run_dir, phase)
        phases = list(seen.values())
        if not phases:
            raise TrainingError("the grid selects no phases (scratch has no training phase); pick other methods")
        group = {task: i for i, task in enumerate(dict.fromkeys(find_row(r).train_task for r in self.rows))}
        return sorted(phases, key=lambda p: (p.seed, group[p.table_row.train_task], p.kind != "train"))

    def shared_settings(self) -> dict[str, Any]:
        return {k: _jsonable(getattr(self, k)) for k in _SHARED_SETTINGS}

    def test_budgets(self) -> dict[str, int]:
        """N_test of every row whose testing phases this grid runs (none for a training-only grid)."""
        if self.only == "train":
            return {}
        return {row: self.test_steps if self.test_steps is not None else find_row(row).n_test for row in self.rows}


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    return value


def record_spec(spec: GridSpec) -> None:
    """Write (or check against) the grid's settings in `<out>/grid.json`."""
    path = Path(spec.out) / GRID_FILE
    mine, budgets = spec.shared_settings(), spec.test_budgets()
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise TrainingError(f"{path} is not valid JSON ({err}); remove it or use another --out") from None
        if not isinstance(old, dict):
            raise TrainingError(f"{path} is not a grid's settings (a JSON object); remove it or use another --out")
        diffs = [f"{k}: {old.get(k)!r} there, {mine[k]!r} asked" for k in _SHARED_SETTINGS if old.get(k) != mine[k]]
        old_budgets = _recorded_test_budgets(old)
        diffs += [
            f"N_test of {row}: {old_budgets[row]} there, {steps} asked"
            for row, steps in budgets.items()
            if old_budgets.get(row, steps) != steps
        ]
        if diffs:
            raise TrainingError(f"{spec.out} holds a grid with other settings ({'; '.join(diffs)}); use another --out or the same settings")
        budgets = {**old_budgets, **budgets}
        rows = list(dict.fromkeys([*old.get("rows", []), *spec.rows]))
        methods = list(dict.fromkeys([*old.get("methods", []), *spec.methods]))
        seeds = sorted(set(old.get("seeds", [])) | set(spec.seeds))
    else:
        rows, methods, seeds = list(spec.rows), list(spec.methods), sorted(spec.seeds)
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {**mine, "test_budgets": budgets, "rows": rows, "methods": methods, "seeds": seeds}
    atomic_write_text(path, json.dumps(record, indent=2) + "\n")


def split_on_record(phases: Sequence[Phase], record: str | Path) -> tuple[list[Phase], list[Phase]]:
    """`phases` split into (to run, finished on record). `record` holds finished runs' `config.json`
    and `summary.json` in the grid's layout (`docs/results/runs/<grid>/`, what a reproduction
    commits), and for training runs their trained weights (`source.pt`), never checkpoints. A
    phase not finished here is finished on record when the record holds its summary.json and its
    settings are the ones asked for now (the source path of a fine-tuning run aside: the layout
    names its source). A training phase on record still runs when a testing phase that runs needs
    its weights and the record lacks them (or this folder holds a checkpoint of it: that run
    continues here); with them, :func:`restore_sources` puts them in place instead. A testing
    phase whose source's settings are neither here nor on record runs too. Settings that differ
    are a `TrainingError`."""
    record = Path(record)
    if not record.is_dir():
        raise TrainingError(f"--on-record {record}: no such folder (it holds finished runs in the grid's layout)")

    def source_config(p: Phase) -> TrainConfig | None:
        src = p.depends_on
        if src is None:
            return None
        for d in (src.run_dir, record / src.label):
            if (d / SUMMARY_NAME).is_file() and (d / CONFIG_NAME).is_file():
                return TrainConfig.from_dict(json.loads((d / CONFIG_NAME).read_text()))
        return None

    on_record = {  # run_dir -> (phase, its recorded folder)
        p.run_dir: (p, record / p.label)
        for p in phases
        if not p.is_finished() and (record / p.label / SUMMARY_NAME).is_file() and (p.depends_on is None or source_config(p) is not None)
    }
    needed = {p.depends_on.run_dir for p in phases if p.depends_on is not None and p.run_dir not in on_record and not p.is_finished()}
    for run_dir in needed:
        entry = on_record.get(run_dir)
        if entry is None or not (entry[1] / SOURCE_NAME).is_file() or (run_dir / CHECKPOINT_NAME).exists():
            on_record.pop(run_dir, None)
    for p, d in on_record.values():
        check_reusable(p.config(source_config=source_config(p)), d, ignore=("init_from",))  # its error names `d`
    return [p for p in phases if p.run_dir not in on_record], [p for p, _ in on_record.values()]


_MAX_RECORDED_BYTES = 1 << 30
RECORD_FILES = (CONFIG_NAME, EVAL_LOG, SOURCE_NAME, SUMMARY_NAME)
"""What the record of a finished run holds (:func:`write_record` writes it, :func:`split_on_record`
and :func:`restore_sources` read it), in the order both copy them (summary.json, which marks the
run finished, last): its settings, evaluations and summary, and for a training run its trained
weights, which a testing phase on another machine fine-tunes from. No checkpoint or episode log."""


def _record_names(kind: str) -> tuple[str, ...]:
    """A testing run's record has no trained weights: no phase fine-tunes from it."""
    return RECORD_FILES if kind == TRAIN else tuple(n for n in RECORD_FILES if n != SOURCE_NAME)


def _copy_run_files(src: Path, dst: Path, names: Sequence[str]) -> None:
    """Copy the regular files `names` of run folder `src` that exist into `dst`, each atomically."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in names:
        f = src / name
        if f.is_symlink() or (f.exists() and not f.is_file()):
            raise TrainingError(f"{f} is not a regular file; a record holds plain copies of a run's files")
        if f.is_file():
            if f.stat().st_size > _MAX_RECORDED_BYTES:
                raise TrainingError(f"{f} is larger than {_MAX_RECORDED_BYTES >> 20} MiB; it is no recorded run file")
            atomic_write_bytes(dst / name, f.read_bytes())


def write_record(out: str | Path, record: str | Path) -> list[str]:
    """Write the record of the grid folder `out`'s runs into `record`, in the grid's layout (what a
    reproduction commits, e.g. docs/results/runs/curves, and `mate grid --on-record` reads). A run's
    files are written once it has finished, or while no finished run of it is on record: an
    unfinished rerun never overwrites the record of a finished one. Returns the labels written."""
    out, record = Path(out), Path(record)
    written = []
    for run in find_run_dirs([out]):
        key = parse_run_dir(run)
        if key is None:  # not a phase of a grid
            continue
        label = run.relative_to(out).as_posix()
        if (run / SUMMARY_NAME).is_file() or not (record / label / SUMMARY_NAME).is_file():
            _copy_run_files(run, record / label, _record_names(key.phase))
            written.append(label)
    return written


def restore_sources(to_run: Sequence[Phase], recorded: Sequence[Phase], record: str | Path) -> list[Phase]:
    """Put the recorded training runs that phases of `to_run` fine-tune from into this grid's
    folder: their record (:data:`RECORD_FILES`), so the testing phases load them as if they had
    been trained here (a folder with only these files cannot be continued, only loaded; its curve
    stays the record's). A leftover of a run killed before its first checkpoint is cleared first,
    as a rerun would. Returns the restored phases."""
    record = Path(record)
    wanted = {p.depends_on.run_dir for p in to_run if p.depends_on is not None}
    restored = []
    for p in recorded:
        if p.kind != TRAIN or p.run_dir not in wanted or p.is_finished():
            continue
        src = record / p.label
        if (p.run_dir / CHECKPOINT_NAME).exists():  # split_on_record keeps such a run here
            raise TrainingError(f"{p.run_dir} holds a checkpoint; it continues here instead of being restored from {src}")
        if p.run_dir.exists():
            clear_unstarted(p.run_dir, fix=f"remove it to restore {src}")
        _copy_run_files(src, p.run_dir, RECORD_FILES)
        restored.append(p)
    return restored


def _recorded_test_budgets(recorded: dict[str, Any]) -> dict[str, int]:
    """Per row N_test of a recorded grid. Files written before budgets were kept per row hold one
    `test_steps` for all their rows (null: the paper's N_test); that is read as each row's budget."""
    budgets = recorded.get("test_budgets")
    if isinstance(budgets, dict):
        return {str(k): v for k, v in budgets.items()}
    if "test_steps" not in recorded:
        return {}
    legacy = recorded["test_steps"]
    return {row: legacy if legacy is not None else find_row(row).n_test for row in recorded.get("rows", [])}


@contextlib.contextmanager
def lock_grid(out: str | Path) -> Iterator[RunLock]:
    """``with lock_grid(out): ...`` holds the grid folder's lock (a second grid into `out` gets a
    `TrainingError` naming the holder's pid) and first removes the temporary files that killed
    writes of an earlier grid left in the folder. The kernel drops the lock if the process dies."""
    with RunLock(out, what="grid folder") as lock:
        clean_stale_temps(out)
        yield lock


class StatusFile:
    """`<out>/grid-status.json`: each phase's state (`to run`, then its outcome),
    rewritten atomically whenever one changes, so `cat` shows the grid's progress at any time."""

    def __init__(self, out: str | Path, phases: Sequence[Phase]):
        self.path = Path(out) / STATUS_FILE
        self.started = time.time()
        self.phases: dict[str, dict[str, Any]] = {p.label: {"status": "to run", "run_dir": str(p.run_dir)} for p in phases}
        self.write()

    def update(self, outcome: Outcome) -> None:
        entry = self.phases.setdefault(outcome.label, {})
        entry.update({"status": outcome.status, "wall_s": round(outcome.wall_s, 3)})
        if outcome.error:
            entry["error"] = outcome.error
        else:
            entry.pop("error", None)
        self.write()

    def write(self) -> None:
        counts: dict[str, int] = {}
        for entry in self.phases.values():
            counts[entry["status"]] = counts.get(entry["status"], 0) + 1
        data = {"started": self.started, "updated": time.time(), "pid": os.getpid(), "counts": counts, "phases": self.phases}
        atomic_write_text(self.path, json.dumps(data, indent=1) + "\n")


# ---------------------------------------------------------------------------------------------
# running one phase (in a worker)


@dataclass
class Outcome:
    """What happened to one phase."""

    label: str
    status: str
    """`done`, `skipped` (finished before), `failed`, `blocked` (its training phase failed) or
    `interrupted` (SIGINT/SIGTERM: checkpointed, continues when the grid runs again)."""
    wall_s: float = 0.0
    error: str = ""
    signum: int | None = None
    """`interrupted`: the signal that stopped the phase (the grid exits with 128 + it)."""


def execute(phase: Phase) -> Outcome:
    """Run one phase to the end (resuming it if it was interrupted). Never raises."""
    start = time.perf_counter()
    try:
        # phases always run with resume=True (continue, or start afresh when there is no
        # checkpoint yet); mate.training.loop.train refuses to resume a folder that does not exist
        phase.run_dir.mkdir(parents=True, exist_ok=True)
        result = phase.run()
        return Outcome(phase.label, "skipped" if result.reused else "done", time.perf_counter() - start)
    except TrainingInterrupted as err:
        return Outcome(phase.label, "interrupted", time.perf_counter() - start, str(err), signum=err.signum)
    except Exception as err:  # reported to the driver, which keeps the other phases going
        detail = f"{type(err).__name__}: {err}"
        if not isinstance(err, TrainingError):
            detail += "\n" + traceback.format_exc(limit=4)
        return Outcome(phase.label, "failed", time.perf_counter() - start, detail)


_in_phase = False
"""True while a pool worker executes a phase (read by its signal handler)."""


def _interrupted_before_training(signum: int) -> TrainingInterrupted:
    return TrainingInterrupted(f"{signal.Signals(signum).name} before the training loop began; nothing to save", signum=signum)


def _init_worker(grid_pid: int) -> None:
    """Set-up of a local pool worker (see the module doc). Its own session, so a terminal's Ctrl-C
    reaches it only through the grid (once). A phase's training loop installs its own SIGINT /
    SIGTERM handler, which checkpoints and stops, and here a second signal does not cut the
    checkpoint short (in a worker it is never an impatient user: SIGKILL stops a worker at once);
    outside that loop a signal ends a phase still setting up (TrainingInterrupted, nothing to save
    yet) and is ignored by an idle worker. A watchdog thread notices when the grid is gone: it
    stops the running phase like a signal would, and ends the worker once no phase runs."""
    os.setsid()
    StopSignals.second_signal_stops = False

    def outside_training(signum: int, frame: FrameType | None) -> None:  # noqa: ARG001 - a signal handler's signature
        if _in_phase:
            raise _interrupted_before_training(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, outside_training)
    threading.Thread(target=_watch_grid, args=(grid_pid,), name="grid-watchdog", daemon=True).start()


def _watch_grid(grid_pid: int, period_s: float = 1.0) -> None:
    while os.getppid() == grid_pid:
        time.sleep(period_s)
    if _in_phase:  # the run checkpoints and stops; `_execute_in_worker` then exits
        os.kill(os.getpid(), signal.SIGTERM)
        while _in_phase:
            time.sleep(period_s)
    os._exit(1)


def _execute_flagged(phase: Phase) -> Outcome:
    """`execute` with `_in_phase` set, for the signal handlers."""
    global _in_phase
    _in_phase = True
    try:
        return execute(phase)
    finally:
        _in_phase = False


def _execute_in_worker(phase: Phase, grid_pid: int) -> Outcome:
    outcome = _execute_flagged(phase)
    if os.getppid() != grid_pid:  # nobody is left to read the outcome; the run is checkpointed
        os._exit(1)
    return outcome


class GridStop(StopSignals):
    """While active (main thread only): the first SIGINT/SIGTERM is recorded and sent on to this
    process's child processes (the local workers); the scheduler then starts no new phase. A
    second signal stops at once (KeyboardInterrupt)."""

    def first(self, signum: int) -> None:
        for child in multiprocessing.active_children():
            if child.pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(child.pid, signum)
        if _in_phase:  # `--workers 1`: a phase of this process is setting up (its loop has its own handler)
            raise _interrupted_before_training(signum)

    def requested(self) -> bool:
        return self.signal is not None


# ---------------------------------------------------------------------------------------------
# the scheduler, shared by both backends


Submit = Callable[[Phase], Any]
"""Start a phase; returns a handle that `wait_any` understands."""


@dataclass
class GridReport:
    outcomes: list[Outcome] = field(default_factory=list)
    stopped: bool = False
    """A stop was requested (signal, or a phase interrupted): phases not yet started did not run."""

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def ok(self) -> bool:
        return not self.stopped and all(o.status in ("done", "skipped") for o in self.outcomes)

    def summary(self) -> str:
        parts = [f"{self.count(s)} {s}" for s in ("done", "skipped", "failed", "blocked")]
        if self.count("interrupted"):
            parts.append(f"{self.count('interrupted')} interrupted")
        return f"{len(self.outcomes)} phases: " + ", ".join(parts)


def schedule(
    phases: Sequence[Phase],
    submit: Submit,
    wait_any: Callable[[list[Any]], tuple[list[Any], list[Any]]],
    result_of: Callable[[Any], Outcome],
    capacity: int,
    on_outcome: Callable[[Outcome], None] | None = None,
    stop: Callable[[], bool] = lambda: False,
) -> GridReport:
    """Run `phases` respecting their dependencies with at most `capacity` in flight. Once `stop()`
    is true or a phase was interrupted, no further phase starts and the running ones are awaited."""
    report = GridReport()
    by_dir = {p.run_dir: p for p in phases}
    pending = list(phases)
    finished: dict[Path, str] = {}
    running: dict[Any, Phase] = {}

    def ready(p: Phase) -> str:
        dep = p.depends_on
        if dep is None:
            return "ready"
        if dep.run_dir in by_dir:
            state = finished.get(dep.run_dir)
            if state is None:
                return "wait"
            return "ready" if state in ("done", "skipped") else "blocked"
        return "ready" if dep.is_finished() else "blocked"

    def record(o: Outcome) -> None:
        report.outcomes.append(o)
        if o.status == "interrupted":
            report.stopped = True
        if on_outcome is not None:
            on_outcome(o)

    while pending or running:
        if report.stopped or stop():
            report.stopped = True
            pending.clear()  # not started: they stay `to run` for the next grid
        for p in list(pending):
            if len(running) >= capacity:
                break
            state = ready(p)
            if state == "wait":
                continue
            pending.remove(p)
            if state == "blocked":
                finished[p.run_dir] = "blocked"
                record(
                    Outcome(p.label, "blocked", error=f"its training phase {p.depends_on.label if p.depends_on else '?'} did not finish")
                )
                continue
            running[submit(p)] = p
        if not running:
            if pending:  # cannot happen: training phases have no dependencies and run first
                raise RuntimeError(f"grid scheduler stalled with {len(pending)} phases waiting")
            break
        done, _ = wait_any(list(running))
        for handle in done:
            p = running.pop(handle)
            o = result_of(handle)
            finished[p.run_dir] = o.status
            record(o)
    return report


# ---------------------------------------------------------------------------------------------
# backends


def run_local(
    phases: Sequence[Phase], workers: int, on_outcome: Callable[[Outcome], None] | None = None, stop: Callable[[], bool] = lambda: False
) -> GridReport:
    """Run on a process pool of `workers` processes (1: in this process, no pool)."""
    if workers < 1:
        raise TrainingError(f"--workers must be at least 1, got {workers}")
    if workers == 1:
        outcomes: dict[int, Outcome] = {}

        def submit(p: Phase) -> int:
            outcomes[len(outcomes)] = _execute_flagged(p)
            return len(outcomes) - 1

        return schedule(phases, submit, lambda handles: (handles, []), outcomes.__getitem__, 1, on_outcome, stop)
    # each run sets its own torch thread count (TrainConfig.torch_threads, 1 by default)
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=get_context("spawn"), initializer=_init_worker, initargs=(os.getpid(),)
    ) as pool:

        def submit_pool(p: Phase) -> Future[Outcome]:
            return pool.submit(_execute_in_worker, p, os.getpid())

        def wait_pool(handles: list[Future[Outcome]]) -> tuple[list[Future[Outcome]], list[Future[Outcome]]]:
            done, rest = wait(handles, return_when=FIRST_COMPLETED)
            return list(done), list(rest)

        return schedule(phases, submit_pool, wait_pool, lambda f: f.result(), workers, on_outcome, stop)


def check_ray_address(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast with a clear message when `HOST:PORT` does not answer (ray.init would hang)."""
    if address in ("auto", "local"):
        return
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host:
        raise TrainingError(f"Ray address {address!r} is not HOST:PORT, ray://HOST:PORT, 'auto' or 'local'")
    try:
        port_no = int(port)
    except ValueError:
        raise TrainingError(f"Ray address {address!r} has no valid port; use HOST:PORT, e.g. 10.0.0.5:6379") from None
    try:
        with socket.create_connection((host, port_no), timeout=timeout_s):
            pass
    except OSError as err:
        raise TrainingError(
            f"Ray cluster at {address} is unreachable ({err}); start it with `ray start --head` there, or use --ray auto / local"
        ) from None


def run_ray(
    phases: Sequence[Phase],
    address: str,
    cpus_per_run: int,
    max_in_flight: int | None = None,
    on_outcome: Callable[[Outcome], None] | None = None,
    num_cpus: int | None = None,
) -> GridReport:
    """Run each phase as a Ray task reserving `cpus_per_run` CPUs, on the cluster at `address`."""
    try:
        import ray
    except ModuleNotFoundError as err:
        from mate._extras import missing_extra

        raise missing_extra(str(err.name or "ray"), "analysis", "grid --ray") from None
    if cpus_per_run < 1:
        raise TrainingError(f"--cpus-per-run must be at least 1, got {cpus_per_run}")
    check_ray_address(address)
    started_here = not ray.is_initialized()
    if started_here:
        try:
            if address == "local":
                ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=address, log_to_driver=False)
        except (ConnectionError, RuntimeError) as err:
            raise TrainingError(f"cannot join the Ray cluster at {address!r}: {err}") from None
    try:
        total = int(ray.cluster_resources().get("CPU", 1))
        capacity = max_in_flight or max(1, total // cpus_per_run)
        remote = ray.remote(num_cpus=cpus_per_run, max_retries=0)(execute)

        def submit(p: Phase) -> Any:
            if cpus_per_run > 1:
                p = dataclasses.replace(p, overrides=tuple(sorted({**dict(p.overrides), "torch_threads": cpus_per_run}.items())))
            return remote.remote(p)

        def wait_any(handles: list[Any]) -> tuple[list[Any], list[Any]]:
            done, rest = ray.wait(handles, num_returns=1)
            return list(done), list(rest)

        return schedule(phases, submit, wait_any, ray.get, capacity, on_outcome)
    finally:
        if started_here:
            ray.shutdown()


def status_table(phases: Sequence[Phase]) -> list[tuple[str, str]]:
    """Each phase's state on disk: `finished`, `interrupted` (has a checkpoint) or `to run`."""
    out = []
    for p in phases:
        if p.is_finished():
            state = "finished"
        elif (p.run_dir / CHECKPOINT_NAME).exists():
            state = "interrupted"
        else:
            state = "to run"
        out.append((p.label, state))
    return out
