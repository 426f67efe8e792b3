"""Training throughput: wall time, env-steps/s and the MATE overhead (the paper's runtime table).

Trains `--steps` env steps (default 100k) on RWARE tiny-2ag and tiny-4ag with MAA2C and each MATE
variant at the paper's settings (10 envs x 5 steps, the same networks, no evaluation, one
checkpoint at the end), then a throughput setting with more parallel envs (default 64). Prints one
row per run and each variant's overhead relative to MAA2C on the same task and env count.

    .venv/bin/python benchmarks/bench_training.py                     # the full table
    .venv/bin/python benchmarks/bench_training.py --steps 20k --repeats 3 --tasks rware-tiny-2ag

Both wall-clock and process CPU time are reported: on a shared machine the wall time includes
time spent waiting for a core, the CPU time does not (it still grows when a sibling hyperthread
is busy). `--repeats K` keeps the fastest of K runs of each configuration, the usual way to read
through noise from other processes. Torch runs on one thread (`torch.set_num_threads(1)`), the
training default.

`--baseline DIR` also times the package found in DIR (e.g. an older `python/` tree: `git
worktree add /tmp/old HEAD~3`, then `--baseline /tmp/old/python`), alternating baseline and
current runs configuration by configuration, each in a fresh process with its own warm-up, and
prints the speed-up beside each row: on a shared machine only ratios measured this way compare.

`--process` also times a whole `mate train` process of `--steps` steps (MAA2C, RWARE tiny-2ag,
defaults otherwise: start-up and imports, the training loop, the final evaluation and the
checkpoint) against the training loop's own wall time from that run's summary.json.

This is a benchmark that prints figures, not a test; `--json PATH` also writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from mate.config import ALGORITHMS, make_config, parse_steps  # the same names before and after the move to config/

try:
    from mate.training.loop import train
except ImportError:  # a baseline tree from before the package was split by stage
    from mate.train import train  # type: ignore[no-redef]

PAPER_ENVS = 10


def run_once(task: str, algorithm: str, steps: int, num_envs: int, root: Path, seed: int) -> dict[str, float]:
    """One training run; wall and CPU seconds of `train()` and the steps it made."""
    cfg = make_config(
        task,
        algorithm,
        total_steps=steps,
        seed=seed,
        num_envs=num_envs,
        eval_episodes=0,
        tensorboard=False,
        log_interval=10**12,
    )
    run_dir = Path(tempfile.mkdtemp(prefix=f"{task}-{algorithm}-{num_envs}-", dir=root))
    cpu0, wall0 = time.process_time(), time.perf_counter()
    result = train(cfg, run_dir)
    return {"wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0, "steps": result.global_step}


_CHILD = """
import json, sys, tempfile, time, torch
from pathlib import Path
sys.path.insert(0, sys.argv[1])
sys.path.insert(0, sys.argv[2])
import bench_training as b
torch.set_num_threads(1)
root = Path(tempfile.mkdtemp(prefix="mate-bench-"))
b.run_once(sys.argv[3], "mix-mate", 1000, b.PAPER_ENVS, root, int(sys.argv[7]))  # warm-up
print(json.dumps(b.run_once(sys.argv[3], sys.argv[4], int(sys.argv[5]), int(sys.argv[6]), root, int(sys.argv[7]))))
"""


def run_in_process(package_dir: str, task: str, algorithm: str, steps: int, num_envs: int, seed: int) -> dict[str, float]:
    """`run_once` in a fresh interpreter that imports `mate` from `package_dir`."""
    here = str(Path(__file__).resolve().parent)
    cmd = [sys.executable, "-c", _CHILD, here, package_dir, task, algorithm, str(steps), str(num_envs), str(seed)]
    env = dict(os.environ, PYTHONPATH=package_dir)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def run_process(task: str, steps: int, root: Path, seed: int) -> dict[str, float]:
    """A whole `mate train` process: its wall time and the loop's wall time from summary.json."""
    run_dir = Path(tempfile.mkdtemp(prefix="process-", dir=root)) / "run"
    cmd = [sys.executable, "-m", "mate", "train", "--task", task, "--algorithm", "maa2c", "--steps", str(steps), "--seed", str(seed)]
    cmd += ["--run-dir", str(run_dir), "--no-progress", "--no-tensorboard"]
    wall0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - wall0
    loop = json.loads((run_dir / "summary.json").read_text())["wall_time"]
    return {"process_wall_s": wall, "loop_wall_s": loop, "outside_loop_s": wall - loop}


def _best(runs: list[dict[str, float]]) -> dict[str, float]:
    return {"wall_s": min(r["wall_s"] for r in runs), "cpu_s": min(r["cpu_s"] for r in runs), "steps": runs[0]["steps"]}


