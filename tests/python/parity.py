"""Parity helpers for the export tests: the same acting loop over the torch training modules
(`TorchTeam`) and over onnxruntime sessions of a bundle (`OnnxTeam`, the product's
`mate.export.team.Team`), and a rollout that runs both and returns their largest difference."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from mate.algo.maa2c import Maa2c
from mate.algo.mate import MixMate, TaskEmbedding
from mate.algo.rollout import EmbeddingRollout
from mate.config.train import TrainConfig
from mate.export.team import Team


class TorchTeam:
    """The training modules acting exactly as `mate.training.evaluation.evaluate` runs them (`Maa2c.actors` and an
    evaluation-mode `EmbeddingRollout`), batched over envs. The ONNX side is held to this."""

    def __init__(self, agent: Maa2c, mate: TaskEmbedding | None, cfg: TrainConfig, batch: int):
        self.agent, self.mate, self.cfg, self.batch = agent, mate, cfg, batch
        self.reset()

    def reset(self) -> None:
        n, b = self.agent.n_agents, self.batch
        self.actor_h = self.agent.initial_hidden(b)
        self.rollout = EmbeddingRollout(self.mate, b, n, self.agent.obs_dim, self.cfg.profile_settings, evaluation=True)
        self.step = 0

    @torch.no_grad()
    def logits(self, obs: np.ndarray) -> np.ndarray:
        """obs  # (B, N, D) → logits  # (B, N, K); advances the actor state."""
        obs_t = torch.from_numpy(obs)
        emb, _ = self.rollout.before_act(obs_t, self.step)
        logits, self.actor_h = self.agent.actors(self.agent.actor_inputs(obs_t, emb), self.actor_h)
        return logits.transpose(0, 1).numpy()

    @torch.no_grad()
    def observe(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, done: np.ndarray) -> None:
        done_t = torch.from_numpy(done.astype(bool))
        self.rollout.after_step(torch.from_numpy(obs), torch.from_numpy(actions).long(), torch.from_numpy(rewards), done_t)
        self.actor_h = torch.where(done_t[None, :, None], torch.zeros_like(self.actor_h), self.actor_h)
        self.step += 1

    def embeddings(self) -> np.ndarray:
        return self.rollout.state["emb"].numpy().copy()


OnnxTeam = Team
"""A bundle acting under onnxruntime in Python: the documented `mate.export.team.Team`, the
reference the Rust runtime is held to."""


def parity_rollout(
    torch_team: TorchTeam,
    onnx_team: OnnxTeam,
    env: Any,
    steps: int,
    *,
    seed: int = 0,
    on_step: Callable[[int, float], None] | None = None,
) -> dict[str, float]:
    """Run both teams side by side for `steps` steps on `env` (a `VecEnv`), acting greedily on the
    torch logits, carrying every recurrent state. Returns the largest absolute differences of
    logits, embeddings and (Mix) mixing weights, and the fraction of equal greedy actions."""
    obs = np.array(env.reset(seed=seed), dtype=np.float32)
    torch_team.reset()
    onnx_team.reset()
    worst = {"logits": 0.0, "embedding": 0.0, "mixing_weights": 0.0}
    same = 0
    for t in range(steps):
        lt, lo = torch_team.logits(obs), onnx_team.logits(obs)
        worst["logits"] = max(worst["logits"], float(np.abs(lt - lo).max()))
        actions = lt.argmax(-1)
        same += int((lo.argmax(-1) == actions).sum())
        w_o = onnx_team.mixing_weights(obs)
        if w_o is not None:
            assert isinstance(torch_team.mate, MixMate)
            w_t = torch_team.mate.mixing_weights(torch.from_numpy(obs)).detach().numpy()
            worst["mixing_weights"] = max(worst["mixing_weights"], float(np.abs(w_t - w_o).max()))
        next_obs, rewards, term, trunc = env.step(actions.astype(np.int64))
        done = np.logical_or(term, trunc)
        rew = np.array(rewards, dtype=np.float32)
        torch_team.observe(obs, actions, rew, done)
        onnx_team.observe(obs, actions, rew, done)
        diff = np.abs(torch_team.embeddings() - onnx_team.embeddings())
        worst["embedding"] = max(worst["embedding"], float(diff.max(initial=0.0)))
        obs = np.array(next_obs, dtype=np.float32)
        if on_step is not None:
            on_step(t, worst["logits"])
    worst["same_actions"] = same / (steps * obs.shape[0] * obs.shape[1])
    return worst
