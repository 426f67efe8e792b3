"""`mate report`: the paper's Table 1 and learning curves from run folders.

Input: run folders (each with `config.json`, `episodes.csv`, `eval.csv` and, once finished,
`summary.json`) or roots to search for them, such as a `mate grid` output folder; or curve files
written by `mate curves` (docs/results/curves/<domain>.csv), so that the committed curves alone
rebuild the tables and figures (`read_curves_file`: training-episode returns only).

What is reported (the paper's evaluation protocol; docs/results/README.md):
- The return of an episode is the sum over agents of its undiscounted rewards.
- By default the curves are the **training episodes** (the stochastic behaviour policy), as the
  paper plots them: per seed, the mean return in `bins` equal windows of the run; the *final
  return* of a seed is its last window. `--source eval-greedy` / `eval-stochastic` use the
  separate evaluation runs instead (final = the last evaluation).
- Per testing task and method: IQM and standard deviation of the final returns across seeds
  (ddof 0, the population std, as the paper's Table 1; `--ddof 1` for the sample std). Bold: the
  highest IQM and every IQM within one standard deviation (of the best method) of it, the rule the
  paper's caption states. Both the best and the ties are judged on the numbers as printed (two
  decimals), so cells that all print 0.00 tie rather than one of them winning.
- `--compare CSV` sets a published table beside ours. Its bold marks are read from the CSV's
  `bold` column (transcribed from the paper, docs/results/paper-table1.csv): the paper's own marks
  do not follow its stated rule in 7 of its 18 rows, so they are never re-derived.
- Curves: IQM across seeds with stratified-bootstrap 95 % CIs, per testing task (fine-tuning)
  and per training task (training phase).

Runs are grouped by (profile, phase, training task, testing task, method). Runs of one group must
agree on every setting but the seed and the source run they were fine-tuned from; a group with
unfinished runs is reported from its finished ones and marked partial (`--strict`: an error).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mate.config.registry import METHODS, REGISTRY
from mate.config.steps import format_steps
from mate.config.table1 import TABLE1_ROWS
from mate.errors import ReportError, TrainingError
from mate.experiments.layout import find_run_dirs, identify
from mate.files import (
    MAX_CONFIG_BYTES,
    MAX_LOG_BYTES,
    MAX_TABLE_BYTES,
    REPO_ROOT,
    atomic_write_text,
    missing_folders,
    open_capped,
    read_text_capped,
    remove_empty_folders,
    repo_hint,
    shown_path,
)
from mate.report.claims import claims_table, judge_all
from mate.report.curves import COLUMNS as CURVE_COLUMNS
from mate.report.curves import DIAGNOSTICS_COLUMNS as DIAGNOSTICS_FILE_COLUMNS
from mate.report.curves import POINTS as CURVE_POINTS
from mate.report.figures import check_output_folder, check_outputs, save_figures
from mate.report.marks import PRECISION, best_set, bold_set
from mate.report.stats import DEFAULT_DDOF, bin_curve, iqm, seed_std, stratified_bootstrap_ci
from mate.training.rundir import CONFIG_NAME, DIAGNOSTICS_LOG, EPISODES_LOG, EVAL_LOG, SUMMARY_NAME

SOURCES = ("train", "eval-greedy", "eval-stochastic")
"""Decimals of the table cells; ties and the best method are judged at this precision."""
METHOD_LABELS = {m.name: m.label for m in REGISTRY.values()}
"""How tables and figures name each method (from the registry)."""
TRAINING_LABELS = {"fine-tune": "MAA2C (Fine-tune)"}
"""Labels in the training phase, where the fine-tune method is plain MAA2C (the run it later starts from)."""
METHOD_COLOURS = {m.name: m.colour for m in REGISTRY.values()}
# Settings that legitimately differ between the seeds of one group.
_PER_RUN = ("seed", "init_from", "eval_interval", "save_interval", "log_interval", "tensorboard", "torch_threads")


@dataclass
class Run:
    """One run folder, read."""

    path: Path
    config: dict[str, Any]
    phase: str
    """`train` (a training-phase run) or `test` (fine-tuning or scratch on a testing task)."""
    method: str
    train_task: str | None
    test_task: str | None
    finished: bool
    episodes: np.ndarray = field(repr=False)
    """(E, 2): the step each training episode was logged at, and its return summed over agents."""
    evals: dict[str, np.ndarray] = field(repr=False)
    """mode -> (K, 2): evaluation step and mean return."""
    diagnostics: dict[str, float] = field(default_factory=dict, repr=False)
    """The last value of each embedding diagnostic in diagnostics.csv (`mate/kl_dim_j`,
    `mate/active_units`, `probe/accuracy`, `probe/chance`, ...); empty for MAA2C runs."""

    @property
    def seed(self) -> int:
        return int(self.config["seed"])

    @property
    def total_steps(self) -> int:
        return int(self.config["total_steps"])

    @property
    def profile(self) -> str:
        return str(self.config.get("profile", "paper"))


def _read_csv(path: Path, required: Sequence[str]) -> list[dict[str, str]]:
    if not path.exists():
        raise ReportError(f"{path} is missing; is {path.parent} a complete run folder?")
    with open_capped(path, MAX_LOG_BYTES, "run log") as f:
        reader = csv.DictReader(f)
        missing = [c for c in required if c not in (reader.fieldnames or [])]
        if missing:
            raise ReportError(f"{path} lacks the columns {', '.join(missing)} (has {', '.join(reader.fieldnames or [])})")
        try:
            return list(reader)
        except csv.Error as err:
            raise ReportError(f"{path} is not valid CSV: {err}") from None


def _floats(rows: list[dict[str, str]], cols: Sequence[str], path: Path) -> np.ndarray:
    try:
        out = np.array([[float(r[c]) for c in cols] for r in rows], dtype=np.float64).reshape(-1, len(cols))
    except (TypeError, ValueError) as err:
        raise ReportError(f"{path} holds a value that is not a number ({err})") from None
    return out


def read_run(path: str | Path) -> Run:
    """Read one run folder."""
    path = Path(path)
    cfg_path = path / CONFIG_NAME
    if not cfg_path.exists():
        raise ReportError(f"{shown_path(path)} is not a run folder (no config.json)")
    try:
        config = json.loads(read_text_capped(cfg_path, MAX_CONFIG_BYTES, "run config"))
    except json.JSONDecodeError as err:
        raise ReportError(f"{cfg_path} is not valid JSON ({err})") from None
    for key in ("task", "algorithm", "seed", "total_steps"):
        if key not in config:
            raise ReportError(f"{cfg_path} has no {key!r}")
    try:
        who = identify(path, config)
    except TrainingError as err:
        raise ReportError(str(err)) from None
    phase, method, train_task, test_task = who.phase, who.method, who.train_task, who.test_task
    finished = (path / SUMMARY_NAME).exists()
    eps_path = path / EPISODES_LOG
    evals: dict[str, np.ndarray] = {}
    try:
        rows = _read_csv(eps_path, ("step", "return"))
        episodes = _floats(rows, ("step", "return"), eps_path)
        eval_path = path / EVAL_LOG
        if eval_path.exists():
            erows = _read_csv(eval_path, ("step", "mode", "mean_return"))
            for mode in ("greedy", "stochastic"):
                sel = [r for r in erows if r["mode"] == mode]
                evals[mode] = _floats(sel, ("step", "mean_return"), eval_path)
    except ReportError:
        if finished:
            raise
        episodes = np.zeros((0, 2))  # a run still starting: its logs may not be written yet
    return Run(path, config, phase, method, train_task, test_task, finished, episodes, evals, read_diagnostics(path))


def read_diagnostics(path: Path) -> dict[str, float]:
    """The last logged value of every key of a run's diagnostics.csv (none: {})."""
    diag = path / DIAGNOSTICS_LOG
    if not diag.exists():
        return {}
    last: dict[str, float] = {}
    for row in _read_csv(diag, ("step", "key", "value")):
        try:
            last[row["key"]] = float(row["value"])
        except (TypeError, ValueError):
            raise ReportError(f"{diag} holds a value that is not a number: {row}") from None
    return last


