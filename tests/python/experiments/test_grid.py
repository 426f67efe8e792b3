"""`mate grid`: the phase graph, the scheduler, skip and resume, and both backends on tiny budgets."""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from pathlib import Path

import fake_env
import pytest

import mate.envs as mate_envs
from mate.cli.app import main
from mate.config.table1 import find_row
from mate.errors import TrainingError
from mate.experiments import grid
from mate.experiments.protocol import Phase
from mate.training.loop import train

ROW = "lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop"
TINY = (("eval_episodes", 2), ("log_interval", 10**9), ("tensorboard", False))


def _spec(out: Path, methods=("scratch", "fine-tune", "mix-mate"), seeds=(0,), steps=600, **kw) -> grid.GridSpec:
    return grid.GridSpec(rows=(ROW,), methods=methods, seeds=seeds, out=str(out), train_steps=steps, test_steps=steps, overrides=TINY, **kw)


def _logs(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): p.read_text() for p in sorted(root.rglob("episodes.csv"))}


def test_select_rows_blocks_and_errors():
    assert len(grid.select_rows(["bpush"])) == 4 and len(grid.select_rows(["lbf"])) == 6
    assert len(grid.select_rows(["all"])) == 18
    assert grid.select_rows(["lbf-15x15-4p-6f", "lbf"])[0] == "lbf-8x8-4p-4f/lbf-15x15-4p-6f"
    with pytest.raises(TrainingError, match="valid rows"):
        grid.select_rows(["nope"])
    with pytest.raises(TrainingError, match="no rows"):
        grid.GridSpec(rows=())
    with pytest.raises(TrainingError, match="unknown method"):
        grid.GridSpec(rows=(ROW,), methods=("maml",))


def test_phases_share_training_runs():
    spec = grid.GridSpec(rows=tuple(grid.select_rows(["bpush"])), seeds=(0, 1), out="/tmp/x")
    phases = spec.phases()
    trains = [p for p in phases if p.kind == "train"]
    tests = [p for p in phases if p.kind == "test"]
    assert len(trains) == 4 * 2 and len(tests) == 4 * 5 * 2  # one training run per method and seed
    order = {p.run_dir: i for i, p in enumerate(phases)}
    assert len(order) == len(phases)
    for p in tests:
        dep = p.depends_on
        assert (dep is None) == (p.method == "scratch")
        if dep is not None:  # the training run shared by the rows (same folder), scheduled earlier
            assert dep.run_dir in order and order[dep.run_dir] < order[p.run_dir]
    assert [p.seed for p in phases] == sorted(p.seed for p in phases)  # seed-major
    # within a seed, by training task: the LBF rows of lbf-8x8-2p-2f (trained, then tested)
    # come before anything of lbf-8x8-4p-4f, so a grid stopped part-way has whole rows done
    lbf = grid.GridSpec(rows=tuple(grid.select_rows(["lbf"])), seeds=(0,), out="/tmp/x").phases()
    tasks = [p.table_row.train_task for p in lbf]
    assert tasks == sorted(tasks, key=["lbf-8x8-2p-2f", "lbf-8x8-4p-4f"].index) and len(lbf) == 2 * (4 + 3 * 5)
    first = lbf[: 4 + 3 * 5]
    assert [p.kind for p in first] == ["train"] * 4 + ["test"] * 15


