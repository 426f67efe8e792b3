"""Training engine against its arithmetic floor: loop time per 50-step cycle vs its matrix products.

For each task and algorithm, in one process and interleaved block by block:

- **loop**: the training loop's own calls (`RolloutCollector.collect`, `Maa2c.returns`,
  `Maa2c.update`, `TaskEmbedding.update`) on the paper's settings (10 envs x 5 steps, the paper's
  networks), process CPU time per cycle after a warm-up;
- **floor**: the cycle's matrix products alone, timed with `torch.baddbmm` (stacked per-agent
  layers) / `torch.addmm` (`nn.Linear`) at the shapes read off the built models: every
  `StackedLinear`, `StackedGRUCell` (input and recurrent side) and `nn.Linear` of the actors,
  critics, target critics, MATE encoders, decoder and mixer, at the batch each runs at:
  acting (T steps at batch E: actors, and the MATE encoders after each step), the bootstrap
  (target critics at batch E) and the update (its forward at batch T*E, the recurrent side at
  batch E for T steps where the update unrolls through time, the decoder at S*T*E rows for S
  samples per transition), the update's products counted three times for its backward.

It prints the CPU, per-cycle loop and floor milliseconds, loop/floor and MATE/MAA2C ratios for
rware-tiny-2ag, lbf-8x8-4p-4f and mpe-navigation-pen1 by default.

    .venv/bin/python benchmarks/bench_training.py
    .venv/bin/python benchmarks/bench_training.py --tasks rware-tiny-2ag --algorithms maa2c --compile
    .venv/bin/python benchmarks/bench_training.py --process            # + a whole `mate train` process
    .venv/bin/python benchmarks/bench_training.py --baseline /tmp/base/python

The figures are process CPU time (`time.process_time`), not wall time: on a shared machine the
wall time also counts waiting for a core. Each configuration keeps the fastest of `--blocks`
blocks of `--cycles` cycles for both the loop and the floor, measured alternately, so both saw
the same load. Torch runs on one thread, the training default.

`--process` also times a whole `mate train` process of `--process-steps` (default 100k, MAA2C,
rware-tiny-2ag, defaults otherwise: imports, set-up, the loop, the final evaluation, the
checkpoint) against the loop's own wall time from its summary.json.

`--baseline DIR` times the `mate` package in DIR (another checkout's `python/` tree) against this
one, alternating fresh processes configuration by configuration (`--rounds` rounds):

    git worktree add /tmp/base <commit> && cp python/mate/_core.abi3.so /tmp/base/python/mate/
    .venv/bin/python benchmarks/bench_training.py --baseline /tmp/base/python

This is a benchmark that prints figures, not a test; `--json PATH` also writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mate.config import ALGORITHMS, make_config

TASKS = ["rware-tiny-2ag", "lbf-8x8-4p-4f", "mpe-navigation-pen1"]


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


# ---------------------------------------------------------------------------------------------
# the loop


def setup_cycle(task: str, algorithm: str, seed: int = 0, compiled: bool | None = None) -> tuple[Callable[[], None], Any, Any, Any]:
    """The training loop's set-up and one cycle of its body (collect, returns, the updates),
    through the same calls `mate.training.loop` makes. Returns (cycle, agent, mate, cfg)."""
    import mate.envs as envs
    from mate.algo.rollout import RolloutCollector
    from mate.training import loop

    overrides: dict[str, Any] = {"eval_episodes": 0, "tensorboard": False}
    if compiled is not None:
        overrides["compile"] = compiled
    cfg = make_config(task, algorithm, total_steps=10**9, seed=seed, **overrides)
    torch.set_num_threads(cfg.torch_threads)
    loop.seed_everything(cfg.seed)
    env = envs.VecEnv(cfg.task, cfg.maa2c.num_envs, seed=cfg.seed)
    agent, mate = loop.build_models(cfg, env.n_agents, env.obs_dim, env.n_actions)
    if getattr(cfg, "compile", False):
        loop.compile_losses(agent, mate)
    collector = RolloutCollector(env, agent, mate, cfg.profile_settings, cfg.maa2c.n_steps, cfg.seed)
    profile = cfg.profile_settings
    trains_mate = mate is not None and not mate.frozen

    def cycle() -> None:
        batch = collector.collect(on_episode=lambda _ep, _steps: None)
        returns = agent.returns(batch, collector.embed.bootstrap_embedding())
        agent.update(batch, returns)
        if trains_mate:
            mate.update(batch, loop.mate_valid(batch, profile))

    if getattr(cfg, "flush_denormal", False):
        torch.set_flush_denormal(True)
    return cycle, agent, mate, cfg


def time_cycles(cycle: Callable[[], None], n: int) -> float:
    """CPU seconds per cycle over n cycles."""
    t0 = time.process_time()
    for _ in range(n):
        cycle()
    return (time.process_time() - t0) / n


# ---------------------------------------------------------------------------------------------
# the floor

Product = tuple[int, int, int, int]  # (stack n, rows, in, out); n = 0: a plain nn.Linear (addmm)


def _layers(module: nn.Module) -> list[tuple[str, nn.Module]]:
    from mate.algo.networks import StackedGRUCell, StackedLinear

    return [(name, m) for name, m in module.named_modules() if isinstance(m, StackedLinear | StackedGRUCell | nn.Linear)]


def products(module: nn.Module, rows: int, recurrent: tuple[int, int] | None = None) -> list[Product]:
    """The matrix products of one forward of `module` at batch `rows`, read off its layers.
    `recurrent=(b, t)`: the GRUs' recurrent side runs t times at batch b (an unroll) instead of
    once at `rows`."""
    from mate.algo.networks import StackedGRUCell, StackedLinear

    out: list[Product] = []
    for _, m in _layers(module):
        if isinstance(m, StackedLinear):
            n, i, o = m.weight.shape
            out.append((n, rows, i, o))
        elif isinstance(m, StackedGRUCell):
            n, i, o = m.weight_ih.shape
            out.append((n, rows, i, o))
            h = m.weight_hh.shape[1]
            if recurrent is None:
                out.append((n, rows, h, o))
            else:
                b, t = recurrent
                out += [(n, b, h, o)] * t
        elif isinstance(m, nn.Linear):
            out.append((0, rows, m.in_features, m.out_features))
    return out


def cycle_products(agent: Any, mate: Any, cfg: Any) -> dict[str, list[Product]]:
    """The products of one training cycle, by phase: acting (T steps), the bootstrap, and the
    update's forward (its backward is counted as twice that)."""
    t, e = cfg.maa2c.n_steps, cfg.maa2c.num_envs
    profile = cfg.profile_settings
    acting = products(agent.actors, e) * t
    update = products(agent.critics, t * e)
    update += products(agent.actors, t * e, (e, t) if profile.actor_bptt else None)
    bootstrap = products(agent.target_critics, e)
    if mate is not None:
        acting += products(mate.encoders, e) * t
        update += products(mate.encoders, t * e, (e, t) if profile.encoder_bptt else None)
        samples = mate.n_encoders if (mate.variant != "mix-mate" or profile.mixer_training == "expected_loss") else 1
        update += products(mate.decoder, samples * t * e)
        if hasattr(mate, "mixer"):
            update += products(mate.mixer, t * e)
    return {"acting": acting, "bootstrap": bootstrap, "update": update}