DIAGNOSTIC_COLUMNS = (
    ("mate/active_units", "active units"),
    ("mate/kl_dims", "KL per dim (nats)"),
    ("probe/accuracy", "variant probe acc."),
    ("probe/chance", "probe chance"),
)


def diagnostics_rows(groups: Sequence[Group]) -> list[dict[str, Any]]:
    """Per group of MATE runs: each diagnostic's mean over seeds (`mate/kl_dims`: the per-dimension
    KLs, each averaged over seeds, joined by slashes)."""
    rows = []
    for g in groups:
        diags = [r.diagnostics for r in g.runs if r.diagnostics]
        if not diags:
            continue
        row: dict[str, Any] = {"profile": g.profile, "phase": g.phase, "train_task": g.train_task, "test_task": g.test_task}
        row.update({"method": g.method, "seeds": len(diags)})
        for key in ("mate/active_units", "probe/accuracy", "probe/chance"):
            vals = [d[key] for d in diags if key in d]
            row[key] = float(np.mean(vals)) if vals else None
        dims = sorted({k for d in diags for k in d if k.startswith("mate/kl_dim_")}, key=lambda k: int(k.rsplit("_", 1)[1]))
        row["mate/kl_dims"] = [float(np.mean([d[k] for d in diags if k in d])) for k in dims]
        rows.append(row)
    return rows


