"""Team inference benchmark: the Rust runtime (`mate-rt bench`) against torch eager, in one run.

    .venv/bin/python benchmarks/bench_runtime.py [--task T] [--variant V] [--steps N] [--batch B]

A team with the paper's widths (actor 128, encoder 64, d = 3) is built
untrained and exported to a temporary folder (speed does not depend on the weights). Measured per
environment step, for every agent: encoder + policy (the acting loop of `models/README.md`), on
real observations; environment stepping is not timed. Figures: per agent-step latency at batch 1
(mean and percentiles) and agent-steps/s batched over `--batch` envs (default 64).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mate import envs
from mate.config.train import make_config
from mate.export.onnx import export_team
from mate.training.loop import build_models

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "python"))
from parity import OnnxTeam, TorchTeam  # noqa: E402 - the parity helpers of the export tests

REPO = Path(__file__).resolve().parents[1]


def time_team(team, task: str, batch: int, steps: int, seed: int) -> np.ndarray:
    """Seconds per step (act + observe) over `steps` timed steps after a warm-up."""
    env = envs.VecEnv(task, batch, seed=seed)
    obs = np.array(env.reset(seed=seed), dtype=np.float32)
    team.reset()
    times = []
    for t in range(steps + max(steps // 10, 10)):
        start = time.perf_counter()
        actions = team.logits(obs).argmax(-1)
        acted = time.perf_counter() - start
        next_obs, rewards, term, trunc = env.step(actions.astype(np.int64))
        done = np.logical_or(term, trunc)
        rew = np.asarray(rewards, dtype=np.float32)
        start = time.perf_counter()
        team.observe(obs, actions, rew, done)
        observed = time.perf_counter() - start
        obs = np.array(next_obs, dtype=np.float32)
        if t >= max(steps // 10, 10):
            times.append(acted + observed)
    return np.array(times)


def summarise(name: str, t1: np.ndarray, tb: np.ndarray, n: int, batch: int) -> dict:
    per_agent = t1 * 1e6 / n
    return {
        "name": name,
        "batch1_us": {
            "mean": float(per_agent.mean()),
            "p50": float(np.percentile(per_agent, 50)),
            "p90": float(np.percentile(per_agent, 90)),
            "p99": float(np.percentile(per_agent, 99)),
        },
        "batched_agent_steps_per_s": float(batch * n * len(tb) / tb.sum()),
    }


def find_mate_rt(explicit: str | None = None) -> list[str]:
    if explicit:
        return [explicit]
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    exe = target / "release" / "mate-rt"
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "mate-cli", "--bin", "mate-rt"], cwd=REPO, check=True)
    return [str(exe)]


def bench_rust(mate_rt: list[str], bundle, args: argparse.Namespace, backend: str, name: str) -> dict:
    """One `mate-rt bench` of the exported team: per agent-step latency, throughput, load time."""
    res = subprocess.run(
        [
            *mate_rt,
            "bench",
            str(bundle.path),
            "--task",
            args.task,
            "--steps",
            str(args.steps),
            "--batch",
            str(args.batch),
            "--seed",
            str(args.seed),
            "--backend",
            backend,
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    rust = json.loads(res.stdout)
    return {
        "name": name if backend == "ort" else name.replace("native", f"native ({rust['kernels']})", 1),
        "batch1_us": rust["batch1"]["per_agent_step_us"],
        "batched_agent_steps_per_s": rust["batched"]["agent_steps_per_s"],
        "load_ms": rust.get("load_ms"),  # absent from builds before it was reported
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="lbf-8x8-2p-2f")
    p.add_argument("--variant", default="mix-mate", choices=("maa2c", "ind-mate", "cen-mate", "mix-mate"))
    p.add_argument("--steps", type=int, default=2000, help="timed steps at batch 1 (batched: a quarter)")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--mate-rt",
        action="append",
        default=None,
        metavar="PATH",
        help="mate-rt binary to time (repeatable, e.g. a build before and after a change; default: build target/release/mate-rt)",
    )
    p.add_argument("--rounds", type=int, default=1, help="repeat the mate-rt measurements, alternating binaries (default 1)")
    args = p.parse_args()
    torch.set_num_threads(1)

    tmp = tempfile.TemporaryDirectory()
    torch.manual_seed(args.seed)
    cfg = make_config(args.task, args.variant)
    info = envs.task_info(args.task)
    agent, mate = build_models(cfg, info.n_agents, info.obs_dim, info.n_actions)
    agent.eval()
    if mate is not None:
        mate.eval()
    bundle = export_team(agent, mate, cfg, Path(tmp.name) / "bundle", provenance={"run": None, "step": 0, "note": "benchmark"})
    n = info.n_agents
    steps_b = max(args.steps // 4, 10)

    rows = []
    rows.append(
        summarise(
            "torch eager",
            time_team(TorchTeam(agent, mate, cfg, 1), args.task, 1, args.steps, args.seed),
            time_team(TorchTeam(agent, mate, cfg, args.batch), args.task, args.batch, steps_b, args.seed),
            n,
            args.batch,
        )
    )
    rows.append(
        summarise(
            "onnxruntime (Python)",
            time_team(OnnxTeam(bundle, 1), args.task, 1, args.steps, args.seed),
            time_team(OnnxTeam(bundle, args.batch), args.task, args.batch, steps_b, args.seed),
            n,
            args.batch,
        )
    )
    binaries = args.mate_rt or [None]
    for round_ in range(args.rounds):
        for binary in binaries:
            mate_rt = find_mate_rt(binary)
            label = (f" [{binary}]" if binary else "") + (f" round {round_ + 1}" if args.rounds > 1 else "")
            for backend, name in (("ort", "mate-runtime ort"), ("native", "mate-runtime native")):
                rows.append(bench_rust(mate_rt, bundle, args, backend, name + label))

    if args.json:
        print(json.dumps({"task": args.task, "variant": args.variant, "n_agents": n, "batch": args.batch, "results": rows}, indent=2))
        return 0
    print(
        f"{args.variant} team on {args.task} ({n} agents, actor 128, encoder 64), encoder + policy per agent-step; env stepping not timed"
    )
    batched = f"b={args.batch} agent-steps/s"
    width = max(30, *(len(r["name"]) for r in rows))
    head = f"{'b=1 mean µs':>11} {'p50':>8} {'p90':>8} {'p99':>8} {batched:>20} {'speed-up b=1 mean':>18} {'p50':>6} {'load ms':>8}"
    print(f"{'implementation':<{width}} {head}")
    base = rows[0]["batch1_us"]
    for r in rows:
        b1 = r["batch1_us"]
        cols = f"{b1['mean']:>11.2f} {b1['p50']:>8.2f} {b1['p90']:>8.2f} {b1['p99']:>8.2f}"
        ups = f"{base['mean'] / b1['mean']:>17.2f}x {base['p50'] / b1['p50']:>5.2f}x"
        load = f"{r['load_ms']:>8.2f}" if r.get("load_ms") is not None else f"{'':>8}"
        print(f"{r['name']:<{width}} {cols} {r['batched_agent_steps_per_s']:>20,.0f} {ups} {load}")
    rust = min(rows[2:], key=lambda r: r["batch1_us"]["p50"])
    fastest = max(rows[2:], key=lambda r: r["batched_agent_steps_per_s"])
    print(f"best mate-runtime backend: {rust['name']} at batch 1, {fastest['name']} batched")
    met = {
        "<= 20 µs per agent-step (p50)": rust["batch1_us"]["p50"] <= 20.0,
        ">= 3x torch eager (p50)": base["p50"] / rust["batch1_us"]["p50"] >= 3.0,
        ">= 1M agent-steps/s batched (stretch)": fastest["batched_agent_steps_per_s"] >= 1e6,
    }
    print("targets (issue 4): " + "; ".join(f"{k}: {'met' if v else 'not met'}" for k, v in met.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
