"""Smoke tests on the real environments, through the `mate` CLI: every registered task trains with
every algorithm (a subset per task, each task and each algorithm covered), and every Table-1 row
runs train → fine-tune end to end (each method covered), at a tiny budget.

They check the plumbing (sizes, presets, run folders, checkpoints), not learning. Skipped when
`mate._core` is not built.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402
import torch  # noqa: E402

from mate.config.registry import ALGORITHMS, METHODS  # noqa: E402
from mate.config.table1 import TABLE1_ROWS  # noqa: E402
from mate.training.checkpoint import load_checkpoint  # noqa: E402

torch.set_num_threads(1)


def _tasks() -> list[str]:
    try:
        import mate.envs as me

        return [t.id for t in me.list_tasks()]
    except Exception:
        return []


TASKS = _tasks()
needs_core = pytest.mark.skipif(not TASKS, reason="mate._core is not built")
STEPS = 200  # 2 envs x 5 steps per update: 20 updates
TINY = ["--num-envs", "2", "--eval-episodes", "1", "--no-progress"]


def _cli(argv: list[str]) -> None:
    from mate import cli

    assert cli.main(argv) == 0, argv


def _check_run(run: Path, task: str, algorithm: str, steps: int) -> dict:
    """The run folder holds the config, the returns logs and a checkpoint at `steps`."""
    for name in ("config.json", "episodes.csv", "eval.csv", "metrics.csv", "checkpoint.pt", "summary.json"):
        assert (run / name).is_file(), f"{run} lacks {name}"
    cfg = json.loads((run / "config.json").read_text())
    assert (cfg["task"], cfg["algorithm"]) == (task, algorithm)
    header = next(csv.reader(open(run / "episodes.csv")))
    assert header[:5] == ["step", "env", "variant", "length", "return"] and header[5].startswith("return_agent_")
    modes = [row["mode"] for row in csv.DictReader(open(run / "eval.csv"))]
    assert modes == ["stochastic", "greedy"]
    ckpt = load_checkpoint(run)
    assert ckpt["counters"]["global_step"] == steps and ckpt["env_spec"]["task"] == task
    return cfg


@needs_core
@pytest.mark.parametrize("index,task", list(enumerate(TASKS)), ids=TASKS)
def test_every_task_trains_from_the_cli(tmp_path, index, task):
    algorithm = ALGORITHMS[index % len(ALGORITHMS)]  # every algorithm on 6 of the 24 tasks
    run = tmp_path / "run"
    argv = ["train", "--task", task, "--algorithm", algorithm, "--steps", str(STEPS), "--run-dir", str(run), *TINY]
    if index % 8:  # TensorBoard on a few runs only (its writer is slow to start)
        argv.append("--no-tensorboard")
    _cli(argv)
    _check_run(run, task, algorithm, STEPS)
    if not index % 8:
        assert any((run / "tb").iterdir())


def test_every_task_and_method_is_covered():
    if TASKS:
        assert set(TASKS) == {r.train_task for r in TABLE1_ROWS} | {r.test_task for r in TABLE1_ROWS}
    assert len(TABLE1_ROWS) >= len(METHODS)


@needs_core
@pytest.mark.parametrize("index,row", list(enumerate(TABLE1_ROWS)), ids=[r.name for r in TABLE1_ROWS])
def test_table1_row_runs_end_to_end(tmp_path, index, row):
    method = METHODS[index % len(METHODS)]  # every method on 3-4 of the 18 rows
    out = tmp_path / "table1"
    argv = ["table1-row", "--row", row.name, "--method", method, "--seed", "1", "--out", str(out)]
    _cli([*argv, "--train-steps", str(STEPS), "--test-steps", str(STEPS), "--no-tensorboard", *TINY])
    algorithm = "maa2c" if method in ("scratch", "fine-tune") else method
    test_dir = out / "test" / f"{row.train_task}--{row.test_task}" / method / "seed1"
    test_cfg = _check_run(test_dir, row.test_task, algorithm, STEPS)
    assert test_cfg["maa2c"]["lr"] == row.test[method].lr and test_cfg["maa2c"]["entropy_coef"] == row.test[method].entropy_coef
    train_dir = out / "train" / row.train_task / method / "seed1"
    if method == "scratch":
        assert test_cfg["init_from"] is None and not train_dir.exists()
        return
    _check_run(train_dir, row.train_task, algorithm, STEPS)
    assert Path(test_cfg["init_from"]) == train_dir
    assert test_cfg["mate"]["frozen"] is (algorithm != "maa2c")
    if algorithm != "maa2c":  # the frozen MATE modules are the trained ones
        trained, tuned = load_checkpoint(train_dir)["mate"], load_checkpoint(test_dir)["mate"]
        assert all(torch.equal(trained[k], tuned[k]) for k in trained)
    # running the same command again reuses both finished phases
    _cli([*argv, "--train-steps", str(STEPS), "--test-steps", str(STEPS), "--no-tensorboard", *TINY])
    assert load_checkpoint(test_dir)["counters"]["global_step"] == STEPS


@needs_core
def test_fine_tune_command(tmp_path):
    src, dst = tmp_path / "src", tmp_path / "dst"
    _cli(
        [
            "train",
            "--task",
            "lbf-8x8-2p-2f",
            "--algorithm",
            "cen-mate",
            "--steps",
            str(STEPS),
            "--run-dir",
            str(src),
            "--no-tensorboard",
            *TINY,
        ]
    )
    _cli(["fine-tune", "--from", str(src), "--task", "lbf-15x15-2p-4f", "--steps", "100", "--run-dir", str(dst), "--no-tensorboard", *TINY])
    cfg = _check_run(dst, "lbf-15x15-2p-4f", "cen-mate", 100)
    assert cfg["init_from"] == str(src) and cfg["mate"]["frozen"]
    # sizes that do not fit: a clear error, exit code 2, nothing written
    from mate import cli

    bad = tmp_path / "bad"
    assert cli.main(["fine-tune", "--from", str(src), "--task", "lbf-8x8-4p-4f", "--steps", "100", "--run-dir", str(bad), *TINY]) == 2
    assert not bad.exists() or not any(bad.iterdir())
