"""Evaluation of the current team on env instances of its own (stochastic and greedy
policies), and the linear variant probe of the task embeddings.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mate.algo.diagnostics import variant_probe
from mate.algo.maa2c import Maa2c
from mate.algo.mate import TaskEmbedding
from mate.algo.rollout import EmbeddingRollout
from mate.config.profile import ProfileConfig
from mate.config.train import TrainConfig
from mate.training.rundir import EVAL_LOG
from mate.training.state import RunLog, RunState


class Evaluator:
    """Evaluation on env instances of its own (stochastic and greedy policies), plus the linear
    variant probe of the task embeddings on tasks with several variants."""

    def __init__(self, envs: Any, cfg: TrainConfig, n_variants: int):
        self.cfg = cfg
        self.env = envs.VecEnv(cfg.task, cfg.eval_episodes, seed=cfg.seed + 1_000_003) if cfg.eval_episodes > 0 else None
        probe = cfg.uses_mate and n_variants > 1 and cfg.probe_episodes > 1
        self.probe_env = envs.VecEnv(cfg.task, cfg.probe_episodes, seed=cfg.seed + 2_000_003) if probe else None
        self.n_variants = n_variants

    def run(self, agent: Maa2c, mate: TaskEmbedding | None, state: RunState, log: RunLog) -> dict[str, float]:
        """Evaluate now; rows go to eval.csv (and diagnostics.csv); returns the mean returns."""
        out: dict[str, float] = {}
        seed = eval_seed(self.cfg.seed, state.eval_count)
        if self.env is not None:
            for mode, greedy in (("stochastic", False), ("greedy", True)):
                eps = evaluate(agent, mate, self.env, self.cfg.profile_settings, greedy=greedy, seed=seed)
                rets = np.array([ep["return"] for ep in eps], dtype=np.float64)
                lens = np.array([ep["length"] for ep in eps], dtype=np.float64)
                mean = float(rets.mean()) if len(rets) else float("nan")
                std, mean_len = (float(rets.std()), float(lens.mean())) if len(rets) else (float("nan"), float("nan"))
                log.row(EVAL_LOG, [state.global_step, mode, len(eps), mean, std, mean_len, ";".join(f"{r:.6g}" for r in rets)])
                log.scalar(f"eval/{mode}_return", mean, state.global_step)
                out[mode] = mean
        if self.probe_env is not None and mate is not None:
            recorded: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
            evaluate(agent, mate, self.probe_env, self.cfg.profile_settings, greedy=False, seed=seed, record=recorded)
            emb = np.concatenate([r[0] for r in recorded])  # (S, N, 2d)
            variants, episode = np.concatenate([r[1] for r in recorded]), np.concatenate([r[2] for r in recorded])
            accs = []
            for i in range(emb.shape[1]):
                res = variant_probe(emb[:, i], variants, episode, self.n_variants)
                if res:
                    accs.append(res["accuracy"])
                    log.diagnostic(state.global_step, f"probe/accuracy_agent_{i}", res["accuracy"])
                    chance = res["chance"]
            if accs:
                log.diagnostic(state.global_step, "probe/accuracy", float(np.mean(accs)))
                log.diagnostic(state.global_step, "probe/chance", chance)
        state.eval_count += 1
        state.last_eval_step, state.last_eval = state.global_step, out
        return out


def eval_seed(run_seed: int, eval_count: int) -> int:
    """The seed of a run's `eval_count`-th evaluation: `run_seed · 7919 + eval_count`, reduced
    modulo 2^63 so that every seed the config accepts (up to `MAX_SEED`) gives one that torch's
    generator and the envs take (the same value as before for every seed below 10^15)."""
    return (run_seed * 7919 + eval_count) % (1 << 63)


@torch.inference_mode()
def evaluate(
    agent: Maa2c,
    mate: TaskEmbedding | None,
    env: Any,
    profile: ProfileConfig,
    *,
    greedy: bool,
    seed: int,
    record: list | None = None,
) -> list[dict]:
    """Exactly `env.num_envs` episodes, the first one of each env instance.

    The env is reset with `seed` and actions are sampled from a generator seeded with `seed`, so
    evaluation neither reads nor advances the training RNG streams. `record`: a list that receives,
    per step, the embeddings  # (E', N, 2d) acted on by the envs still in their first episode,
    with those episodes' variants and env indices.
    """
    gen = torch.Generator().manual_seed(seed)
    e = env.num_envs
    obs = torch.from_numpy(np.array(env.reset(seed=seed), dtype=np.float32))
    env.pop_episodes()
    hidden = agent.initial_hidden(e)
    embed = EmbeddingRollout(mate, e, agent.n_agents, agent.obs_dim, profile, evaluation=True)
    finished: dict[int, dict] = {}
    running = np.ones(e, dtype=bool)
    for step in range(10 * env.episode_limit + 10):
        emb, _ = embed.before_act(obs, step)
        if record is not None:
            record.append((emb[running].numpy().copy(), np.asarray(env.variant_indices())[running], np.nonzero(running)[0]))
        actions, hidden = agent.act(obs, emb, hidden, greedy=greedy, generator=gen)
        next_obs, rewards, term, trunc = env.step(actions.numpy())
        done = torch.from_numpy(np.logical_or(term, trunc))
        embed.after_step(obs, actions, torch.from_numpy(np.array(rewards, dtype=np.float32)), done)
        obs = torch.from_numpy(np.array(next_obs, dtype=np.float32))
        hidden = hidden.masked_fill(done[None, :, None], 0.0)
        for ep in env.pop_episodes():
            finished.setdefault(ep["env"], ep)
            running[ep["env"]] = False
        if len(finished) == e:
            break
    return [finished[i] for i in sorted(finished)]
