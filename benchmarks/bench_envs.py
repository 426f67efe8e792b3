"""Environment throughput through Python: ours (``mate._core.Env``, ``mate.envs.VecEnv``) against
the PyPI reference environments, in one run, on one core.

    .venv/bin/python benchmarks/bench_envs.py [--seconds 2] [--json out.json] [--no-pin]

Ours: a single ``_core.Env`` (one ``step`` call per env step; it returns fresh observation and
reward arrays), the PettingZoo ``ParallelEnv`` (dict in, dicts out) and a ``VecEnv`` of 64 envs
(writes observations into preallocated buffers, autoreset). References: rware 2.0.0
(``rware-imgdict-tiny-{2,4}ag-v2`` with the paper's sensor range 2, stepped through its
gymnasium env), lbforaging 1.1.1 (``ForagingEnv`` 8x8-2p-2f with grid observations, built
directly) and mpe2's simple spread (parallel API, 3 agents, 25 cycles). Actions are uniformly
random and drawn before timing; every env is reset when its episode ends. The ratio column is
ours / reference per env step.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import importlib.metadata
import importlib.util
import json
import os
import platform
import sys
import time
import types
import warnings
from collections.abc import Callable
from typing import NamedTuple

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from mate import (
    _core,
    envs,  # noqa: E402
)

OURS = ["rware-tiny-2ag", "rware-tiny-4ag", "lbf-8x8-2p-2f", "mpe-navigation-pen1", "bpush-small-2ag"]
NUM_ENVS = 64


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


class Rate(NamedTuple):
    """Calls per second of this thread's CPU time (per core-second) and per wall-clock second."""

    cpu: float
    wall: float

    def __mul__(self, k: float) -> Rate:  # type: ignore[override]
        return Rate(self.cpu * k, self.wall * k)


def timed(step: Callable[[int], None], seconds: float, warmup: int = 200) -> Rate:
    """Call ``step(i)`` for at least ``seconds`` of this thread's CPU time. The CPU-time rate is
    the figure that counts on a shared machine: wall time also includes the time other processes
    hold the core."""
    for i in range(warmup):
        step(i)
    n, cpu0, wall0 = 0, time.thread_time(), time.perf_counter()
    while True:
        for _ in range(64):
            step(n)
            n += 1
        cpu = time.thread_time() - cpu0
        if cpu >= seconds:
            return Rate(n / cpu, n / (time.perf_counter() - wall0))


# ---------------------------------------------------------------------------------------------
# Ours


def ours_single(task: str, seconds: float) -> Rate:
    env = _core.Env(task, 0)
    env.reset()
    info = envs.task_info(task)
    acts = np.random.default_rng(0).integers(0, info.n_actions, size=(4096, info.n_agents), dtype=np.int64)

    def step(i: int) -> None:
        _, _, term, trunc = env.step(acts[i & 4095])
        if term or trunc:
            env.reset()

    return timed(step, seconds)


def ours_parallel(task: str, seconds: float) -> Rate:
    env = envs.make(task, seed=0)
    env.reset()
    info = env.info
    rng = np.random.default_rng(0)
    table = [
        {a: int(x) for a, x in zip(env.possible_agents, row, strict=True)}
        for row in rng.integers(0, info.n_actions, size=(4096, info.n_agents))
    ]

    def step(i: int) -> None:
        env.step(table[i & 4095])
        if not env.agents:
            env.reset()

    return timed(step, seconds)


def ours_vector(task: str, seconds: float) -> Rate:
    vec = envs.VecEnv(task, NUM_ENVS, seed=0)
    vec.reset()
    acts = np.random.default_rng(0).integers(0, vec.n_actions, size=(256, NUM_ENVS, vec.n_agents), dtype=np.int64)

    def step(i: int) -> None:
        vec.step(acts[i & 255])

    return timed(step, seconds, warmup=20) * NUM_ENVS


# ---------------------------------------------------------------------------------------------
# References


def ref_rware(n_agents: int, seconds: float) -> tuple[Rate, str]:
    import gymnasium
    import rware

    gid = f"rware-imgdict-tiny-{n_agents}ag-v2"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if gid not in gymnasium.registry:
            rware.image_registration()
        env = gymnasium.make(gid, sensor_range=2, disable_env_checker=True)
    env.reset(seed=0)
    acts = np.random.default_rng(0).integers(0, 5, size=(4096, n_agents))
    table = [tuple(int(a) for a in row) for row in acts]

    def step(i: int) -> None:
        _, _, term, trunc, _ = env.step(table[i & 4095])
        if term or trunc:
            env.reset()

    return timed(step, seconds, warmup=20), f"rware {version('rware')} {gid} (sensor_range=2, gymnasium.make)"


def _import_lbforaging():
    """``lbforaging.foraging.environment`` without the package ``__init__`` (which registers
    ~100k gym ids and takes minutes under gym 0.26)."""
    if "lbforaging" not in sys.modules:
        spec = importlib.util.find_spec("lbforaging")
        if spec is None or not spec.submodule_search_locations:
            raise ImportError("lbforaging is not installed")
        pkg = types.ModuleType("lbforaging")
        pkg.__path__ = list(spec.submodule_search_locations)
        sys.modules["lbforaging"] = pkg
    return importlib.import_module("lbforaging.foraging.environment")


