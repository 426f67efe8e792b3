"""The n-step rollout buffer that acting fills and the updates read.

Convention: `obs[t]` is the input of step t, `obs[T]` the bootstrap observation; `actions[t]`,
`rewards[t]`, `terminated[t]`, `truncated[t]` belong to step t; `next_obs[t]` is the true next
observation (`final_obs` where step t ended the episode, the reset observation is in `obs[t+1]`).
It depends on nothing else of the method, so the losses (`maa2c`, `mate`) and acting (`rollout`)
all read it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Rollout"]


@dataclass
class Rollout:
    """Preallocated buffers of one n-step rollout (T steps × E envs × N agents)."""

    obs: torch.Tensor  # (T+1, E, N, D)
    next_obs: torch.Tensor  # (T, E, N, D)
    emb: torch.Tensor  # (T, E, N, 2d) embedding used at step t
    final_emb: torch.Tensor  # (T, E, N, 2d) embedding of the trajectory including step t (paper)
    actions: torch.Tensor  # (T, E, N) long
    rewards: torch.Tensor  # (T, E, N) raw rewards
    terminated: torch.Tensor  # (T, E) bool
    truncated: torch.Tensor  # (T, E) bool
    actor_hidden: torch.Tensor  # (N, T, E, H) actor state fed into step t
    encoder_hidden: torch.Tensor  # (encoders, T, E, He) encoder state before transition t
    prev_done: torch.Tensor  # (E,) bool: the step before this rollout ended an episode

    @classmethod
    def allocate(cls, t: int, e: int, n: int, d: int, emb_dim: int, h: int, n_enc: int, he: int) -> Rollout:
        return cls(
            obs=torch.zeros(t + 1, e, n, d),
            next_obs=torch.zeros(t, e, n, d),
            emb=torch.zeros(t, e, n, emb_dim),
            final_emb=torch.zeros(t, e, n, emb_dim),
            actions=torch.zeros(t, e, n, dtype=torch.long),
            rewards=torch.zeros(t, e, n),
            terminated=torch.zeros(t, e, dtype=torch.bool),
            truncated=torch.zeros(t, e, dtype=torch.bool),
            actor_hidden=torch.zeros(n, t, e, h),
            encoder_hidden=torch.zeros(n_enc, t, e, he),
            prev_done=torch.ones(e, dtype=torch.bool),
        )

    @property
    def done(self) -> torch.Tensor:
        return self.terminated | self.truncated

    def episode_starts(self) -> torch.Tensor:
        """(T, E) bool: step t is the first of an episode (the step before it ended one)."""
        return torch.cat([self.prev_done[None], self.done[:-1]], dim=0)
