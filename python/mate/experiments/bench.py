"""Training throughput at the paper's settings: wall time, env-steps/s and the MATE overhead
(`mate train-bench`; the runtime appendix table of the paper).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mate.config.train import make_config
from mate.training.loop import train


def benchmark(
    tasks: tuple[str, ...] = ("rware-tiny-2ag", "rware-tiny-4ag"),
    steps: int = 100_000,
    algorithms: tuple[str, ...] = ("maa2c", "ind-mate", "cen-mate", "mix-mate"),
    num_envs: int = 10,
    out_dir: str | Path | None = None,
    env_module: Any | None = None,
) -> list[dict[str, Any]]:
    """Wall time and env-steps/s of training at the paper's settings (the runtime appendix table).

    No evaluation, checkpoint only at the end, no TensorBoard. Returns one row per (task, algorithm)
    with the overhead relative to `maa2c` on the same task.
    """
    import tempfile

    rows: list[dict[str, Any]] = []
    root = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="mate-bench-"))
    for task in tasks:
        base = None
        for algorithm in algorithms:
            cfg = make_config(
                task, algorithm, total_steps=steps, num_envs=num_envs, eval_episodes=0, tensorboard=False, log_interval=10**12
            )
            res = train(cfg, root / f"{task}-{algorithm}-{num_envs}envs", env_module=env_module)
            base = res.wall_time if algorithm == "maa2c" else base
            rows.append(
                {
                    "task": task,
                    "algorithm": algorithm,
                    "num_envs": num_envs,
                    "steps": res.global_step,
                    "wall_s": res.wall_time,
                    "steps_per_s": res.steps_per_second,
                    "overhead_pct": None if base is None or algorithm == "maa2c" else 100.0 * (res.wall_time / base - 1.0),
                }
            )
    return rows
