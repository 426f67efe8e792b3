"""Throughput of the batched adapters (mate.interop) against the per-agent dict path that the
same clients take through the PettingZoo adapter, measured in one run.

For each client: random actions for `--steps` env steps of `--envs` instances, in one process,
CPU seconds; the figure is env-steps per second (one env step = one step of a whole team) and
the ratio batched / dict of the same client in this run.

- Gymnasium: `MateVectorEnv` against SuperSuit's `concat_vec_envs_v1` over the PettingZoo env
  (the documented way to vectorise a PettingZoo env for Gymnasium-style clients);
- SB3: `MateSb3VecEnv` against SuperSuit's SB3 vector env over the PettingZoo env;
- TorchRL: `MateTorchRLEnv.rollout` against TorchRL's `PettingZooWrapper` (one instance; TorchRL
  batches it with `ParallelEnv`/`SerialEnv`, here `SerialEnv` of `--envs` wrappers).
- RLlib (2.60, new API stack; `EnvRunner.sample` of one local runner, no Ray cluster): the dict
  path is RLlib's stock `MultiAgentEnvRunner` over its `ParallelPettingZooEnv` wrapper of the
  PettingZoo env (`num_envs_per_env_runner` copies in its `SyncVectorMultiAgentEnv`). Against it:
  `rllib-ma`, `MateMultiAgentEnvRunner` (the same runner stepping one `MateVectorMultiAgentEnv`),
  and `rllib-team`, RLlib's `SingleAgentEnvRunner` over `MateTeamVectorEnv` (the team as one
  agent); random actions, and `-ppo`: the runner's PPO module acting (explore), as in training.
  Only the sampling is timed (after a warm-up), not building the runners.

    .venv/bin/python benchmarks/bench_adapters.py --task lbf-8x8-2p-2f --envs 16 --steps 4000

A benchmark that prints figures, not a test; `--json PATH` writes them too.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from collections.abc import Callable

import numpy as np
import torch

from mate import envs


def _timed(fn: Callable[[], int | tuple[int, float]]) -> tuple[float, int]:
    """CPU seconds and env steps of `fn`; a function that times itself (the RLlib ones, which
    leave building their runner out) returns (steps, seconds)."""
    cpu = time.process_time()
    out = fn()
    if isinstance(out, tuple):
        return out[1], out[0]
    return time.process_time() - cpu, out


def gym_batched(task: str, e: int, steps: int) -> int:
    from mate.interop.gym_vector import MateVectorEnv

    env = MateVectorEnv(task, e, seed=0)
    env.reset(seed=0)
    acts = np.random.default_rng(0).integers(0, env.vec.n_actions, size=(64, e, env.vec.n_agents))
    for t in range(steps // e):
        env.step(acts[t % 64])
    return (steps // e) * e


def _supersuit(task: str, e: int, base_class: str):
    import supersuit as ss

    markov = ss.pettingzoo_env_to_vec_env_v1(envs.make(task, seed=0))
    return ss.concat_vec_envs_v1(markov, e, num_cpus=0, base_class=base_class)


def gym_dict(task: str, e: int, steps: int) -> int:
    vec = _supersuit(task, e, "gymnasium")
    n = envs.task_info(task).n_agents
    vec.reset(seed=0)
    acts = np.random.default_rng(0).integers(0, vec.action_space.n, size=(64, vec.num_envs))
    for t in range(steps // e):
        vec.step(acts[t % 64])
    assert vec.num_envs == e * n
    return (steps // e) * e


def sb3_batched(task: str, e: int, steps: int) -> int:
    from mate.interop.sb3_vec import MateSb3VecEnv

    vec = MateSb3VecEnv(task, e, seed=0)
    vec.reset()
    acts = np.random.default_rng(0).integers(0, vec.action_space.n, size=(64, vec.num_envs))
    for t in range(steps // e):
        vec.step(acts[t % 64])
    return (steps // e) * e


def sb3_dict(task: str, e: int, steps: int) -> int:
    vec = _supersuit(task, e, "stable_baselines3")
    vec.reset()
    acts = np.random.default_rng(0).integers(0, vec.action_space.n, size=(64, vec.num_envs))
    for t in range(steps // e):
        vec.step(acts[t % 64])
    return (steps // e) * e


def torchrl_batched(task: str, e: int, steps: int) -> int:
    from mate.interop.torchrl_env import MateTorchRLEnv

    env = MateTorchRLEnv(task, e, seed=0)
    env.rollout(steps // e, break_when_any_done=False)
    return (steps // e) * e


def torchrl_dict(task: str, e: int, steps: int) -> int:
    from torchrl.envs import PettingZooWrapper, SerialEnv

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = SerialEnv(e, lambda: PettingZooWrapper(envs.make(task, seed=0), use_mask=False))
        env.rollout(steps // e, break_when_any_done=False)
    env.close()
    return (steps // e) * e


def _rllib_sample(runner, e: int, steps: int, random_actions: bool) -> tuple[int, float]:
    runner.sample(num_timesteps=4 * e, random_actions=random_actions)  # warm-up (first calls build caches)
    cpu = time.process_time()
    episodes = runner.sample(num_timesteps=steps, random_actions=random_actions)
    cpu = time.process_time() - cpu
    done = sum(len(ep) for ep in episodes)  # env steps of the returned episode chunks
    runner.stop()
    return done, cpu


def _ppo_config():
    from ray.rllib.algorithms.ppo import PPOConfig

    warnings.filterwarnings("ignore", message=".*Overriding environment rllib-")  # each runner registers its gym id anew
    return PPOConfig().debugging(seed=0)


def rllib_ma_batched(task: str, e: int, steps: int, random_actions: bool = True) -> tuple[int, float]:
    from mate.interop.rllib_env import MateMultiAgentEnvRunner, multi_agent_config

    runner = MateMultiAgentEnvRunner(config=multi_agent_config(_ppo_config(), task, num_envs=e, seed=0))
    return _rllib_sample(runner, e, steps, random_actions)


def rllib_team_batched(task: str, e: int, steps: int, random_actions: bool = True) -> tuple[int, float]:
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    from mate.interop.rllib_env import team_config

    runner = SingleAgentEnvRunner(config=team_config(_ppo_config(), task, num_envs=e, seed=0))
    return _rllib_sample(runner, e, steps, random_actions)


def rllib_dict(task: str, e: int, steps: int, random_actions: bool = True) -> tuple[int, float]:
    from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    name = f"mate-pettingzoo-{task}"
    register_env(name, lambda _config: ParallelPettingZooEnv(envs.make(task, seed=0)))
    config = _ppo_config().environment(name).env_runners(num_envs_per_env_runner=e)
    config = config.multi_agent(policies={"shared"}, policy_mapping_fn=_shared_policy)
    return _rllib_sample(MultiAgentEnvRunner(config=config), e, steps, random_actions)


def _shared_policy(agent_id: str, episode: object, **kwargs: object) -> str:  # noqa: ARG001 - RLlib's signature
    return "shared"


def _acting(fn: Callable[..., tuple[int, float]]) -> Callable[[str, int, int], tuple[int, float]]:
    return lambda task, e, steps: fn(task, e, steps, random_actions=False)


CLIENTS = {
    "gymnasium": (gym_batched, gym_dict),
    "sb3": (sb3_batched, sb3_dict),
    "torchrl": (torchrl_batched, torchrl_dict),
    "rllib-ma": (rllib_ma_batched, rllib_dict),
    "rllib-ma-ppo": (_acting(rllib_ma_batched), _acting(rllib_dict)),
    "rllib-team": (rllib_team_batched, rllib_dict),
    "rllib-team-ppo": (_acting(rllib_team_batched), _acting(rllib_dict)),
}


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="lbf-8x8-2p-2f")
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=4000, help="env steps per measurement (all instances together)")
    p.add_argument("--dict-steps", type=int, default=None, help="env steps of the (slow) dict paths; default --steps / 4")
    p.add_argument("--clients", nargs="*", default=list(CLIENTS))
    p.add_argument("--repeat", type=int, default=1, help="measure each side this many times (alternating) and keep its best rate")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    dict_steps = args.dict_steps or max(args.envs, args.steps // 4)
    print(f"cpu: {cpu_model()}; task {args.task}; {args.envs} instances; torch threads 1")
    print("| client | batched env-steps/s | dict path env-steps/s | batched / dict |")
    print("|---|---:|---:|---:|")
    rows = []
    for name in args.clients:
        batched, via_dict = CLIENTS[name]
        b_rate = d_rate = 0.0
        for _ in range(args.repeat):  # alternating, the best rate of each side
            b_cpu, b_steps = _timed(lambda b=batched: b(args.task, args.envs, args.steps))
            d_cpu, d_steps = _timed(lambda d=via_dict: d(args.task, args.envs, dict_steps))
            b_rate, d_rate = max(b_rate, b_steps / b_cpu), max(d_rate, d_steps / d_cpu)
        rows.append({"client": name, "batched_steps_per_s": b_rate, "dict_steps_per_s": d_rate, "ratio": b_rate / d_rate})
        print(f"| {name} | {b_rate:,.0f} | {d_rate:,.0f} | {b_rate / d_rate:.1f}x |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"task": args.task, "envs": args.envs, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
