"""The ``mate`` command.

Subcommands: ``demo`` (the built-in default job: random play on a default task, returns, steps/s
and a GIF), ``tasks`` (the task registry), ``render`` (a GIF of random play for any task). When
the training extras are installed, the training commands are added too.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from mate import envs
from mate.errors import MateError

DEFAULT_TASK = "rware-tiny-2ag"


def _random_gif(task: str, seed: int, steps: int, out: Path, variant: int | None = None) -> tuple[int, list[float]]:
    """Play uniformly random actions for up to ``steps`` steps (one episode) and write a GIF."""
    env = envs.make(task, seed=seed, render_mode="rgb_array", variant=variant)
    rng = np.random.default_rng(seed)
    env.reset()
    frames = [env.render()]
    returns = np.zeros(env.info.n_agents)
    for _ in range(steps):
        actions = {a: int(rng.integers(env.info.n_actions)) for a in env.agents}
        _, rewards, term, trunc, _ = env.step(actions)
        returns += [rewards[a] for a in env.possible_agents]
        frames.append(env.render())
        if not env.agents:
            break
    out.parent.mkdir(parents=True, exist_ok=True)
    envs.save_gif(out, frames, delay_cs=8)
    return len(frames) - 1, returns.tolist()


def cmd_demo(args: argparse.Namespace) -> int:
    info = envs.task_info(args.task)
    print(f"task {info.id}: {info.description}")
    print(
        f"  agents {info.n_agents}, obs {info.obs_dim}, actions {info.n_actions}, episode limit {info.episode_limit}, variants {info.n_variants}"
    )
    vec = envs.VecEnv(args.task, args.num_envs, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    vec.reset()
    n_steps = max(1, args.steps // args.num_envs)
    actions = rng.integers(0, info.n_actions, size=(n_steps, args.num_envs, info.n_agents), dtype=np.int64)
    start = time.perf_counter()
    for t in range(n_steps):
        vec.step(actions[t])
    elapsed = time.perf_counter() - start
    episodes = vec.pop_episodes()
    env_steps = n_steps * args.num_envs
    print(f"random play: {env_steps} env steps over {args.num_envs} envs in {elapsed:.3f} s")
    print(
        f"  {env_steps / elapsed:,.0f} env steps/s, {env_steps * info.n_agents / elapsed:,.0f} agent steps/s (including Python action indexing)"
    )
    if episodes:
        rets = np.array([e["return"] for e in episodes])
        lens = np.array([e["length"] for e in episodes])
        print(
            f"  {len(episodes)} episodes: mean return {rets.mean():.3f} (min {rets.min():.3f}, max {rets.max():.3f}), mean length {lens.mean():.1f}"
        )
        for e in episodes[: args.show]:
            per_agent = ", ".join(f"{r:.3f}" for r in e["agent_returns"])
            print(
                f"    env {e['env']} variant {info.variants[e['variant']]}: return {e['return']:.3f} [{per_agent}] in {e['length']} steps"
            )
    steps, returns = _random_gif(args.task, args.seed, info.episode_limit if args.gif_steps <= 0 else args.gif_steps, Path(args.gif))
    print(f"wrote {args.gif}: {steps} steps of random play, returns {[round(r, 3) for r in returns]}")
    return 0


def cmd_tasks(args: argparse.Namespace) -> int:
    tasks = envs.list_tasks()
    if args.json:
        print(
            json.dumps(
                [
                    {k: getattr(t, k) for k in ("id", "family", "n_agents", "obs_dim", "n_actions", "episode_limit", "variants")}
                    for t in tasks
                ],
                indent=1,
            )
        )
        return 0
    print(f"{'id':28} {'agents':>6} {'obs':>5} {'acts':>4} {'limit':>5} {'variants':>8}  description")
    for t in tasks:
        print(f"{t.id:28} {t.n_agents:6} {t.obs_dim:5} {t.n_actions:4} {t.episode_limit:5} {t.n_variants:8}  {t.description}")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    steps, returns = _random_gif(args.task, args.seed, args.steps, Path(args.out), args.variant)
    print(f"wrote {args.out}: {steps} steps of random play on {args.task}, returns {[round(r, 3) for r in returns]}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mate", description="MATE-RL: multi-agent task embeddings for teamwork adaptation.")
    p.add_argument(
        "--tasks-file", action="append", default=[], metavar="PATH", help="register the tasks of a .toml/.json task file first (repeatable)"
    )
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="random play on a task: returns, steps/s and a GIF (the default job)")
    d.add_argument("--task", default=DEFAULT_TASK, help=f"task id (default {DEFAULT_TASK}; see `mate tasks`)")
    d.add_argument("--num-envs", type=int, default=64, help="parallel envs for the throughput run (default 64)")
    d.add_argument("--steps", type=int, default=200_000, help="total env steps of random play (default 200000)")
    d.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    d.add_argument("--gif", default="out/demo.gif", help="GIF path (default out/demo.gif)")
    d.add_argument("--gif-steps", type=int, default=0, help="steps in the GIF (default: one full episode)")
    d.add_argument("--show", type=int, default=5, help="episodes to list (default 5)")
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser("tasks", help="list the registered tasks")
    t.add_argument("--json", action="store_true", help="print JSON")
    t.set_defaults(func=cmd_tasks)

    r = sub.add_parser("render", help="write a GIF of random play for any task")
    r.add_argument("--task", default=DEFAULT_TASK, help=f"task id (default {DEFAULT_TASK})")
    r.add_argument("--steps", type=int, default=100, help="max steps (default 100; stops at episode end)")
    r.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    r.add_argument("--variant", type=int, default=None, help="pin one variant (default: drawn)")
    r.add_argument("--out", default="out/random.gif", help="GIF path (default out/random.gif)")
    r.set_defaults(func=cmd_render)

    try:  # training commands need the `train` extras (torch)
        from mate import train_cli
    except ImportError:
        pass
    else:
        train_cli.register(sub)
        from mate import export_cli

        export_cli.register(sub)
        # reports and embedding analysis (scipy, matplotlib and scikit-learn are imported when used)
        from mate import analysis_cli, report_cli

        report_cli.register(sub)
        analysis_cli.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        for path in args.tasks_file:
            envs.register_task_file(path)
        return int(args.func(args) or 0)
    except MateError as e:
        print(f"mate: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
