"""Population training prototype: K seeds of one MAA2C configuration as one batched model.

The per-agent networks are already stacked along a leading agent axis (`mate.algo.networks`), so
K seeds of an N-agent task are the same modules built with K*N stacked agents: seed k's agents are
rows k*N .. k*N+N-1. Each seed keeps its own envs (`VecEnv` with its own seed), its own sampling
noise generator and, since Adam is elementwise and the MAA2C update has no gradient clipping by
default, its own optimiser state (one fused Adam over the stacked parameters updates each seed's
slice exactly as a per-seed Adam would). The loss is `a2c_loss` over all K*N agents: it sums its
per-agent terms, so its gradient for each seed's parameters is that seed's own loss gradient. The
critics of seed k read seed k's joint observation. Returns are `n_step_returns` per seed.

This measures only the compute cost of the batched cycle (acting, returns, update) against the
same prototype at K=1 and the real training loop's cycle, all in one process, CPU time:

    .venv/bin/python benchmarks/bench_population.py --k 3

Aggregate throughput per core of K batched seeds against one seed per process is K * t1 / tK.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np
import torch

import mate.envs as envs
from mate.algo.maa2c import a2c_loss, gumbel_noise, make_adam, n_step_returns, soft_update, standardise_rewards
from mate.algo.networks import Critics, RecurrentActors
from mate.config import make_config


class Population:
    """K seeds of MAA2C (paper settings) as one stacked model."""

    def __init__(self, task: str, k: int, seeds: list[int]):
        cfg = make_config(task, "maa2c")
        self.cfg = m = cfg.maa2c
        self.k = k
        self.envs = [envs.VecEnv(task, m.num_envs, seed=s) for s in seeds]
        e0 = self.envs[0]
        self.e, self.n, self.d, self.a = m.num_envs, e0.n_agents, e0.obs_dim, e0.n_actions
        torch.manual_seed(seeds[0])
        kn = k * self.n
        self.actors = RecurrentActors(kn, self.d, self.a, m.actor_hidden)
        self.critics = Critics(kn, self.n * self.d, m.critic_hidden)
        self.target = copy.deepcopy(self.critics).requires_grad_(False)
        self.opt = make_adam([*self.actors.parameters(), *self.critics.parameters()], lr=m.lr, eps=cfg.profile_settings.adam_eps)
        self.gens = [torch.Generator().manual_seed(s) for s in seeds]
        t = m.n_steps
        self.obs = torch.zeros(t + 1, self.e, kn, self.d)
        self.actions = torch.zeros(t, self.e, kn, dtype=torch.long)
        self.rewards = torch.zeros(t, self.e, kn)
        self.done = torch.zeros(t, self.e, k, dtype=torch.bool)
        self.hidden_store = torch.zeros(kn, t, self.e, m.actor_hidden)
        self.hidden = torch.zeros(kn, self.e, m.actor_hidden)
        for i, env in enumerate(self.envs):
            self.obs[0, :, i * self.n : (i + 1) * self.n] = torch.from_numpy(np.array(env.reset(seed=seeds[i])))

    def joint(self, obs: torch.Tensor) -> torch.Tensor:
        """obs  # (B, K*N, D) → each agent's critic input, its own seed's joint observation  # (K*N, B, N*D)."""
        b = obs.shape[0]
        j = obs.reshape(b, self.k, 1, self.n * self.d).expand(b, self.k, self.n, self.n * self.d)
        return j.reshape(b, self.k * self.n, -1).transpose(0, 1)

    def cycle(self) -> None:
        t_len, n = self.cfg.n_steps, self.n
        with torch.inference_mode():
            noise = torch.cat([gumbel_noise((t_len, n, self.e, self.a), g) for g in self.gens], dim=1)
            for t in range(t_len):
                self.hidden_store[:, t].copy_(self.hidden)
                logits, self.hidden = self.actors(self.obs[t].movedim(-2, 0), self.hidden)
                acts = (logits + noise[t]).argmax(-1).t()  # (E, K*N)
                self.actions[t].copy_(acts)
                for i, env in enumerate(self.envs):
                    o, r, term, trunc = env.step(self.actions[t, :, i * n : (i + 1) * n].numpy())
                    self.obs[t + 1, :, i * n : (i + 1) * n] = torch.from_numpy(o)
                    self.rewards[t, :, i * n : (i + 1) * n] = torch.from_numpy(r)
                    d = torch.from_numpy(np.logical_or(term, trunc))
                    self.done[t, :, i] = d
                    if bool(d.any()):
                        self.hidden[i * n : (i + 1) * n] = self.hidden[i * n : (i + 1) * n].masked_fill(d[None, :, None], 0.0)
                    env.pop_episodes()
            boot = self.target(self.joint(self.obs[-1])).t()  # (E, K*N)
            rew = standardise_rewards(self.rewards)
            returns = torch.cat(
                [
                    n_step_returns(
                        rew[..., i * n : (i + 1) * n],
                        self.done[..., i],
                        torch.zeros_like(self.done[..., i]),
                        boot[:, i * n : (i + 1) * n],
                        self.cfg.gamma,
                    )
                    for i in range(self.k)
                ],
                dim=-1,
            )
        obs, hid = self.obs[:-1].clone(), self.hidden_store.clone()
        b = t_len * self.e
        logits, _ = self.actors(obs.movedim(-2, 0).flatten(1, 2), hid.flatten(1, 2))
        values = self.critics(self.joint(obs.reshape(b, self.k * n, -1)))
        loss, _ = a2c_loss(
            logits, self.actions.reshape(b, -1).t(), values, returns.reshape(b, -1).t(), self.cfg.value_coef, self.cfg.entropy_coef
        )
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        soft_update(self.target, self.critics, self.cfg.tau)
        self.obs[0].copy_(self.obs[-1])


def per_cycle(f, cycles: int, blocks: int) -> float:
    for _ in range(20):
        f()
    best = float("inf")
    for _ in range(blocks):
        t0 = time.process_time()
        for _ in range(cycles):
            f()
        best = min(best, (time.process_time() - t0) / cycles)
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="rware-tiny-2ag")
    p.add_argument("--k", type=int, default=3)
    p.add_argument("--cycles", type=int, default=50)
    p.add_argument("--blocks", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_training as bt

    loop_cycle = bt.setup_cycle(args.task, "maa2c")[0]
    one, many = Population(args.task, 1, [0]), Population(args.task, args.k, list(range(args.k)))
    res: dict[str, list[float]] = {"loop": [], "k1": [], "kK": []}
    for _ in range(args.blocks):  # interleaved: all three saw the same load
        res["loop"].append(per_cycle(loop_cycle, args.cycles, 1))
        res["k1"].append(per_cycle(one.cycle, args.cycles, 1))
        res["kK"].append(per_cycle(many.cycle, args.cycles, 1))
    loop_t, t1, tk = (1e3 * min(v) for v in res.values())
    print(f"CPU {bt.cpu_model()}, torch {torch.__version__}, {args.task}, MAA2C paper settings, CPU ms per 50-step cycle (per seed)")
    print(f"training loop (1 seed): {loop_t:.2f} ms; prototype K=1: {t1:.2f} ms; prototype K={args.k} batched: {tk:.2f} ms")
    print(
        f"aggregate throughput per core, K={args.k} batched vs one seed per process: {args.k * t1 / tk:.2f}x (prototype K=1), {args.k * loop_t / tk:.2f}x (the loop)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