def time_product(p: Product, reps: int = 200) -> float:
    """CPU seconds of one product at shape p (best of 3 blocks)."""
    n, rows, i, o = p
    if n == 0:
        x, w, b = torch.randn(rows, i), torch.randn(i, o), torch.randn(o)

        def f() -> Any:
            return torch.addmm(b, x, w)
    else:
        x, w, b = torch.randn(n, rows, i), torch.randn(n, i, o), torch.randn(n, 1, o)

        def f() -> Any:
            return torch.baddbmm(b, x, w)

    for _ in range(20):
        f()
    best = float("inf")
    for _ in range(3):
        t0 = time.process_time()
        for _ in range(reps):
            f()
        best = min(best, (time.process_time() - t0) / reps)
    return best


def sequence_seconds(phases: dict[str, list[Product]], reps: int = 20) -> float:
    """CPU seconds of the cycle's products run one after another in cycle order, each with its
    own operands (as in the loop, where each layer reads its own weights: cold in L1/L2 after
    the other layers ran), the update's three times. Best of 3 blocks of `reps` cycles."""
    calls: list[Callable[[], Any]] = []
    for phase, prods in phases.items():
        for _ in range(3 if phase == "update" else 1):
            for n, rows, i, o in prods:
                if n == 0:
                    x, w, b = torch.randn(rows, i), torch.randn(i, o), torch.randn(o)
                    calls.append(lambda b=b, x=x, w=w: torch.addmm(b, x, w))
                else:
                    x, w, b = torch.randn(n, rows, i), torch.randn(n, i, o), torch.randn(n, 1, o)
                    calls.append(lambda b=b, x=x, w=w: torch.baddbmm(b, x, w))
    best = float("inf")
    for _ in range(3):
        t0 = time.process_time()
        for _ in range(reps):
            for f in calls:
                f()
        best = min(best, (time.process_time() - t0) / reps)
    return best