def diagnostics_table(rows: Sequence[dict[str, Any]]) -> str:
    head = "| profile | phase | task | method | seeds | " + " | ".join(name for _, name in DIAGNOSTIC_COLUMNS) + " |"
    lines = [head, "|" + "---|" * (5 + len(DIAGNOSTIC_COLUMNS))]
    for r in rows:
        task = (
            f"{r['train_task']} → {r['test_task']}" if r["phase"] == "test" and r["train_task"] else str(r["test_task"] or r["train_task"])
        )
        cells = []
        for key, _ in DIAGNOSTIC_COLUMNS:
            v = r.get(key)
            if key == "mate/kl_dims":
                cells.append(" / ".join(f"{x:.3f}" for x in v) if v else "–")
            else:
                cells.append("–" if v is None else f"{v:.2f}")
        lines.append(f"| {r['profile']} | {r['phase']} | {task} | {r['method']} | {r['seeds']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _csv_header(path: Path) -> list[str] | None:
    try:
        with open(path, newline="") as f:
            return next(csv.reader(f), None)
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ReportError(f"{path}: cannot read it as a CSV file ({err})") from None


def _curve_label(phase: str, train_task: str, test_task: str, method: str, profile: str, seed: str) -> str:
    return f"{phase}/{train_task}/{test_task or '-'}/{method}/{profile}/seed{seed}"


def read_diagnostics_file(path: str | Path) -> dict[str, dict[str, float]]:
    """A `mate curves --diagnostics` file: per run (its curve-file label) the last logged value
    of every key, as `read_diagnostics` gives for a run folder."""
    path = Path(path)
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or tuple(header) != DIAGNOSTICS_FILE_COLUMNS:
            raise ReportError(f"{path}: the header of a diagnostics file must be {','.join(DIAGNOSTICS_FILE_COLUMNS)}, got {header}")
        last: dict[str, dict[str, tuple[int, float]]] = defaultdict(dict)
        for line_no, row in enumerate(reader, start=2):
            if len(row) != len(DIAGNOSTICS_FILE_COLUMNS):
                raise ReportError(f"{path}:{line_no}: {len(row)} fields, expected {len(DIAGNOSTICS_FILE_COLUMNS)}")
            phase, train_task, test_task, method, profile, seed, step, key, value = row
            try:
                point = (int(step), float(value))
                label = _curve_label(phase, train_task, test_task, method, profile, str(int(seed)))
            except ValueError:
                raise ReportError(f"{path}:{line_no}: seed and step must be integers and value a number") from None
            if key not in last[label] or point[0] >= last[label][key][0]:
                last[label][key] = point
    return {label: {k: v for k, (_, v) in keys.items()} for label, keys in last.items()}


def read_curves_file(path: str | Path) -> list[Run]:
    """The runs of a `mate curves` file, each rebuilt from its rows.

    A run is the rows of one (phase, train_task, test_task, method, profile, seed); its row k
    (k = 1..100) holds the mean training-episode return of the window ending at `step`. Each
    window becomes one point at the window's centre, so binning into the file's 100 windows gives
    back its values (and x = the window centre, where a run folder gives the mean logging step).
    N_train is `step · 100 / k` of the run's last row; a run with all 100 rows counts as finished,
    one with fewer as unfinished (a grid still running). Only `--source train` can be reported:
    the file holds no evaluations (diagnostics come from the file `mate curves --diagnostics`
    writes, `read_diagnostics_file`).
    """
    path = Path(path)
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            body = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ReportError(f"{path}: cannot read it as a curve file ({err})") from None
    if header is None or tuple(header) != CURVE_COLUMNS:
        raise ReportError(f"{path} is not a curve file of `mate curves`: its header must be {','.join(CURVE_COLUMNS)}, got {header}")
    by_run: dict[tuple[str, ...], list[tuple[int, float]]] = defaultdict(list)
    for line_no, row in enumerate(body, start=2):
        if len(row) != len(CURVE_COLUMNS):
            raise ReportError(f"{path}:{line_no}: {len(row)} fields, expected {len(CURVE_COLUMNS)}")
        phase, train_task, test_task, method, profile, seed, step, ret = row
        if phase not in ("training", "finetuning") or method not in METHODS:
            raise ReportError(f"{path}:{line_no}: phase must be training or finetuning and method one of {', '.join(METHODS)}")
        try:
            key = (phase, train_task, test_task, method, profile, str(int(seed)))
            point = (int(step), float(ret) if ret != "" else math.nan)
        except ValueError:
            raise ReportError(f"{path}:{line_no}: seed and step must be integers and return a number or empty") from None
        if point[0] <= 0 or math.isinf(point[1]):
            raise ReportError(f"{path}:{line_no}: step must be positive and return finite")
        by_run[key].append(point)
    runs = []
    for (phase, train_task, test_task, method, profile, seed), points in sorted(by_run.items()):
        steps = [s for s, _ in points]
        label = f"{path}#{_curve_label(phase, train_task, test_task, method, profile, seed)}"
        if len(points) > CURVE_POINTS or any(b <= a for a, b in zip(steps, steps[1:], strict=False)):
            raise ReportError(f"{label}: at most {CURVE_POINTS} rows with increasing steps expected")
        total = round(steps[-1] * CURVE_POINTS / len(steps))
        width = total / CURVE_POINTS
        episodes = np.array([(s - width / 2, r) for s, r in points if not math.isnan(r)], dtype=np.float64).reshape(-1, 2)
        if method == "scratch":  # a scratch run trains on its testing task
            run_phase, tt, te = "test", None, train_task
        elif phase == "finetuning":
            run_phase, tt, te = "test", train_task, test_task
        else:
            run_phase, tt, te = "train", train_task, None
        config = {
            "task": te if run_phase == "test" else tt,
            "algorithm": method,
            "seed": int(seed),
            "total_steps": total,
            "profile": profile,
        }
        finished = len(points) == CURVE_POINTS
        runs.append(Run(Path(label), config, run_phase, method, tt, te, finished, episodes, {}))
    if not runs:
        raise ReportError(f"{path} holds no runs")
    return runs


def find_runs(paths: Iterable[str | Path]) -> list[Run]:
    """Every run folder at or below `paths` (a folder with config.json is a run), every run of
    the curve files (`.csv`) among them, and the diagnostics files' values attached to those."""
    runs: list[Run] = []
    seen: set[Path] = set()
    diagnostics: dict[str, dict[str, float]] = {}
    for given in paths:
        p = Path(given)
        if not p.exists():
            raise ReportError(f"{shown_path(p)} does not exist{repo_hint(p)}")
        if p.is_file() and p.suffix == ".csv":
            header = _csv_header(p)
            if header is not None and tuple(header) == DIAGNOSTICS_FILE_COLUMNS:
                diagnostics.update(read_diagnostics_file(p))
                continue
            for run in read_curves_file(p):
                if run.path not in seen:
                    seen.add(run.path)
                    runs.append(run)
            continue
        found = find_run_dirs([p])
        if not found:
            raise ReportError(f"no run folders (with config.json) found under {shown_path(p)}")
        for d in found:
            key = d.resolve()
            if key not in seen:
                seen.add(key)
                runs.append(read_run(d))
    if not runs:
        raise ReportError("no run folders given")
    if diagnostics:
        from_files = {str(r.path).split("#", 1)[1]: r for r in runs if "#" in str(r.path)}
        if not from_files:
            raise ReportError("a diagnostics file belongs beside its curve file: pass the curves of `mate curves` too")
        for label, values in diagnostics.items():
            if label in from_files:
                from_files[label].diagnostics = values
    return runs


# ---------------------------------------------------------------------------------------------
# groups and their statistics


@dataclass
class Group:
    """The seeds of one (profile, phase, training task, testing task, method)."""

    profile: str
    phase: str
    train_task: str | None
    test_task: str | None
    method: str
    runs: list[Run]
    unfinished: list[Run]

    @property
    def task(self) -> str:
        return str(self.test_task if self.phase == "test" else self.train_task)

    @property
    def total_steps(self) -> int:
        return self.runs[0].total_steps if self.runs else self.unfinished[0].total_steps

    @property
    def partial(self) -> bool:
        return bool(self.unfinished)


def _check_consistent(group: Group) -> None:
    members = group.runs + group.unfinished
    ref = members[0]
    for run in members[1:]:
        diffs = [k for k in sorted(set(ref.config) | set(run.config)) if k not in _PER_RUN and ref.config.get(k) != run.config.get(k)]
        if diffs:
            detail = ", ".join(f"{k} ({ref.config.get(k)!r} in {ref.path}, {run.config.get(k)!r} in {run.path})" for k in diffs[:4])
            raise ReportError(
                f"runs of {group.method} on {group.task} ({group.phase}, profile {group.profile}) differ in {detail}; "
                "report runs of one setting together, or pass them to separate reports"
            )
    by_seed: dict[int, Path] = {}
    for run in members:
        if run.seed in by_seed:
            raise ReportError(f"two runs of {group.method} on {group.task} with seed {run.seed}: {by_seed[run.seed]} and {run.path}")
        by_seed[run.seed] = run.path


def group_runs(runs: Sequence[Run], strict: bool = False) -> list[Group]:
    buckets: dict[tuple[str, str, str | None, str | None, str], list[Run]] = defaultdict(list)
    for r in runs:
        buckets[(r.profile, r.phase, r.train_task, r.test_task, r.method)].append(r)
    groups = []
    for key, members in sorted(buckets.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        done = sorted((r for r in members if r.finished), key=lambda r: r.seed)
        open_ = sorted((r for r in members if not r.finished), key=lambda r: r.seed)
        profile, phase, train_task, test_task, method = key
        g = Group(profile, phase, train_task, test_task, method, runs=done, unfinished=open_)
        _check_consistent(g)
        if strict and open_:
            raise ReportError(f"unfinished runs (no summary.json): {', '.join(str(r.path) for r in open_)}; finish them or drop --strict")
        groups.append(g)
    # scratch runs have no training task: attach them to every row with their testing task
    out = []
    trains_for: dict[tuple[str, str], set[str]] = defaultdict(set)
    for g in groups:
        if g.phase == "test" and g.train_task is not None and g.test_task is not None:
            trains_for[(g.profile, g.test_task)].add(g.train_task)
    for g in groups:
        if g.phase == "test" and g.train_task is None and g.test_task is not None:
            targets: list[str | None] = [*sorted(trains_for.get((g.profile, g.test_task), set()))] or [None]
            for t in targets:
                out.append(Group(g.profile, g.phase, t, g.test_task, g.method, g.runs, g.unfinished))
        else:
            out.append(g)
    return out


@dataclass
class Curve:
    x: np.ndarray
    per_seed: np.ndarray
    """(points, seeds)."""
    iqm: np.ndarray
    low: np.ndarray
    high: np.ndarray
    running: bool = False
    """Drawn from unfinished runs only, up to where they are (`running_curve`)."""


def run_curve(run: Run, source: str, bins: int) -> tuple[np.ndarray, np.ndarray]:
    if source == "train":
        if len(run.episodes) == 0:
            raise ReportError(f"{run.path}/episodes.csv holds no episodes")
        return bin_curve(run.episodes[:, 0], run.episodes[:, 1], run.total_steps, bins)
    mode = source.removeprefix("eval-")
    data = run.evals.get(mode)
    if data is None or len(data) == 0:
        raise ReportError(f"{run.path} has no {mode} evaluations in eval.csv; train with --eval-interval, or use --source train")
    return data[:, 0], data[:, 1]


def group_curve(group: Group, source: str, bins: int, n_resamples: int, seed: int = 0) -> Curve:
    curves = [run_curve(r, source, bins) for r in group.runs]
    if source == "train":
        x = np.mean([c[0] for c in curves], axis=0)
        ys = np.stack([c[1] for c in curves], axis=1)
    else:  # evaluations at common steps only
        common = sorted(set.intersection(*(set(c[0].tolist()) for c in curves)))
        if not common:
            raise ReportError(f"the runs of {group.method} on {group.task} share no evaluation step")
        x = np.array(common, dtype=np.float64)
        ys = np.stack([np.array([dict(zip(c[0].tolist(), c[1].tolist(), strict=True))[s] for s in common]) for c in curves], axis=1)
    return _iqm_curve(x, ys, n_resamples, seed)


def _iqm_curve(x: np.ndarray, per_seed: np.ndarray, n_resamples: int, seed: int, running: bool = False) -> Curve:
    """IQM across seeds and its bootstrap CI at every point where no seed is missing."""
    ok = ~np.isnan(per_seed).any(axis=1)
    mid = np.full(len(x), np.nan)
    low, high = mid.copy(), mid.copy()
    if ok.any():
        mid[ok] = iqm(per_seed[ok], axis=1)
        lo, hi = stratified_bootstrap_ci([per_seed[ok]], n_resamples=n_resamples, seed=seed)
        low[ok], high[ok] = lo, hi
    return Curve(x, per_seed, mid, low, high, running)


def running_curve(group: Group, bins: int, n_resamples: int, seed: int = 0) -> Curve | None:
    """The training-episode curve of a group none of whose runs has finished, from its unfinished
    runs: each run's windows after its last logged episode are left empty (not carried forward),
    so the curve stops where the runs are. None where no run has logged an episode yet."""
    runs = [r for r in group.unfinished if len(r.episodes)]
    if not runs:
        return None
    xs, ys = [], []
    for r in runs:
        x, y = bin_curve(r.episodes[:, 0], r.episodes[:, 1], r.total_steps, bins)
        edges = np.linspace(0.0, float(r.total_steps), bins + 1)
        y = np.where(edges[:-1] < r.episodes[:, 0].max(), y, np.nan)
        xs.append(x)
        ys.append(y)
    return _iqm_curve(np.mean(xs, axis=0), np.stack(ys, axis=1), n_resamples, seed, running=True)


@dataclass
class Cell:
    """A Table-1 cell: one testing task × method."""

    group: Group
    finals: np.ndarray
    iqm: float
    std: float
    bold: bool = False


LAST_WINDOWS = 10
"""The second measure of Table 1 beside the final window: the mean of each seed's last ten
windows (evaluations, for an evaluation source), less sensitive to one noisy window."""


def final_returns(group: Group, source: str, bins: int, last: int = 1) -> np.ndarray:
    """Per seed the final return: its last window, or the mean of its last `last` windows."""
    return np.array([np.mean(run_curve(r, source, bins)[1][-last:]) for r in group.runs], dtype=np.float64)


def table_cells(
    groups: Sequence[Group], source: str, bins: int, ddof: int = DEFAULT_DDOF, last: int = 1
) -> dict[tuple[str, str | None, str], dict[str, Cell]]:
    """(profile, train task, test task) -> method -> cell, with the bold marks of Table 1 (see
    :func:`bold_set`); `ddof` of the standard deviation across seeds; `last`: each seed's return
    is the mean of its last `last` windows (1: the final window, as the paper)."""
    table: dict[tuple[str, str | None, str], dict[str, Cell]] = defaultdict(dict)
    for g in groups:
        if g.phase != "test" or g.test_task is None or not g.runs:
            continue
        finals = final_returns(g, source, bins, last)
        table[(g.profile, g.train_task, g.test_task)][g.method] = Cell(g, finals, float(iqm(finals)), seed_std(finals, ddof))
    for cells in table.values():
        marked = bold_set({m: (c.iqm, c.std) for m, c in cells.items()})
        for m, c in cells.items():
            c.bold = m in marked
    return dict(table)


def _claim_values(
    table: dict[tuple[str, str | None, str], dict[str, Cell]], profile: str
) -> dict[tuple[str, str], dict[str, tuple[float, float]]]:
    """The rows of `profile` as the claims read them: (train, test) -> method -> (IQM, std)."""
    return {
        (k[1], k[2]): {m: (c.iqm, c.std) for m, c in cells.items()} for k, cells in table.items() if k[0] == profile and k[1] is not None
    }


# ---------------------------------------------------------------------------------------------
# output


def _row_order(key: tuple[str, str | None, str]) -> tuple[int, str]:
    names: list[tuple[str | None, str]] = [(r.train_task, r.test_task) for r in TABLE1_ROWS]
    try:
        return names.index((key[1], key[2])), ""
    except ValueError:
        return len(names), f"{key[1]}/{key[2]}"


def markdown_table(
    table: dict[tuple[str, str | None, str], dict[str, Cell]],
    profile: str,
    methods: Sequence[str],
    unstarted: dict[tuple[str, str | None, str, str], int] | None = None,
) -> str:
    """The Table-1 block of one profile; `unstarted` counts the runs of groups none of whose runs
    has finished, so those cells are marked rather than silently empty."""
    unstarted = unstarted or {}
    lines = [
        "| training task (N_train) | testing task (N_test) | " + " | ".join(METHOD_LABELS.get(m, m) for m in methods) + " |",
        "| --- | --- | " + " | ".join("---:" for _ in methods) + " |",
    ]
    notes = []
    for key in sorted((k for k in table if k[0] == profile), key=_row_order):
        cells = table[key]
        any_cell = next(iter(cells.values()))
        n_train = ""
        for c in cells.values():
            if c.group.method != "scratch" and c.group.runs:
                src = c.group.runs[0].config.get("init_from")
                if src and (Path(src) / CONFIG_NAME).exists():
                    n_train = f" ({format_steps(int(json.loads((Path(src) / 'config.json').read_text())['total_steps']))})"
                    break
        row = [f"{key[1] or '–'}{n_train}", f"{key[2]} ({format_steps(any_cell.group.total_steps)})"]
        for m in methods:
            cell = cells.get(m)
            if cell is None:
                waiting = unstarted.get((key[0], key[1], key[2], m), 0)
                row.append(f"unfinished (0/{waiting} seeds)" if waiting else "–")
                if waiting:
                    notes.append(f"{METHOD_LABELS.get(m, m)} on {key[2]}: no finished run yet")
                continue
            c = cell
            text = f"{c.iqm:.2f} ± {c.std:.2f}"
            if c.bold:
                text = f"**{text}**"
            if c.group.partial:
                text += f" ({len(c.group.runs)}/{len(c.group.runs) + len(c.group.unfinished)} seeds)"
                notes.append(f"{METHOD_LABELS.get(m, m)} on {key[2]}: {len(c.group.unfinished)} unfinished run(s) left out")
            row.append(text)
        lines.append("| " + " | ".join(row) + " |")
    if notes:
        lines += ["", "**Partial report**: " + "; ".join(notes) + "."]
    return "\n".join(lines)


def training_table(groups: Sequence[Group], profile: str, source: str, bins: int, ddof: int = DEFAULT_DDOF, n_resamples: int = 2000) -> str:
    """The training phase of one profile: per training task and method the final return (IQM ±
    std across seeds) and, in brackets, the step where the IQM curve first reaches 90 % of its
    final value (how fast it learned; – where the final IQM is not positive)."""
    trained = [g for g in groups if g.profile == profile and g.phase == "train"]
    methods = [m for m in METHODS if any(g.method == m for g in trained)]
    lines = [
        "| training task (N_train) | " + " | ".join(TRAINING_LABELS.get(m, METHOD_LABELS.get(m, m)) for m in methods) + " |",
        "| --- | " + " | ".join("---:" for _ in methods) + " |",
    ]
    for task in sorted({str(g.train_task) for g in trained}, key=lambda t: _row_order(("", t, ""))):
        row_groups = {g.method: g for g in trained if g.train_task == task}
        steps = next(iter(row_groups.values())).total_steps
        row = [f"{task} ({format_steps(steps)})"]
        for m in methods:
            g = row_groups.get(m)
            if g is None:
                row.append("–")
                continue
            if not g.runs:
                rc = running_curve(g, bins, n_resamples) if source == "train" else None
                so_far = ""
                if rc is not None and not np.isnan(rc.iqm).all():
                    last = int(np.nonzero(~np.isnan(rc.iqm))[0][-1])
                    so_far = f"{rc.iqm[last]:.2f} at {format_steps(int(round(rc.x[last])))}, "
                row.append(f"running ({so_far}0/{len(g.unfinished)} seeds finished)")
                continue
            finals = final_returns(g, source, bins)
            centre = float(iqm(finals))
            text = f"{centre:.2f} ± {seed_std(finals, ddof):.2f}"
            curve = group_curve(g, source, bins, n_resamples)
            reached = np.nonzero(curve.iqm >= 0.9 * centre)[0] if centre > 0 else np.array([], dtype=int)
            text += f" ({format_steps(int(round(curve.x[reached[0]])))})" if len(reached) else " (–)"
            n = len(g.runs) + len(g.unfinished)
            text += f", {len(g.runs)}/{n} seeds" if g.unfinished else f", {n} seed{'s' if n > 1 else ''}"
            row.append(text)
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


@dataclass(frozen=True)
class PaperCell:
    """One cell of a published table."""

    iqm: float
    std: float
    bold: bool
    """Printed in bold in the publication (transcribed, not re-derived)."""


PAPER_TABLE = REPO_ROOT / "docs" / "results" / "paper-table1.csv"
"""The paper's Table 1 (transcribed), `--compare paper`: found from the package, so from any
working directory of a source checkout or an editable install."""


def comparison_path(compare: str | Path) -> Path:
    """The file of `--compare`: `paper` is :data:`PAPER_TABLE`, anything else a path."""
    if str(compare) != "paper":
        return Path(compare)
    if not PAPER_TABLE.is_file():
        raise ReportError(
            f"`--compare paper` is docs/results/paper-table1.csv of the source repository, which this installation "
            f"({REPO_ROOT}) does not hold; pass the path of a copy of that file"
        )
    return PAPER_TABLE


def read_paper_table(path: str | Path) -> dict[tuple[str, str], dict[str, PaperCell]]:
    """A published table (CSV: train_task, test_task, method, iqm, std, bold; `#` comments), e.g.
    docs/results/paper-table1.csv (`paper`: :data:`PAPER_TABLE`). `bold` is 1 for the cells the
    publication prints in bold."""
    path = comparison_path(path)
    if not path.exists():
        paper = f"; the paper's Table 1 is `--compare paper` ({PAPER_TABLE})" if PAPER_TABLE.is_file() else ""
        raise ReportError(f"comparison table {shown_path(path)} does not exist{repo_hint(path)}{paper}")
    try:
        with open_capped(path, MAX_TABLE_BYTES, "comparison table", encoding="utf-8") as f:
            rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ReportError(f"cannot read comparison table {path}: {err}") from None
    out: dict[tuple[str, str], dict[str, PaperCell]] = defaultdict(dict)
    columns = "train_task,test_task,method,iqm,std,bold"
    if not rows:  # a file of another kind (one line: its header) compared with nothing, silently
        raise ReportError(f"comparison table {shown_path(path)} holds no rows of {columns}; is it the right file?")
    for i, r in enumerate(rows):
        try:
            bold = r["bold"].strip()
            if bold not in ("0", "1"):
                raise ValueError(f"bold must be 0 or 1, not {bold!r}")
            cell = PaperCell(float(r["iqm"]), float(r["std"]), bold == "1")
            if not (math.isfinite(cell.iqm) and math.isfinite(cell.std) and cell.std >= 0):
                raise ValueError("iqm and std must be finite numbers, std >= 0")
            key = (r["train_task"], r["test_task"])
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise ReportError(
                f"{path} row {i + 1}: expected columns {columns} ({type(err).__name__}: {err}); "
                "the bold column marks the cells the publication prints in bold"
            ) from None
        if r["method"] in out[key]:
            raise ReportError(f"{path} row {i + 1}: a second row for {r['method']} on {key[0]} -> {key[1]}")
        out[key][r["method"]] = cell
    return dict(out)


def published_claim_inputs(
    paper: dict[tuple[str, str], dict[str, PaperCell]],
) -> tuple[dict[tuple[str, str], dict[str, tuple[float, float]]], dict[tuple[str, str], set[str]]]:
    """A published table as :func:`mate.report.claims.judge` reads it: the (IQM, std) of each
    cell, and the methods printed in bold in each row."""
    values = {k: {m: (c.iqm, c.std) for m, c in row.items()} for k, row in paper.items()}
    bold = {k: {m for m, c in row.items() if c.bold} for k, row in paper.items()}
    return values, bold


def _labels(methods: Sequence[str], chosen: set[str]) -> str:
    """The labels of the `chosen` methods, in the order of `methods` (– for none)."""
    return ", ".join(METHOD_LABELS.get(m, m) for m in methods if m in chosen) or "–"


def _block_of(train_task: str | None, test_task: str) -> str | None:
    """The Table-1 block of a row (None for a row not in Table 1)."""
    return next((r.block for r in TABLE1_ROWS if (r.train_task, r.test_task) == (train_task, test_task)), None)


@dataclass(frozen=True)
class Agreement:
    """How one row of ours compares with the published one: whether our best method is bold in
    the paper, and whether the paper's best is bold in ours (None: not judged, see
    :func:`comparison_table`)."""

    ours_best_in_paper_bold: bool | None
    paper_best_in_our_bold: bool | None


def agreement_line(agreements: Sequence[Agreement]) -> str:
    """The two counts of a comparison, in one sentence."""
    judged = [a for a in agreements if a.ours_best_in_paper_bold is not None]
    first = sum(bool(a.ours_best_in_paper_bold) for a in judged)
    second = sum(bool(a.paper_best_in_our_bold) for a in judged)
    return (
        f"Our best method is bold in the paper in {first} of {len(judged)} rows, and the paper's best is bold in ours in "
        f"{second} of {len(judged)} (judged at the printed precision; rows where all our methods tie or some have no "
        "finished run are not counted; the paper's bold marks as published)."
    )


def compare_rows(
    table: dict[tuple[str, str | None, str], dict[str, Cell]],
    paper: dict[tuple[str, str], dict[str, PaperCell]],
    profile: str,
    methods: Sequence[str],
    blocks: Iterable[str] = (),
) -> list[tuple[tuple[str | None, str], list[str], Agreement]]:
    """Per row (ours, and the published rows of `blocks` and of the Table-1 blocks ours touch
    that have no run of ours yet) its cells as printed and its :class:`Agreement`, in Table-1
    order."""
    ours_keys = {(k[1], k[2]) for k in table if k[0] == profile}
    blocks = {*blocks, *(b for k in ours_keys if (b := _block_of(*k)) is not None)}
    not_run = {k for k in paper if k not in ours_keys and _block_of(*k) in blocks}
    out = []
    for key in sorted(ours_keys | not_run, key=lambda k: _row_order((profile, k[0], k[1]))):
        cells = table.get((profile, key[0], key[1]), {})
        pub = paper.get((str(key[0]), key[1]), {})
        row = [key[1]]
        for m in methods:
            c, ref = cells.get(m), pub.get(m)
            ours_text = f"{c.iqm:.{PRECISION}f}" if c else "–"
            row.append(f"{ours_text} / {ref.iqm:.{PRECISION}f}" if ref else (f"{ours_text} / –" if c else "–"))
        ours = {m: (c.iqm, c.std) for m, c in cells.items() if not math.isnan(c.iqm)}
        best, ours_bold = best_set({m: v for m, (v, _) in ours.items()}), bold_set(ours)
        bold = {m for m, ref in pub.items() if ref.bold}
        paper_best = best_set({m: ref.iqm for m, ref in pub.items()})
        tied = len(ours) > 1 and ours_bold == set(ours)  # every method within one std: no winner
        missing = [m for m in methods if m in pub and m not in ours] if ours else []
        judged = not (tied or missing or not best or not bold)
        agreement = Agreement(best <= bold if judged else None, paper_best <= ours_bold if judged else None)
        if not ours:
            best_text = "not run yet"
        elif missing:
            best_text = f"incomplete ({len(ours)} of {len(ours) + len(missing)} methods)"
        elif tied:
            best_text = "all tied"
        else:
            best_text = _labels(methods, best)
        verdict = {True: "yes", False: "no", None: "–"}
        row += [
            best_text,
            _labels(methods, bold),
            verdict[agreement.ours_best_in_paper_bold],
            _labels(methods, paper_best),
            _labels(methods, ours_bold),
            verdict[agreement.paper_best_in_our_bold],
        ]
        out.append((key, row, agreement))
    return out


def comparison_table(
    table: dict[tuple[str, str | None, str], dict[str, Cell]],
    paper: dict[tuple[str, str], dict[str, PaperCell]],
    profile: str,
    methods: Sequence[str],
    blocks: Iterable[str] = (),
) -> str:
    """Ours beside the published IQMs, both ways round: our best method(s) and the paper's bold
    ones (agree: every method with our best printed IQM is bold in the paper), and the paper's
    best and our bold ones (agree: the paper's best is bold in ours). Rows where all our methods
    tie (all bold at the printed precision) have no winner and are not counted; nor are rows where
    a method the paper reports has no finished run of ours yet. The published rows of `blocks`
    and of the blocks ours touch that have no run of ours are listed as not run yet."""
    lines = [
        "| testing task | "
        + " | ".join(f"{METHOD_LABELS.get(m, m)} ours / paper" for m in methods)
        + " | best ours | bold in paper | agree | best in paper | bold ours | agree |",
        "| --- | " + " | ".join("---:" for _ in methods) + " | --- | --- | --- | --- | --- | --- |",
    ]
    rows = compare_rows(table, paper, profile, methods, blocks)
    lines += ["| " + " | ".join(row) + " |" for _, row, _ in rows]
    return "\n".join([*lines, "", agreement_line([a for _, _, a in rows])])


def plot_curves(
    panels: list[tuple[str, dict[str, Curve]]],
    path: Path,
    ylabel: str,
    ncols: int = 3,
    label_overrides: dict[str, str] | None = None,
) -> list[Path]:
    """One subplot per panel (title, method -> curve); returns the PNG and PDF paths.
    `label_overrides` replaces METHOD_LABELS entries; curves of running groups are dashed."""
    names = {**METHOD_LABELS, **(label_overrides or {})}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    n = len(panels)
    ncols = max(1, min(ncols, n))
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), squeeze=False)
    for ax, (title, curves) in zip(list(axes.flat)[: len(panels)], panels, strict=True):
        for method, c in curves.items():
            colour = METHOD_COLOURS.get(method)
            label = names.get(method, method) + (" (running)" if c.running else "")
            ax.plot(c.x, c.iqm, label=label, color=colour, lw=1.5, ls="--" if c.running else "-")
            ax.fill_between(c.x, c.low, c.high, color=colour, alpha=0.2, lw=0)
        ax.set_title(title, fontsize=9)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: format_steps(int(v)) if v >= 0 else ""))
        ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    per_row = max(1, min(len(labels), 2 * ncols))  # a one-panel figure fits two labels per row
    legend_rows = math.ceil(len(labels) / per_row) if labels else 0
    fig.legend(handles, labels, loc="lower center", ncol=per_row, frameon=False, fontsize=8)
    fig.tight_layout(rect=(0, 0.07 * legend_rows / nrows, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        return save_figures(fig, [path.with_suffix(".png"), path.with_suffix(".pdf")], dpi=130)
    finally:
        plt.close(fig)


def write_report(
    paths: Sequence[str | Path],
    out_dir: str | Path,
    *,
    source: str = "train",
    bins: int = 100,
    n_resamples: int = 20_000,
    strict: bool = False,
    title: str = "MATE report",
    compare: str | Path | None = None,
    ddof: int = DEFAULT_DDOF,
) -> Path:
    """Read runs, write `report.md`, `results.json`, `curves.csv` and the figures into `out_dir`
    (each file atomically: a reader never sees a half-written one). `ddof` of the std across
    seeds (0: the population std, as the paper). A report that fails removes the output folders
    it created while they are still empty (a full disk left an empty `out_dir`)."""
    created = missing_folders(out_dir)
    try:
        return _write_report(
            paths, out_dir, source=source, bins=bins, n_resamples=n_resamples, strict=strict, title=title, compare=compare, ddof=ddof
        )
    except BaseException:
        remove_empty_folders(created)
        raise


def _write_report(
    paths: Sequence[str | Path],
    out_dir: str | Path,
    *,
    source: str,
    bins: int,
    n_resamples: int,
    strict: bool,
    title: str,
    compare: str | Path | None,
    ddof: int,
) -> Path:
    if source not in SOURCES:
        raise ReportError(f"unknown source {source!r}; valid sources: {', '.join(SOURCES)}")
    if bins < 1:
        raise ReportError("--bins must be at least 1")
    if isinstance(ddof, bool) or not isinstance(ddof, int) or ddof < 0:
        raise ReportError(f"--ddof must be a non-negative integer, got {ddof!r}")
    if not paths:
        raise ReportError("no run folders given; pass run folders or a grid output folder")
    paper = read_paper_table(compare) if compare is not None else None
    runs = find_runs(paths)
    groups = group_runs(runs, strict=strict)
    reportable = [g for g in groups if g.runs]
    started = source == "train" and any(len(r.episodes) for g in groups for r in g.unfinished)
    if not reportable and not started:
        raise ReportError(f"none of the {len(runs)} runs has finished (no summary.json) or logged an episode; nothing to report")
    out = check_output_folder(out_dir, ReportError)
    profiles = sorted({g.profile for g in groups})
    # every file this report may write, before any is: a link or other non-regular file in the
    # way is refused with nothing written (not figures beside an old report.md)
    figure_files = [out / f"{phase}-{profile}.{ext}" for profile in profiles for phase in ("finetune", "train") for ext in ("png", "pdf")]
    check_outputs([*figure_files, out / "curves.csv", out / "results.json", out / "report.md"])
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ReportError(f"cannot create the output folder {out}: {err.strerror or err}") from None
    table = table_cells(reportable, source, bins, ddof)
    table_last = table_cells(reportable, source, bins, ddof, last=LAST_WINDOWS)
    last_what = f"{LAST_WINDOWS} windows" if source == "train" else f"{LAST_WINDOWS} evaluations"
    # the Table-1 blocks any run belongs to (a training phase too): their rows not run yet are listed
    blocks = {r.block for r in TABLE1_ROWS for g in groups if r.train_task == g.train_task or r.test_task == g.test_task}
    methods = [m for m in METHODS if any(g.method == m for g in reportable)]
    ylabel = "return (sum over agents)"
    lines = [f"# {title}", ""]
    lines.append(
        f"{len(runs)} runs ({sum(r.finished for r in runs)} finished). Returns are {'training episodes (stochastic behaviour policy)' if source == 'train' else source.replace('-', ' ') + ' evaluations'}; "
        f"the final return of a seed is {'its last of ' + str(bins) + ' windows' if source == 'train' else 'its last evaluation'}. "
        f"Cells: IQM ± standard deviation across seeds (ddof {ddof}); bold: the highest IQM and every IQM within one standard deviation "
        "of it, judged at the printed precision. "
        f"Curves: IQM across seeds with stratified-bootstrap 95 % CIs ({n_resamples:,} resamples); dashed: a method none of whose "
        "runs has finished yet, drawn as far as its runs are."
    )
    results: dict[str, Any] = {"source": source, "bins": bins, "ddof": ddof, "last_windows": LAST_WINDOWS, "groups": []}
    curve_rows: list[list[Any]] = []
    for profile in profiles:
        lines += ["", f"## Fine-tuning (profile `{profile}`)", ""]
        if any(k[0] == profile for k in table):
            unstarted = {
                (g.profile, g.train_task, str(g.test_task), g.method): len(g.unfinished) for g in groups if g.phase == "test" and not g.runs
            }
            lines.append(markdown_table(table, profile, methods, unstarted))
            lines += ["", f"The same cells on the mean of each seed's last {last_what}:", ""]
            lines.append(markdown_table(table_last, profile, methods, unstarted))
            if paper is not None and compare is not None:
                lines += [
                    "",
                    f"### Against the published Table 1 ({comparison_path(compare).name})",
                    "",
                    comparison_table(table, paper, profile, methods, blocks),
                    "",
                    f"On the mean of the last {last_what}: "
                    + agreement_line([a for _, _, a in compare_rows(table_last, paper, profile, methods, blocks)]),
                ]
                published, bold = published_claim_inputs(paper)
                columns = [
                    ("the published table", published),
                    ("ours, final window", _claim_values(table, profile)),
                    (f"ours, last {last_what}", _claim_values(table_last, profile)),
                ]
                lines += [
                    "",
                    "### The paper's claims",
                    "",
                    "Each qualitative claim of the paper's Sec. 5.2 as a rule over the rows it is about (docs/evaluation.md, "
                    '"The paper\'s claims"), judged on the printed IQMs: it holds once enough rows agree, fails once too many '
                    "disagree, and is open until then.",
                    "",
                    claims_table(columns, bold),
                ]
                results.setdefault("claims", {})[profile] = judge_all(columns, bold)
        else:
            lines.append("(no finished testing-phase runs)")
        if any(g.profile == profile and g.phase == "train" for g in groups):
            lines += [
                "",
                f"## Training phase (profile `{profile}`)",
                "",
                "Final return (IQM ± std across seeds; in brackets the step where the IQM curve first reaches 90 % of it).",
                "",
                training_table(groups, profile, source, bins, ddof, min(n_resamples, 2000)),
            ]
        for phase in ("test", "train"):
            panels: list[tuple[str, dict[str, Curve]]] = []
            running = [g for g in groups if not g.runs and source == "train"]
            keys = sorted(
                {(g.train_task, g.test_task) for g in [*reportable, *running] if g.profile == profile and g.phase == phase},
                key=lambda k: _row_order(("", k[0], k[1] or "")),
            )
            for tt, te in keys:
                curves: dict[str, Curve] = {}
                for g in running:
                    if (g.profile, g.phase, g.train_task, g.test_task) == (profile, phase, tt, te):
                        rc = running_curve(g, bins, n_resamples)
                        if rc is not None:
                            curves[g.method] = rc
                for g in reportable:
                    if (g.profile, g.phase, g.train_task, g.test_task) == (profile, phase, tt, te):
                        c = group_curve(g, source, bins, n_resamples)
                        curves[g.method] = c
                        results["groups"].append(
                            {
                                "profile": profile,
                                "phase": phase,
                                "train_task": tt,
                                "test_task": te,
                                "method": g.method,
                                "seeds": [r.seed for r in g.runs],
                                "unfinished": [str(r.path) for r in g.unfinished],
                                "total_steps": g.total_steps,
                                "final_returns": final_returns(g, source, bins).tolist(),
                                "last_window_means": final_returns(g, source, bins, LAST_WINDOWS).tolist(),
                            }
                        )
                        for i in range(len(c.x)):
                            curve_rows.append(
                                [profile, phase, tt, te, g.method, float(c.x[i]), float(c.iqm[i]), float(c.low[i]), float(c.high[i])]
                            )
                curves = {m: curves[m] for m in METHODS if m in curves}
                panel_title = f"{tt} → {te}" if phase == "test" and tt else str(te if phase == "test" else tt)
                panels.append((panel_title, curves))
            if panels:
                name = f"{'finetune' if phase == 'test' else 'train'}-{profile}"
                plot_curves(panels, out / name, ylabel, label_overrides=TRAINING_LABELS if phase == "train" else None)
                what = "Fine-tuning" if phase == "test" else "Training"
                lines += ["", f"### {what} curves", "", f"![{what} curves, profile {profile}]({name}.png) ([PDF]({name}.pdf))"]
    diag_rows = diagnostics_rows(reportable)
    if diag_rows:
        lines += [
            "",
            "## Embedding diagnostics",
            "",
            'Last logged values, mean over seeds (docs/training.md, "Embedding diagnostics"): active units (latent '
            "dimensions whose posterior mean varies across the batch), KL of each latent dimension to the prior, and the "
            "held-out accuracy of a linear probe predicting the task variant from the embedding, beside the majority-class "
            "chance (tasks with several variants only).",
            "",
            diagnostics_table(diag_rows),
        ]
        results["diagnostics"] = diag_rows
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(["profile", "phase", "train_task", "test_task", "method", "step", "iqm", "ci_low", "ci_high"])
    w.writerows(curve_rows)
    atomic_write_text(out / "curves.csv", buf.getvalue())
    atomic_write_text(out / "results.json", json.dumps(results, indent=1) + "\n")
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")  # last: its presence means the rest is there
    return out / "report.md"