def ref_lbf(seconds: float) -> tuple[Rate, str]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mod = _import_lbforaging()
    env = mod.ForagingEnv(
        players=2, max_player_level=3, field_size=(8, 8), max_food=2, sight=2, max_episode_steps=50, force_coop=False, grid_observation=True
    )
    note = ""
    try:
        env.reset()
    except AttributeError:  # gym 0.26 seeding gives a Generator without randint: use the legacy API
        env.np_random = np.random.RandomState(0)
        env.reset()
        note = ", np_random patched to RandomState"
    acts = np.random.default_rng(0).integers(0, 6, size=(4096, 2))
    table = [[int(a) for a in row] for row in acts]

    def step(i: int) -> None:
        _, _, dones, _ = env.step(table[i & 4095])
        if all(dones):
            env.reset()

    return timed(step, seconds, warmup=20), f"lbforaging {version('lbforaging')} ForagingEnv 8x8-2p-2f grid{note}"


def ref_mpe(seconds: float) -> tuple[Rate, str]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            from mpe2 import simple_spread_v3 as spread

            name = "simple_spread_v3"
        except ImportError:  # mpe2 >= 1.2 ships the same scenario as simple_spread_v4
            from mpe2 import simple_spread_v4 as spread

            name = "simple_spread_v4"
    env = spread.parallel_env(N=3, max_cycles=25, continuous_actions=False)
    env.reset(seed=0)
    agents = list(env.possible_agents)
    acts = np.random.default_rng(0).integers(0, 5, size=(4096, 3))
    table = [{a: int(x) for a, x in zip(agents, row, strict=True)} for row in acts]

    def step(i: int) -> None:
        env.step(table[i & 4095])
        if not env.agents:
            env.reset()

    return timed(step, seconds, warmup=20), f"mpe2 {version('mpe2')} {name}.parallel_env(N=3, max_cycles=25)"


REFERENCES: dict[str, Callable[[float], tuple[Rate, str]]] = {
    "rware-tiny-2ag": lambda s: ref_rware(2, s),
    "rware-tiny-4ag": lambda s: ref_rware(4, s),
    "lbf-8x8-2p-2f": ref_lbf,
    "mpe-navigation-pen1": ref_mpe,
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=2.0, help="time per measurement (default 2)")
    p.add_argument("--json", default=None, help="also write the figures as JSON to this path")
    p.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU core")
    args = p.parse_args(argv)

    pinned = None
    if not args.no_pin and hasattr(os, "sched_setaffinity"):
        pinned = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {pinned})

    meta = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": platform.platform(),
        "cpu": cpu_model(),
        "cpus_visible": os.cpu_count(),
        "pinned_core": pinned,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "mate": getattr(_core, "__version__", "?"),
        "seconds_per_measurement": args.seconds,
    }
    print("MATE environment benchmark (Python bindings vs PyPI references)")
    for k, v in meta.items():
        print(f"  {k:24} {v}")
    print()
    rows = []
    cols = [("task", 22, "<"), ("ours single", 12, ">"), ("ours PZ", 10, ">"), ("ours vec64", 12, ">"), ("vec64 agent", 12, ">")]
    cols += [("reference", 10, ">"), ("single/ref", 10, ">"), ("vec/ref", 9, ">")]
    header = " ".join(f"{name:{align}{width}}" for name, width, align in cols)
    print("env steps per CPU-second of the benchmark thread (one core); ratio = ours / reference per env step")
    print(header)
    print("-" * len(header))

    def f(x: float | None, spec: str = ",.0f", suffix: str = "") -> str:
        return "-" if x is None else format(x, spec) + suffix

    for task in OURS:
        info = envs.task_info(task)
        single = ours_single(task, args.seconds)
        par = ours_parallel(task, args.seconds)
        vec = ours_vector(task, args.seconds)
        ref, ref_name, ref_error = None, None, None
        if task in REFERENCES:
            try:
                ref, ref_name = REFERENCES[task](args.seconds)
            except Exception as e:  # noqa: BLE001 - a broken reference is reported, not fatal
                ref_error = f"{type(e).__name__}: {e}"
        row = {
            "task": task,
            "n_agents": info.n_agents,
            "ours_single_steps_per_s": single.cpu,
            "ours_parallel_env_steps_per_s": par.cpu,
            "ours_vec64_steps_per_s": vec.cpu,
            "ours_vec64_agent_steps_per_s": vec.cpu * info.n_agents,
            "reference": ref_name,
            "reference_steps_per_s": ref.cpu if ref else None,
            "reference_error": ref_error,
            "ratio_single": single.cpu / ref.cpu if ref else None,
            "ratio_vec64": vec.cpu / ref.cpu if ref else None,
            "wall_clock": {
                "ours_single": single.wall,
                "ours_parallel_env": par.wall,
                "ours_vec64": vec.wall,
                "reference": ref.wall if ref else None,
            },
        }
        rows.append(row)
        print(
            f"{task:22} {f(single.cpu):>12} {f(par.cpu):>10} {f(vec.cpu):>12} {f(vec.cpu * info.n_agents):>12}"
            f" {f(row['reference_steps_per_s']):>10} {f(row['ratio_single'], '.0f', 'x'):>10} {f(row['ratio_vec64'], '.0f', 'x'):>9}"
        )
    print("\nthe same per wall-clock second (includes time other processes held the core):")
    for r in rows:
        w = r["wall_clock"]
        parts = [
            f"single {f(w['ours_single'])}",
            f"PZ {f(w['ours_parallel_env'])}",
            f"vec64 {f(w['ours_vec64'])}",
            f"reference {f(w['reference'])}",
        ]
        print(f"  {r['task']:22} " + ", ".join(parts))
    print("\nreferences:")
    for r in rows:
        if r["reference"] or r["reference_error"]:
            print(f"  {r['task']:22} {r['reference'] or 'FAILED: ' + r['reference_error']}")
    print("\nours single = mate._core.Env.step; PZ = mate.envs.make(...).step (dicts); vec64 = mate.envs.VecEnv(task, 64).step")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"meta": meta, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