def floor_seconds(phases: dict[str, list[Product]], cache: dict[Product, float] | None = None) -> dict[str, float]:
    """CPU seconds per cycle of the products: acting, bootstrap, update (forward x 3), total."""
    cache = {} if cache is None else cache
    out: dict[str, float] = {}
    for phase, prods in phases.items():
        s = 0.0
        for p in prods:
            if p not in cache:
                cache[p] = time_product(p)
            s += cache[p]
        out[phase] = s * (3 if phase == "update" else 1)
    out["total"] = sum(out.values())
    return out


# ---------------------------------------------------------------------------------------------
# one configuration


def measure(
    task: str, algorithm: str, cycles: int, blocks: int, warmup: int, seed: int = 0, compiled: bool | None = None
) -> dict[str, Any]:
    """Loop and floor CPU ms per cycle, alternating block by block; the fastest block of each."""
    t0 = time.perf_counter()
    cycle, agent, mate, cfg = setup_cycle(task, algorithm, seed, compiled)
    for _ in range(warmup):
        cycle()
    setup_s = time.perf_counter() - t0
    phases = cycle_products(agent, mate, cfg)
    loops, floors, seqs = [], [], []
    for _ in range(blocks):
        loops.append(time_cycles(cycle, cycles))
        floors.append(floor_seconds(phases, {}))  # re-timed each block: the same load as the loop's
        seqs.append(sequence_seconds(phases))
    best_floor = min(floors, key=lambda f: f["total"])
    macs = sum((max(n, 1)) * r * i * o for ph, prods in phases.items() for n, r, i, o in prods for _ in range(3 if ph == "update" else 1))
    return {
        "task": task,
        "algorithm": algorithm,
        "compile": bool(getattr(cfg, "compile", False)),
        "loop_ms": 1e3 * min(loops),
        "loop_median_ms": 1e3 * statistics.median(loops),
        "floor_ms": 1e3 * best_floor["total"],
        "floor_parts_ms": {k: 1e3 * v for k, v in best_floor.items() if k != "total"},
        "sequence_ms": 1e3 * min(seqs),
        "products": sum(len(v) * (3 if k == "update" else 1) for k, v in phases.items()),
        "mmacs": macs / 1e6,
        "setup_s": setup_s,
    }


HEADER = (
    f"{'task':<20} {'algorithm':<9} {'loop ms':>8} {'floor ms':>9} {'loop/floor':>10} {'vs MAA2C':>9} {'floor vs MAA2C':>14}"
    f" {'seq ms':>7} {'loop/seq':>8}"
)


def print_rows(rows: list[dict[str, Any]]) -> None:
    base: dict[str, dict[str, Any]] = {}
    for r in rows:
        if r["algorithm"] == "maa2c":
            base[r["task"]] = r
    for r in rows:
        b = base.get(r["task"])
        rel = f"{r['loop_ms'] / b['loop_ms']:.2f}x" if b is not None and r is not b else ""
        frel = f"{r['floor_ms'] / b['floor_ms']:.2f}x" if b is not None and r is not b else ""
        if b is not None:
            r["vs_maa2c"] = r["loop_ms"] / b["loop_ms"]
            r["floor_vs_maa2c"] = r["floor_ms"] / b["floor_ms"]
        r["ratio"] = r["loop_ms"] / r["floor_ms"]
        print(
            f"{r['task']:<20} {r['algorithm']:<9} {r['loop_ms']:>8.2f} {r['floor_ms']:>9.2f} {r['ratio']:>9.2f}x {rel:>9} {frel:>14}"
            f" {r['sequence_ms']:>7.2f} {r['loop_ms'] / r['sequence_ms']:>7.2f}x",
            flush=True,
        )


# ---------------------------------------------------------------------------------------------
# a whole process; a baseline tree in fresh processes


def run_process(task: str, steps: int, root: Path, seed: int, extra: list[str] | None = None) -> dict[str, float]:
    """A whole `mate train` process: its wall and CPU time and the loop's wall time from summary.json."""
    run_dir = Path(tempfile.mkdtemp(prefix="process-", dir=root)) / "run"
    cmd = [sys.executable, "-m", "mate", "train", "--task", task, "--algorithm", "maa2c", "--steps", str(steps), "--seed", str(seed)]
    cmd += ["--run-dir", str(run_dir), "--no-progress", "--no-tensorboard", *(extra or [])]
    r0 = os.times()
    wall0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - wall0
    r1 = os.times()
    cpu = (r1.children_user - r0.children_user) + (r1.children_system - r0.children_system)
    loop = json.loads((run_dir / "summary.json").read_text())["wall_time"]
    return {"process_wall_s": wall, "process_cpu_s": cpu, "loop_wall_s": loop, "outside_loop_s": wall - loop}


