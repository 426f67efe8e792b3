"""MAA2C: recurrent actors, centralised critics with target critics, n-step returns and the A2C
loss. The loss is `a2c_loss`; everything else here prepares its inputs or applies its gradient.

Tensor layout: rollout tensors are `(steps, envs, agents, ...)`; network inputs carry a leading
agent axis `(agents, batch, features)` because the per-agent networks are stacked (`networks.py`).
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING

import torch
from torch import nn
from torch.nn import functional as F

from mate.algo.networks import Critics, RecurrentActors
from mate.config.profile import ProfileConfig
from mate.config.train import Maa2cConfig
from mate.errors import NonFiniteLossError

if TYPE_CHECKING:
    from mate.algo.buffer import Rollout


# ---------------------------------------------------------------------------------------------
# the maths


def standardise_rewards(rewards: torch.Tensor) -> torch.Tensor:
    """Per-agent z-score over the whole (steps × envs) batch, `(r − mean) / (std + 1e-5)` with
    torch's unbiased std, as in the published runs (docs/training.md, "Rewards")."""
    flat = rewards.reshape(-1, rewards.shape[-1])
    if flat.shape[0] < 2:
        return rewards - flat.mean(0)
    return (rewards - flat.mean(0)) / (flat.std(0) + 1e-5)


def n_step_returns(
    rewards: torch.Tensor,  # (T, E, N)
    terminated: torch.Tensor,  # (T, E) bool
    truncated: torch.Tensor,  # (T, E) bool
    bootstrap_value: torch.Tensor,  # (E, N) value of the observation after the last step
    gamma: float,
    *,
    truncation_values: torch.Tensor | None = None,  # (T, E, N) value of final_obs where truncated
    mask_offset: int = 1,
    prev_done: torch.Tensor | None = None,  # (E,) bool: did the step before this batch end an episode
) -> torch.Tensor:
    """n-step returns `R_t` for t = 0..T−1  # (T, E, N).

    `mask_offset=1` (correct): `R_t = r_t + γ [(1 − done_t) R_{t+1} + trunc_t V(final_obs_t)]`,
    where the bracket's second term is used only when `truncation_values` is given (otherwise a
    truncation ends the return like a termination).
    `mask_offset=0` (released code): `R_t = r_t + γ m_t R_{t+1}` with `m_t = 1 − done_{t−1}` and
    `m_0 = 1 − prev_done`; every episode end is treated alike.
    """
    done = terminated | truncated
    base = rewards
    if mask_offset == 0:
        if prev_done is None:
            prev_done = torch.ones_like(done[0])
        discount = gamma * torch.cat([prev_done[None], done[:-1]], dim=0).logical_not().to(rewards.dtype)
    else:
        discount = gamma * done.logical_not().to(rewards.dtype)
        if truncation_values is not None:
            trunc_only = (truncated & terminated.logical_not()).to(rewards.dtype)
            base = rewards + gamma * trunc_only.unsqueeze(-1) * truncation_values
    discount = discount.unsqueeze(-1)  # (T, E, 1)
    ret, out = bootstrap_value, []
    for t in reversed(range(rewards.shape[0])):
        ret = base[t] + discount[t] * ret
        out.append(ret)
    return torch.stack(out[::-1])


def a2c_loss(
    logits: torch.Tensor,  # (N, B, K)
    actions: torch.Tensor,  # (N, B) long
    values: torch.Tensor,  # (N, B)
    returns: torch.Tensor,  # (N, B)
    value_coef: float,
    entropy_coef: float,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The A2C loss: per agent `−mean(Â log π(a)) + c_v mean((R − V)²) − c_ent mean(H(π))` with
    `Â = stopgrad(R − V)`, means over the batch, summed over agents (as released). Returns the
    total and the per-agent parts  # (N,) each."""
    logp_all = F.log_softmax(logits, dim=-1)
    logp = logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    entropy = -(logp_all.exp() * logp_all).sum(-1).mean(-1)
    advantages = returns - values
    value_loss = advantages.pow(2).mean(-1)
    actor_loss = -(advantages.detach() * logp).mean(-1)
    per_agent = actor_loss + value_coef * value_loss - entropy_coef * entropy
    return per_agent.sum(), {"actor_loss": actor_loss, "value_loss": value_loss, "entropy": entropy}


def gumbel_noise(shape: tuple[int, ...] | torch.Size, generator: torch.Generator | None = None) -> torch.Tensor:
    """Standard Gumbel samples `−log(−log u)`, u ~ U(0, 1) (u = 0 mapped to the smallest float):
    `argmax(logits + g)` is an exact sample of `softmax(logits)`."""
    u = torch.rand(shape, generator=generator).clamp_(min=torch.finfo(torch.float32).tiny)
    return u.log_().neg_().log_().neg_()


def make_adam(params: list[nn.Parameter], lr: float, eps: float) -> torch.optim.Adam:
    """`torch.optim.Adam` with its fused CPU kernel where this torch has one, else `foreach`."""
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, eps=eps, foreach=True)


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """`θ' ← (1 − τ) θ' + τ θ` for every parameter pair, in one `torch._foreach_lerp_` (the same
    `lerp` per tensor, bit for bit, without a Python-level call per parameter)."""
    targets: list[torch.Tensor] = list(target.parameters())
    sources: list[torch.Tensor] = list(source.parameters())
    if len(targets) != len(sources):
        raise ValueError(f"soft_update: {len(targets)} target parameters against {len(sources)} source parameters")
    with torch.no_grad():
        torch._foreach_lerp_(targets, sources, tau)


# ---------------------------------------------------------------------------------------------
# the agents