def bench(
    tasks: list[str],
    algorithms: list[str],
    steps: int,
    num_envs: int,
    repeats: int,
    root: Path,
    seed: int,
    baseline: str | None = None,
) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    current = str(Path(__file__).resolve().parents[1] / "python")
    for task in tasks:
        base: dict[str, float] | None = None
        old_base: dict[str, float] | None = None
        for algorithm in algorithms:
            old: dict[str, float] | None = None
            if baseline is None:
                runs = [run_once(task, algorithm, steps, num_envs, root, seed) for _ in range(repeats)]
            else:
                runs, old_runs = [], []
                for _ in range(repeats):
                    old_runs.append(run_in_process(baseline, task, algorithm, steps, num_envs, seed))
                    runs.append(run_in_process(current, task, algorithm, steps, num_envs, seed))
                old = _best(old_runs)
            best = _best(runs)
            row: dict[str, Any] = {"task": task, "algorithm": algorithm, "num_envs": num_envs, **best}
            if old is not None:
                row["baseline_wall_s"], row["baseline_cpu_s"] = old["wall_s"], old["cpu_s"]
                row["speedup_wall"], row["speedup_cpu"] = old["wall_s"] / best["wall_s"], old["cpu_s"] / best["cpu_s"]
                if algorithm == "maa2c":
                    old_base = old
                if old_base is not None and algorithm != "maa2c":
                    row["baseline_overhead_wall_pct"] = 100.0 * (old["wall_s"] / old_base["wall_s"] - 1.0)
            row["steps_per_s"] = best["steps"] / best["wall_s"]
            row["steps_per_cpu_s"] = best["steps"] / best["cpu_s"]
            if algorithm == "maa2c":
                base = best
            if base is not None and algorithm != "maa2c":
                row["overhead_wall_pct"] = 100.0 * (best["wall_s"] / base["wall_s"] - 1.0)
                row["overhead_cpu_pct"] = 100.0 * (best["cpu_s"] / base["cpu_s"] - 1.0)
            rows.append(row)
            print_row(row, flush=True)
    return rows


HEADER = f"{'task':<16} {'algorithm':<9} {'envs':>4} {'steps':>7} {'wall s':>7} {'cpu s':>7} {'steps/s':>8} {'steps/cpu-s':>11} {'overhead (wall / cpu)':>22}"


def print_row(r: dict[str, Any], flush: bool = False) -> None:
    over = ""
    if "overhead_wall_pct" in r:
        over = f"{r['overhead_wall_pct']:+.0f}% / {r['overhead_cpu_pct']:+.0f}%"
    extra = ""
    if "speedup_wall" in r:
        extra = f"   baseline {r['baseline_wall_s']:.2f} s wall, {r['baseline_cpu_s']:.2f} s cpu: {r['speedup_wall']:.2f}x / {r['speedup_cpu']:.2f}x"
        if "baseline_overhead_wall_pct" in r:
            extra += f", baseline overhead {r['baseline_overhead_wall_pct']:+.0f}%"
    print(
        f"{r['task']:<16} {r['algorithm']:<9} {r['num_envs']:>4} {r['steps']:>7} {r['wall_s']:>7.2f} {r['cpu_s']:>7.2f} "
        f"{r['steps_per_s']:>8.0f} {r['steps_per_cpu_s']:>11.0f} {over:>22}{extra}",
        flush=flush,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["rware-tiny-2ag", "rware-tiny-4ag"], help="tasks (default: RWARE tiny 2ag and 4ag)")
    p.add_argument(
        "--algorithms",
        nargs="+",
        choices=ALGORITHMS,
        default=list(ALGORITHMS),
        help="algorithms (default: all; maa2c first is the baseline)",
    )
    p.add_argument("--steps", type=parse_steps, default=100_000, help="env steps per run, e.g. 100k (default 100k)")
    p.add_argument("--throughput-envs", type=int, default=64, help="env count of the throughput setting (0: skip it; default 64)")
    p.add_argument(
        "--throughput-algorithms", nargs="+", choices=ALGORITHMS, default=["maa2c", "mix-mate"], help="algorithms of the throughput setting"
    )
    p.add_argument("--repeats", type=int, default=1, help="runs per configuration; the fastest is reported (default 1)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--process", action="store_true", help="also time a whole `mate train` process (see above)")
    p.add_argument("--json", default=None, help="also write the rows as JSON to this file")
    p.add_argument(
        "--baseline",
        default=None,
        metavar="DIR",
        help="also time the `mate` package in DIR (e.g. an old checkout's python/), alternating with this one, each run in a fresh process",
    )
    args = p.parse_args(argv)

    torch.set_num_threads(1)
    algorithms = sorted(args.algorithms, key=lambda a: a != "maa2c")  # the baseline first
    print(f"torch {torch.__version__}, python {platform.python_version()}, {platform.processor() or platform.machine()}, 1 torch thread")
    with tempfile.TemporaryDirectory(prefix="mate-bench-") as tmp:
        root = Path(tmp)
        run_once(args.tasks[0], "mix-mate", 1000, PAPER_ENVS, root, args.seed)  # warm-up: imports, allocator, caches
        print(f"\npaper settings: {PAPER_ENVS} envs x 5 steps, {args.steps} env steps per run, best of {args.repeats}")
        print(HEADER)
        rows = bench(args.tasks, algorithms, args.steps, PAPER_ENVS, args.repeats, root, args.seed, args.baseline)
        if args.throughput_envs:
            thr_algs = sorted(args.throughput_algorithms, key=lambda a: a != "maa2c")
            print(f"\nthroughput setting: {args.throughput_envs} envs x 5 steps")
            print(HEADER)
            rows += bench(args.tasks, thr_algs, args.steps, args.throughput_envs, args.repeats, root, args.seed, args.baseline)
        if args.process:
            proc = min(
                (run_process(args.tasks[0], args.steps, root, args.seed) for _ in range(args.repeats)), key=lambda r: r["process_wall_s"]
            )
            print(f"\nwhole process, `mate train` maa2c {args.tasks[0]} {args.steps} steps (best of {args.repeats}):")
            print(
                f"process {proc['process_wall_s']:.2f} s, training loop {proc['loop_wall_s']:.2f} s, "
                f"outside the loop {proc['outside_loop_s']:.2f} s (start-up, final evaluation, checkpoint)"
            )
            rows.append({"task": args.tasks[0], "algorithm": "maa2c", "setting": "process", **proc})
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