_CHILD = """
import json, sys
sys.path.insert(0, sys.argv[1])
import bench_training as b
print(json.dumps(b.measure(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6]))))
"""


def measure_in_process(package_dir: str, task: str, algorithm: str, cycles: int, blocks: int, warmup: int) -> dict[str, Any]:
    """`measure` in a fresh interpreter that imports `mate` from `package_dir`."""
    here = str(Path(__file__).resolve().parent)
    cmd = [sys.executable, "-c", _CHILD, here, task, algorithm, str(cycles), str(blocks), str(warmup)]
    env = dict(os.environ, PYTHONPATH=package_dir)
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=TASKS, help=f"tasks (default: {' '.join(TASKS)})")
    p.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS), help="algorithms (default: all)")
    p.add_argument("--cycles", type=int, default=100, help="cycles per timed block (default 100)")
    p.add_argument("--blocks", type=int, default=5, help="timed blocks per configuration; the fastest is kept (default 5)")
    p.add_argument("--warmup", type=int, default=30, help="untimed cycles first (default 30)")
    p.add_argument("--compile", action="store_true", default=None, help="time the compiled engine (TrainConfig.compile=True)")
    p.add_argument("--eager", dest="compile", action="store_false", help="time the eager engine (TrainConfig.compile=False)")
    p.add_argument("--process", action="store_true", help="also time a whole `mate train` process (see above)")
    p.add_argument("--process-steps", type=int, default=100_000, help="env steps of the --process run (default 100k)")
    p.add_argument("--baseline", default=None, metavar="DIR", help="also time the `mate` package in DIR, alternating fresh processes")
    p.add_argument("--rounds", type=int, default=2, help="--baseline: alternations per configuration (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None, help="also write the rows as JSON to this file")
    args = p.parse_args(argv)

    torch.set_num_threads(1)
    algorithms = sorted(args.algorithms, key=lambda a: a != "maa2c")  # the baseline first
    print(f"CPU {cpu_model()}, torch {torch.__version__}, python {platform.python_version()}, 1 torch thread, {time.strftime('%Y-%m-%d')}")
    rows: list[dict[str, Any]] = []
    if args.baseline is None:
        print(f"\nper 50-step cycle (10 envs x 5 steps), CPU ms, best of {args.blocks} blocks of {args.cycles} cycles")
        print(HEADER)
        for task in args.tasks:
            task_rows = [measure(task, a, args.cycles, args.blocks, args.warmup, args.seed, args.compile) for a in algorithms]
            print_rows(task_rows)
            rows += task_rows
    else:
        current = str(Path(__file__).resolve().parents[1] / "python")
        print(f"\nbaseline {args.baseline} vs this tree, fresh processes alternating, {args.rounds} rounds, CPU ms per cycle")
        print(f"{'task':<20} {'algorithm':<9} {'base ms':>8} {'this ms':>8} {'speed-up':>8} {'base/floor':>10} {'this/floor':>10}")
        for task in args.tasks:
            for a in algorithms:
                old, new = [], []
                for _ in range(args.rounds):
                    old.append(measure_in_process(args.baseline, task, a, args.cycles, args.blocks, args.warmup))
                    new.append(measure_in_process(current, task, a, args.cycles, args.blocks, args.warmup))
                o, n = min(old, key=lambda r: r["loop_ms"]), min(new, key=lambda r: r["loop_ms"])
                fl = min(r["floor_ms"] for r in old + new)
                print(
                    f"{task:<20} {a:<9} {o['loop_ms']:>8.2f} {n['loop_ms']:>8.2f} {o['loop_ms'] / n['loop_ms']:>7.2f}x "
                    f"{o['loop_ms'] / fl:>9.2f}x {n['loop_ms'] / fl:>9.2f}x",
                    flush=True,
                )
                rows.append({"task": task, "algorithm": a, "baseline": o, "current": n, "floor_ms": fl})
    if args.process:
        with tempfile.TemporaryDirectory(prefix="mate-bench-") as tmp:
            proc = run_process("rware-tiny-2ag", args.process_steps, Path(tmp), args.seed)
        print(f"\nwhole process, `mate train` maa2c rware-tiny-2ag {args.process_steps} steps:")
        print(
            f"process {proc['process_wall_s']:.2f} s wall ({proc['process_cpu_s']:.2f} s CPU), training loop {proc['loop_wall_s']:.2f} s, "
            f"outside the loop {proc['outside_loop_s']:.2f} s (imports, set-up, final evaluation, checkpoint)"
        )
        rows.append({"task": "rware-tiny-2ag", "algorithm": "maa2c", "setting": "process", **proc})
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