class Maa2c(nn.Module):
    """Actors, critics, target critics and the one Adam optimiser over actors and critics."""

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, emb_dim: int, cfg: Maa2cConfig, profile: ProfileConfig):
        super().__init__()
        self.n_agents, self.obs_dim, self.n_actions, self.emb_dim = n_agents, obs_dim, n_actions, emb_dim
        self.cfg, self.profile = cfg, profile
        self.actors = RecurrentActors(n_agents, obs_dim + emb_dim, n_actions, cfg.actor_hidden)
        self.critics = Critics(n_agents, n_agents * obs_dim + emb_dim, cfg.critic_hidden)
        self.target_critics = copy.deepcopy(self.critics).requires_grad_(False)
        self.optimiser = make_adam([*self.actors.parameters(), *self.critics.parameters()], lr=cfg.lr, eps=profile.adam_eps)

    def initial_hidden(self, batch: int) -> torch.Tensor:
        return torch.zeros(self.n_agents, batch, self.cfg.actor_hidden)

    def actor_inputs(self, obs: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """obs  # (..., N, D), emb  # (..., N, 2d) → (N, ..., D + 2d)."""
        x = torch.cat([obs, emb], dim=-1) if self.emb_dim else obs
        return x.movedim(-2, 0)

    def critic_inputs(self, obs: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """obs  # (B, N, D), emb  # (B, N, 2d) → the joint observation plus each agent's own
        embedding  # (N, B, N·D + 2d)."""
        b = obs.shape[0]
        joint = obs.reshape(1, b, -1).expand(self.n_agents, b, -1)
        return torch.cat([joint, emb.transpose(0, 1)], dim=-1) if self.emb_dim else joint

    @torch.no_grad()
    def act(
        self,
        obs: torch.Tensor,  # (B, N, D)
        emb: torch.Tensor,  # (B, N, 2d)
        hidden: torch.Tensor,  # (N, B, H)
        greedy: bool = False,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,  # (N, B, K) Gumbel noise drawn ahead
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sampled (Gumbel-max) or greedy actions  # (B, N) and the new actor hidden state."""
        logits, h_new = self.actors(self.actor_inputs(obs, emb), hidden)
        if not greedy:
            logits = logits + (noise if noise is not None else gumbel_noise(logits.shape, generator))
        return logits.argmax(-1).t(), h_new

    @torch.no_grad()
    def target_values(self, obs: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """Target-critic values  # (B, N)."""
        return self.target_critics(self.critic_inputs(obs, emb)).t()

    def returns(self, batch: Rollout, bootstrap_emb: torch.Tensor) -> torch.Tensor:
        """The rollout's n-step returns  # (T, E, N), from the (standardised) rewards and the
        target critics' values of the bootstrap observation (and, where an episode was truncated
        and the profile says so, of its final observation)."""
        cfg, profile = self.cfg, self.profile
        rewards = standardise_rewards(batch.rewards) if cfg.standardise_rewards else batch.rewards
        bootstrap_value = self.target_values(batch.obs[-1], bootstrap_emb)  # (E, N)
        truncation_values = None
        if profile.bootstrap_truncation and profile.returns_mask_offset == 1 and bool(batch.truncated.any()):
            where = batch.truncated.nonzero(as_tuple=True)  # V_target(final_obs_t) where step t was truncated
            truncation_values = torch.zeros_like(rewards)
            truncation_values[where] = self.target_values(batch.next_obs[where], batch.final_emb[where])
        return n_step_returns(
            rewards,
            batch.terminated,
            batch.truncated,
            bootstrap_value,
            cfg.gamma,
            truncation_values=truncation_values,
            mask_offset=profile.returns_mask_offset,
            prev_done=batch.prev_done,
        )

    def loss(self, batch: Rollout, returns: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """`a2c_loss` on a rollout. The actors restart each step from the hidden state stored
        while acting (as released), or with `actor_bptt` unroll the segment from its first stored
        state with gradients through time."""
        t_len, e, n = batch.rewards.shape
        emb = batch.emb.detach()  # the stop-gradient: no RL gradient reaches the task encoders
        x = self.actor_inputs(batch.obs[:-1], emb)  # (N, T, E, D + 2d)
        if self.profile.actor_bptt:
            logits, _ = self.actors.unroll(x, batch.actor_hidden[:, 0], batch.episode_starts())
            logits = logits.flatten(1, 2)
        else:
            logits, _ = self.actors(x.flatten(1, 2), batch.actor_hidden.flatten(1, 2))
        b = t_len * e
        values = self.critics(self.critic_inputs(batch.obs[:-1].reshape(b, n, -1), emb.reshape(b, n, -1)))
        actions = batch.actions.reshape(b, n).t()
        return a2c_loss(logits, actions, values, returns.reshape(b, n).t(), self.cfg.value_coef, self.cfg.entropy_coef)

    def update(self, batch: Rollout, returns: torch.Tensor) -> dict[str, torch.Tensor]:
        """One optimiser step on the rollout's loss (clipped if configured), then the soft update
        of the target critics. Returns the loss and its per-agent parts (tensors; converted only
        when logged)."""
        loss, parts = self.loss(batch, returns)
        if not torch.isfinite(loss):
            raise NonFiniteLossError(f"non-finite MAA2C loss {loss.item()}")
        self.optimiser.zero_grad()
        loss.backward()
        if self.cfg.max_grad_norm:
            nn.utils.clip_grad_norm_(self.optimiser.param_groups[0]["params"], self.cfg.max_grad_norm, foreach=True)
        self.optimiser.step()
        soft_update(self.target_critics, self.critics, self.cfg.tau)
        return {"loss": loss.detach(), **{k: v.detach() for k, v in parts.items()}}