def test_scheduler_respects_dependencies_capacity_and_failures(tmp_path):
    spec = _spec(tmp_path, methods=("scratch", "fine-tune", "ind-mate", "cen-mate"), seeds=(0, 1))
    phases = spec.phases()
    failing = {p.run_dir for p in phases if p.kind == "train" and p.method == "ind-mate" and p.seed == 1}
    started: list[Phase] = []
    finished: set[Path] = set()
    in_flight: list[Phase] = []
    peak = 0

    def submit(p: Phase) -> Phase:
        nonlocal peak
        dep = p.depends_on
        assert dep is None or dep.run_dir in finished, f"{p.label} started before {dep.label}"
        started.append(p)
        in_flight.append(p)
        peak = max(peak, len(in_flight))
        return p

    def wait_any(handles):
        first = handles[0]
        in_flight.remove(first)
        finished.add(first.run_dir)
        return [first], handles[1:]

    def result_of(p: Phase) -> grid.Outcome:
        return grid.Outcome(p.label, "failed" if p.run_dir in failing else "done", error="boom" if p.run_dir in failing else "")

    report = grid.schedule(phases, submit, wait_any, result_of, capacity=3)
    assert peak == 3
    assert report.count("failed") == 1 and report.count("blocked") == 1  # the ind-mate test phase of seed 1
    blocked = next(o for o in report.outcomes if o.status == "blocked")
    assert "test/" in blocked.label and "ind-mate/seed1" in blocked.label
    assert report.count("done") == len(phases) - 2 and not report.ok


def test_local_grid_runs_skips_and_resumes(tmp_path):
    spec = _spec(tmp_path / "a")
    phases = spec.phases()
    grid.record_spec(spec)
    # interrupt the mix-mate training phase part-way: the grid must resume it, not restart it
    mix_train = next(p for p in phases if p.kind == "train" and p.method == "mix-mate")
    with pytest.raises(KeyboardInterrupt):
        cfg = mix_train.config()
        cfg.save_interval = 200
        train(cfg, mix_train.run_dir, env_module=fake_env.interrupted_at(mate_envs, 400))
    assert (mix_train.run_dir / "checkpoint.pt").exists() and not mix_train.is_finished()
    assert dict(grid.status_table(phases))[mix_train.label] == "interrupted"
    report = grid.run_local(phases, workers=2)
    assert report.ok and report.count("done") == len(phases), report.outcomes
    assert all(p.is_finished() for p in phases)
    again = grid.run_local(phases, workers=1)
    assert again.count("skipped") == len(phases)
    # the same grid uninterrupted, in one process, gives the same episodes for every run
    ref = _spec(tmp_path / "b")
    assert grid.run_local(ref.phases(), workers=1).ok
    a, b = _logs(tmp_path / "a"), _logs(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) == len(phases)
    assert a == b


def test_grid_settings_must_match(tmp_path):
    spec = _spec(tmp_path, methods=("scratch",))
    grid.record_spec(spec)
    grid.record_spec(_spec(tmp_path, methods=("fine-tune",), seeds=(3,)))  # more rows/methods/seeds: fine
    recorded = json.loads((tmp_path / "grid.json").read_text())
    assert recorded["methods"] == ["scratch", "fine-tune"] and recorded["seeds"] == [0, 3]
    with pytest.raises(TrainingError, match=f"N_test of {ROW}: 600 there, 900 asked"):
        grid.record_spec(grid.GridSpec(rows=(ROW,), out=str(tmp_path), train_steps=600, test_steps=900, overrides=TINY))
    with pytest.raises(TrainingError, match="train_steps: 600 there, 700 asked"):
        grid.record_spec(_spec(tmp_path, steps=700))
    assert json.loads((tmp_path / "grid.json").read_text()) == recorded  # a refused grid changes nothing


def test_training_only_and_table1_grids_share_a_folder(tmp_path):
    other_row = "lbf-8x8-2p-2f/lbf-15x15-2p-2f-pen"  # same training task as ROW
    curves = grid.GridSpec(rows=(ROW, other_row), methods=("fine-tune",), out=str(tmp_path), train_steps=600, overrides=TINY, only="train")
    grid.record_spec(curves)
    assert json.loads((tmp_path / "grid.json").read_text())["test_budgets"] == {}
    # each row's Table-1 grid brings its own N_test; the training runs are the curves' runs
    first = grid.GridSpec(rows=(ROW,), methods=("fine-tune",), out=str(tmp_path), train_steps=600, test_steps=900, overrides=TINY)
    second = grid.GridSpec(rows=(other_row,), methods=("fine-tune",), out=str(tmp_path), train_steps=600, test_steps=1200, overrides=TINY)
    grid.record_spec(first)
    grid.record_spec(second)
    assert json.loads((tmp_path / "grid.json").read_text())["test_budgets"] == {ROW: 900, other_row: 1200}
    train_dirs = {p.run_dir for p in curves.phases()}
    assert {p.run_dir for p in first.phases() if p.kind == "train"} == train_dirs
    assert {p.run_dir for p in second.phases() if p.kind == "train"} == train_dirs
    with pytest.raises(TrainingError, match=f"N_test of {other_row}: 1200 there, 900 asked"):
        grid.record_spec(dataclasses.replace(second, test_steps=900))
    grid.record_spec(dataclasses.replace(curves, test_steps=5))  # a training-only grid has no N_test to disagree on


def test_grid_files_of_one_n_test_for_all_rows_are_read_per_row(tmp_path):
    legacy = {"train_steps": 600, "test_steps": None, "profile": "paper", "profile_overrides": [], "overrides": [list(kv) for kv in TINY]}
    (tmp_path / "grid.json").write_text(json.dumps({**legacy, "rows": [ROW], "methods": ["fine-tune"], "seeds": [0]}))
    paper_n_test = find_row(ROW).n_test
    with pytest.raises(TrainingError, match=f"N_test of {ROW}: {paper_n_test} there, 900 asked"):
        grid.record_spec(grid.GridSpec(rows=(ROW,), out=str(tmp_path), train_steps=600, test_steps=900, overrides=TINY))
    grid.record_spec(grid.GridSpec(rows=(ROW,), out=str(tmp_path), train_steps=600, overrides=TINY))
    assert json.loads((tmp_path / "grid.json").read_text())["test_budgets"] == {ROW: paper_n_test}
    (tmp_path / "grid.json").write_text("[1, 2]")
    with pytest.raises(TrainingError, match="not a grid's settings"):
        grid.record_spec(grid.GridSpec(rows=(ROW,), out=str(tmp_path), train_steps=600, overrides=TINY))


def test_finished_run_with_other_settings_is_not_reused(tmp_path):
    spec = _spec(tmp_path, methods=("scratch",))
    (p,) = spec.phases()
    assert grid.execute(p).status == "done"
    other = Phase("test", ROW, "scratch", 0, str(tmp_path), 600, 600, "paper", (), (*TINY, ("lr", 0.1)))
    o = grid.execute(other)
    assert o.status == "failed" and "other settings" in o.error and "lr" in o.error
    longer = Phase("test", ROW, "scratch", 0, str(tmp_path), 600, 1200, "paper", (), TINY)
    assert "finished at 600, asked for 1200" in grid.execute(longer).error


def test_ray_address_errors_are_fast_and_clear():
    start = time.perf_counter()
    with pytest.raises(TrainingError, match="unreachable"):
        grid.check_ray_address("127.0.0.1:1", timeout_s=2)
    with pytest.raises(TrainingError, match="HOST:PORT"):
        grid.check_ray_address("nonsense")
    with pytest.raises(TrainingError, match="valid port"):
        grid.check_ray_address("10.0.0.1:abc")
    assert time.perf_counter() - start < 10
    grid.check_ray_address("auto")


def test_cli_grid_dry_run_and_bad_ray(tmp_path, capsys):
    out = tmp_path / "g"
    assert main(["grid", "--rows", "bpush-large-2ag", "--seeds", "2", "--out", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "1 rows x 5 methods x 2 seeds = 18 phases, 18 to run" in text and "to run       train/bpush-small-2ag/mix-mate/seed1" in text
    assert not out.exists()
    assert main(["grid", "--rows", "bpush-large-2ag", "--out", str(out), "--ray", "127.0.0.1:1"]) == 2
    assert "unreachable" in capsys.readouterr().err and not out.exists()


def test_ray_backend_on_a_tiny_grid(tmp_path):
    pytest.importorskip("ray")
    spec = _spec(tmp_path / "ray", methods=("scratch", "fine-tune"))
    report = grid.run_ray(spec.phases(), "local", cpus_per_run=1, num_cpus=2)
    assert report.ok and report.count("done") == 3, report.outcomes
    ref = _spec(tmp_path / "local", methods=("scratch", "fine-tune"))
    assert grid.run_local(ref.phases(), workers=1).ok
    assert _logs(tmp_path / "ray") == _logs(tmp_path / "local")


# ---------------------------------------------------------------------------------------------
# the grid folder: one grid at a time, atomic files, progress after a kill

CLI_TINY = ["--eval-episodes", "2", "--log-interval", "1e9", "--no-tensorboard", "--no-progress"]


def _cli_grid(out: Path, *extra: str) -> list[str]:
    return ["grid", "--rows", ROW, "--seed-list", "0", "--train-steps", "600", "--test-steps", "600", "--out", str(out), *CLI_TINY, *extra]


def test_a_second_grid_into_the_same_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "g"
    with grid.lock_grid(out):  # as a first `mate grid --out g` would hold it
        assert main(_cli_grid(out, "--methods", "scratch", "--workers", "1")) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"mate: error: grid folder {out} is in use by another process (pid ") and err.count("\n") == 1
        assert sorted(p.name for p in out.iterdir()) == [".lock"]  # nothing was run or written
    assert main(_cli_grid(out, "--methods", "scratch", "--workers", "1")) == 0  # released: runs


def test_grid_files_are_atomic_and_report_progress(tmp_path, capsys):
    out = tmp_path / "g"
    out.mkdir()
    (out / "grid.json.x1y2.tmp").write_text("{")  # left by a killed write
    assert main(_cli_grid(out, "--methods", "scratch", "fine-tune", "--workers", "1")) == 0
    assert "3 phases: 3 done" in capsys.readouterr().out
    assert not list(out.glob("*.tmp"))
    status = json.loads((out / grid.STATUS_FILE).read_text())
    assert status["counts"] == {"done": 3} and len(status["phases"]) == 3
    assert all(Path(p["run_dir"]).is_dir() for p in status["phases"].values())
    assert json.loads((out / grid.GRID_FILE).read_text())["methods"] == ["scratch", "fine-tune"]
    assert main(_cli_grid(out, "--methods", "scratch", "fine-tune", "--workers", "1")) == 0
    assert "3 phases: 0 done, 3 skipped" in capsys.readouterr().out
    assert json.loads((out / grid.STATUS_FILE).read_text())["counts"] == {"skipped": 3}


def test_a_killed_grid_makes_progress_when_run_again(tmp_path):
    """kill -9 the grid at some point of its first phase; running the same command again finishes
    every phase (whatever the kill interrupted: a checkpoint write, a log row, the grid's files)."""
    import signal
    import subprocess
    import sys

    out = tmp_path / "g"
    argv = [sys.executable, "-m", "mate", *_cli_grid(out, "--methods", "scratch", "fine-tune", "--workers", "1", "--save-interval", "100")]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    first = None
    while time.monotonic() < deadline and proc.poll() is None:
        first = next(iter(sorted(out.rglob("checkpoint.pt"))), None) if out.exists() else None
        if first is not None:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert first is not None, proc.stderr.read().decode() if proc.stderr else ""
    res = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 failed, 0 blocked" in res.stdout, res.stdout
    status = json.loads((out / grid.STATUS_FILE).read_text())
    assert set(status["counts"]) <= {"done", "skipped"} and sum(status["counts"].values()) == 3
    assert not list(out.rglob("*.tmp"))


def test_training_phases_only():
    from mate.errors import TrainingError
    from mate.experiments.grid import GridSpec

    rows = ("bpush-small-2ag/bpush-medium-2ag", "bpush-small-2ag/bpush-large-2ag")
    spec = GridSpec(rows=rows, methods=("scratch", "fine-tune", "mix-mate"), seeds=(0, 1), only="train")
    phases = spec.phases()
    # one shared training run per (method with a training phase, seed): the rows share them
    assert sorted((p.kind, p.method, p.seed) for p in phases) == [("train", m, s) for m in ("fine-tune", "mix-mate") for s in (0, 1)]
    assert len(GridSpec(rows=rows, methods=("scratch", "fine-tune", "mix-mate"), seeds=(0, 1)).phases()) == 4 + 2 * 3 * 2
    with pytest.raises(TrainingError, match="no phases"):
        GridSpec(rows=rows, methods=("scratch",), only="train").phases()
    with pytest.raises(TrainingError, match="phase selection"):
        GridSpec(rows=rows, only="test")


# ---------------------------------------------------------------------------------------------
# stopping a grid: SIGTERM checkpoints the running phases; a killed grid leaves no orphans


def _children(pid: int) -> list[int]:
    """Pool workers (multiprocessing `spawn` children, not the resource tracker) of `pid`."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid and b"spawn_main" in cmdline and b"resource_tracker" not in cmdline:
            found.append(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _start_long_grid(out: Path):
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "mate", "grid", "--rows", ROW, "--methods", "fine-tune", "ind-mate", "--seed-list", "0"]
    cmd += ["--phases", "train", "--train-steps", "5M", "--workers", "2", "--out", str(out), "--save-seconds", "1e6", *CLI_TINY]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    runs = [out / "train" / "lbf-8x8-2p-2f" / m / "seed0" for m in ("fine-tune", "ind-mate")]
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:  # both runs are inside their training loops
        if all((r / "episodes.csv").is_file() and len((r / "episodes.csv").read_text().splitlines()) > 5 for r in runs):
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.5)
    else:
        proc.kill()
        pytest.fail("the grid's runs did not start within 240 s")
    workers = _children(proc.pid)
    assert len(workers) == 2
    return proc, runs, workers


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_sigterm_to_the_grid_checkpoints_its_runs_and_stops(tmp_path):
    import signal

    out = tmp_path / "g"
    proc, runs, workers = _start_long_grid(out)
    proc.send_signal(signal.SIGTERM)  # the grid process only, as `kill PID` does
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "mate: grid stopped (SIGTERM)" in err and "continue by running the same command again: `mate grid --rows" in err
    status = json.loads((out / grid.STATUS_FILE).read_text())
    assert status["counts"] == {"interrupted": 2}
    for run in runs:
        assert (run / "checkpoint.pt").is_file() and not (run / "summary.json").exists()
        assert "checkpoint saved" in status["phases"][str(run.relative_to(out))]["error"]
    assert not any(_alive(w) for w in workers)


@pytest.mark.skipif(not Path("/proc/self/stat").exists() or not __import__("sys").platform.startswith("linux"), reason="Linux")
def test_a_killed_grid_leaves_no_worker_training_on(tmp_path):
    import signal

    out = tmp_path / "g"
    proc, runs, workers = _start_long_grid(out)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)  # (not communicate: the orphaned workers hold its pipes until they exit)
    deadline = time.monotonic() + 120
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not any(_alive(w) for w in workers), "pool workers outlived the killed grid"
    for run in runs:  # each orphaned run got SIGTERM from the kernel and checkpointed
        assert (run / "checkpoint.pt").is_file()
    proc.communicate(timeout=30)


def _record(grid_dir: Path, record: Path, labels, *, weights: bool = False) -> None:
    """What a reproduction commits of the runs `labels` (`grid.write_record`, the one writer);
    without `weights` as it was before trained weights were recorded (config.json, eval.csv and
    summary.json only)."""
    for label in grid.write_record(grid_dir, record):
        if label not in labels:
            shutil.rmtree(record / label)
        elif not weights:
            (record / label / "source.pt").unlink(missing_ok=True)


def test_the_record_holds_each_run_s_small_files_and_a_finished_run_is_never_overwritten_by_a_rerun(tmp_path, capsys):
    spec = _spec(tmp_path / "a", methods=("scratch", "fine-tune"))
    assert grid.run_local(spec.phases(), workers=1).ok
    labels = sorted(p.label for p in spec.phases())
    record = tmp_path / "record"
    assert sorted(grid.write_record(tmp_path / "a", record)) == labels
    for label in labels:
        kept = {"config.json", "eval.csv", "summary.json"} | ({"source.pt"} if label.startswith("train/") else set())
        assert {f.name for f in (record / label).iterdir()} == kept, label
        for name in kept:
            assert (record / label / name).read_bytes() == (tmp_path / "a" / label / name).read_bytes()
    # a rerun that has not finished yet: the finished record stays as it is
    rerun = tmp_path / "a" / labels[0]
    (rerun / "summary.json").unlink()
    (rerun / "eval.csv").write_text("step\n")
    assert labels[0] not in grid.write_record(tmp_path / "a", record)
    assert (record / labels[0] / "eval.csv").read_bytes() != b"step\n"
    # an unfinished run with no finished record is recorded as far as it is (its curve so far)
    (record / labels[0] / "summary.json").unlink()
    assert labels[0] in grid.write_record(tmp_path / "a", record)
    assert (record / labels[0] / "eval.csv").read_text() == "step\n" and not (record / labels[0] / "summary.json").exists()
    # a link in a run folder is refused, not followed
    (tmp_path / "a" / labels[1] / "eval.csv").unlink()
    (tmp_path / "a" / labels[1] / "eval.csv").symlink_to(tmp_path / "a" / labels[0] / "config.json")
    with pytest.raises(TrainingError, match="is not a regular file"):
        grid.write_record(tmp_path / "a", tmp_path / "other")
    # the CLI
    assert main(["record", str(tmp_path / "missing"), "--to", str(record)]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "a" / labels[1] / "eval.csv").unlink()
    assert main(["record", str(tmp_path / "a"), "--to", str(tmp_path / "cli")]) == 0
    assert f"record: {len(labels)} runs of" in capsys.readouterr().out


def test_restoring_clears_a_leftover_run_but_not_a_foreign_file(tmp_path):
    spec = _spec(tmp_path / "a", methods=("fine-tune",))
    assert grid.run_local(spec.phases(), workers=1).ok
    record = tmp_path / "record"
    _record(tmp_path / "a", record, [p.label for p in spec.phases() if p.kind == "train"], weights=True)
    fresh = _spec(tmp_path / "b", methods=("fine-tune",))
    to_run, on_record = grid.split_on_record(fresh.phases(), record)
    train_dir = on_record[0].run_dir
    (train_dir / "tb").mkdir(parents=True)  # a run killed before its first checkpoint
    (train_dir / "episodes.csv").write_text("partial\n")
    (train_dir / "notes.txt").write_text("mine\n")
    with pytest.raises(TrainingError, match="notes.txt, which is no run file; remove it to restore"):
        grid.restore_sources(to_run, on_record, record)
    assert (train_dir / "notes.txt").is_file() and (train_dir / "episodes.csv").is_file()  # nothing removed
    (train_dir / "notes.txt").unlink()
    assert grid.restore_sources(to_run, on_record, record) == on_record
    assert {f.name for f in train_dir.iterdir()} == {"config.json", "eval.csv", "source.pt", "summary.json"}


def test_phases_finished_on_record_are_not_run_again_unless_a_phase_that_runs_needs_their_checkpoint(tmp_path, capsys):
    spec = _spec(tmp_path / "a")
    assert grid.run_local(spec.phases(), workers=1).ok
    labels = [p.label for p in spec.phases()]
    assert sorted(labels) == sorted(
        ["train/lbf-8x8-2p-2f/fine-tune/seed0", "train/lbf-8x8-2p-2f/mix-mate/seed0"]
        + [f"test/lbf-8x8-2p-2f--lbf-10x10-2p-2f-coop/{m}/seed0" for m in ("scratch", "fine-tune", "mix-mate")]
    )
    full = tmp_path / "record-full"
    _record(tmp_path / "a", full, labels)
    # a new machine: an empty grid folder; everything is on record, nothing runs
    fresh = _spec(tmp_path / "b")
    to_run, on_record = grid.split_on_record(fresh.phases(), full)
    assert to_run == [] and sorted(p.label for p in on_record) == sorted(labels)
    # only the training phases and scratch are on record: the fine-tuning phases run, so their
    # training phases run again too (their checkpoints are not on record); scratch does not
    partial = tmp_path / "record-partial"
    _record(tmp_path / "a", partial, [lbl for lbl in labels if lbl.startswith("train/") or "/scratch/" in lbl])
    to_run, on_record = grid.split_on_record(fresh.phases(), partial)
    assert [p.label for p in on_record] == ["test/lbf-8x8-2p-2f--lbf-10x10-2p-2f-coop/scratch/seed0"]
    assert sorted(p.label for p in to_run) == sorted(lbl for lbl in labels if "/scratch/" not in lbl)
    # a training-only grid needs no checkpoint: its training phases are on record
    curves = dataclasses.replace(fresh, only="train")
    assert grid.split_on_record(curves.phases(), partial)[0] == []
    # a finished local run is this grid's own: the record does not replace it
    assert grid.split_on_record(spec.phases(), full) == (spec.phases(), [])
    # the CLI: counts and the dry-run list
    args = ["grid", "--rows", ROW, "--methods", "scratch", "fine-tune", "mix-mate", "--seed-list", "0", "--train-steps", "600"]
    args += [
        "--test-steps",
        "600",
        "--eval-episodes",
        "2",
        "--log-interval",
        "1000000000",
        "--no-tensorboard",
        "--out",
        str(tmp_path / "c"),
    ]
    assert main([*args, "--on-record", str(partial), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "5 phases, 4 to run, 1 finished on record in" in text and "on record    test/lbf-8x8-2p-2f--lbf-10x10-2p-2f-coop/scratch" in text
    assert main([*args, "--on-record", str(full)]) == 0
    assert "0 phases: 0 done" in capsys.readouterr().out and not list((tmp_path / "c").rglob("episodes.csv"))
    assert main([*args, "--on-record", str(tmp_path / "missing"), "--dry-run"]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_a_record_with_trained_weights_fine_tunes_on_a_new_machine_without_training_again(tmp_path, capsys):
    """A reproduction commits each training run's source.pt beside config.json and summary.json:
    a new machine's grid then runs only the testing phases, from the recorded weights, and gets
    what the first machine got, bit for bit."""
    spec = _spec(tmp_path / "a", methods=("fine-tune", "mix-mate"))
    assert grid.run_local(spec.phases(), workers=1).ok
    trains = [p.label for p in spec.phases() if p.kind == "train"]
    tests = [p.label for p in spec.phases() if p.kind == "test"]
    record = tmp_path / "record"
    _record(tmp_path / "a", record, trains, weights=True)
    to_run, on_record = grid.split_on_record(_spec(tmp_path / "b", methods=("fine-tune", "mix-mate")).phases(), record)
    assert sorted(p.label for p in to_run) == sorted(tests) and sorted(p.label for p in on_record) == sorted(trains)
    args = ["grid", "--rows", ROW, "--methods", "fine-tune", "mix-mate", "--seed-list", "0", "--train-steps", "600"]
    args += ["--test-steps", "600", "--eval-episodes", "2", "--log-interval", "1000000000", "--no-tensorboard"]
    assert main([*args, "--out", str(tmp_path / "b"), "--on-record", str(record)]) == 0
    out = capsys.readouterr().out
    assert out.count("restored   train/") == 2 and "2 phases: 2 done" in out
    b = tmp_path / "b"
    assert not list((b / "train").rglob("episodes.csv")), "a training phase ran again"
    assert not list((b / "train").rglob("checkpoint.pt"))
    for label in tests:  # the same fine-tuning, from the recorded weights
        assert (b / label / "episodes.csv").read_text() == (tmp_path / "a" / label / "episodes.csv").read_text()
        assert (b / label / "eval.csv").read_text() == (tmp_path / "a" / label / "eval.csv").read_text()
    # a restored training run can be loaded, not continued: a resume is refused and loses nothing
    restored = b / trains[0]
    with pytest.raises(TrainingError, match="can be fine-tuned from, not continued"):
        train(None, restored, resume=True)
    assert (restored / "source.pt").is_file() and (restored / "summary.json").is_file()
    # the grid again: everything finished here, nothing restored or run
    assert main([*args, "--out", str(b), "--on-record", str(record)]) == 0
    out = capsys.readouterr().out
    assert "restored   train/" not in out and "4 phases: 0 done, 4 skipped" in out


def test_a_local_checkpoint_of_a_recorded_training_run_continues_here(tmp_path):
    """A training run this folder holds a checkpoint of is continued, not replaced by the record."""
    spec = _spec(tmp_path / "a", methods=("fine-tune",))
    assert grid.run_local(spec.phases(), workers=1).ok
    label = "train/lbf-8x8-2p-2f/fine-tune/seed0"
    record = tmp_path / "record"
    _record(tmp_path / "a", record, [label], weights=True)
    fresh = _spec(tmp_path / "b", methods=("fine-tune",))
    here = fresh.phases()[0]
    assert here.label == label
    here.run_dir.mkdir(parents=True)
    (here.run_dir / "checkpoint.pt").write_bytes((tmp_path / "a" / label / "checkpoint.pt").read_bytes())
    to_run, on_record = grid.split_on_record(fresh.phases(), record)
    assert label in [p.label for p in to_run] and on_record == []
    assert grid.restore_sources(to_run, on_record, record) == []


def test_a_record_with_other_settings_is_a_clear_error(tmp_path):
    spec = _spec(tmp_path / "a", methods=("fine-tune",))
    assert grid.run_local(spec.phases(), workers=1).ok
    record = tmp_path / "record"
    _record(tmp_path / "a", record, [p.label for p in spec.phases()])
    other = dataclasses.replace(spec, out=str(tmp_path / "b"), overrides=(*TINY, ("lr", 0.1)))
    with pytest.raises(
        TrainingError, match=r"record/train/lbf-8x8-2p-2f/fine-tune/seed0 holds a finished run with other settings .*'lr': 0.1"
    ):
        grid.split_on_record(other.phases(), record)
    longer = dataclasses.replace(spec, out=str(tmp_path / "b"), train_steps=1200)
    with pytest.raises(TrainingError, match="finished at 600, asked for 1200"):
        grid.split_on_record(longer.phases(), record)


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_grid_of_one_worker_stopped_by_a_signal_exits_128_plus_it_and_names_its_command(tmp_path, signame):
    """With --workers 1 the phase runs in the grid's process, whose training loop takes the
    signal: the grid exited 130 for a SIGTERM and named no command to continue."""
    import shlex
    import signal
    import subprocess
    import sys

    signum = getattr(signal, signame)
    out = tmp_path / "g"
    args = ["grid", "--rows", ROW, "--methods", "fine-tune", "--seed-list", "0", "--phases", "train", "--train-steps", "5M"]
    args += ["--workers", "1", "--out", str(out), "--save-seconds", "1e6", *CLI_TINY]
    proc = subprocess.Popen([sys.executable, "-m", "mate", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    episodes = out / "train" / "lbf-8x8-2p-2f" / "fine-tune" / "seed0" / "episodes.csv"
    deadline = time.monotonic() + 240
    while not (episodes.is_file() and len(episodes.read_text().splitlines()) > 5):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.5)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, err
    assert "mate: error" not in err
    named = err.split("continue by running the same command again: `", 1)[1].split("`", 1)[0]
    assert shlex.split(named) == ["mate", *args]
