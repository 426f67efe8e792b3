"""MAA2C with recurrent actors, centralised critics and optional MATE task embeddings.

Read `train()` top to bottom: set up → (collect an n-step rollout → MAA2C update → MATE update →
log / evaluate / checkpoint) until the step budget is spent. Behaviour that differs between the
paper and the released code is selected by `cfg.profile_settings` (see `mate.config`).

Tensor layout: rollout tensors are `(steps, envs, agents, ...)`; network inputs carry a leading
agent axis `(agents, batch, features)` because the per-agent networks are batched (`networks.py`).
"""

from __future__ import annotations

import copy
import csv
import json
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from mate.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_checkpoint
from mate.config import Maa2cConfig, ProfileConfig, TrainConfig, TrainingError
from mate.embeddings import EmbeddingRollout, TaskEmbedding, make_mate
from mate.networks import (
    Critics,
    RecurrentActors,
    RecurrentCache,
    adam_step,
    clip_grad_flat,
    lerp_params,
    make_adam,
    outputs_from_cache,
)


class NonFiniteLossError(TrainingError):
    """A loss became NaN or Inf; the run stopped and the last good checkpoint was kept."""


# ---------------------------------------------------------------------------------------------
# the maths, as small pure functions (tested against hand-computed values)


def standardise_rewards(rewards: torch.Tensor) -> torch.Tensor:
    """Per-agent z-score over the whole (steps × envs) batch: `(r − mean) / (std + 1e-5)`,
    with torch's unbiased std, as in the published runs (spec §1.3 step 1)."""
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
    """n-step returns `R_t` for t = 0..T−1.

    `mask_offset=1` (correct): `R_t = r_t + γ [(1 − done_t) R_{t+1} + trunc_t V(final_obs_t)]`,
    where the bracket's second term is used only when `truncation_values` is given (otherwise a
    truncation ends the return like a termination).
    `mask_offset=0` (released code): `R_t = r_t + γ m_t R_{t+1}` with `m_t = 1 − done_{t−1}`
    and `m_0 = 1 − prev_done`; every episode end is treated alike.
    """
    done = terminated | truncated
    if mask_offset == 0:
        if prev_done is None:
            prev_done = torch.ones_like(done[0])
        discount = torch.cat([prev_done[None], done[:-1]], dim=0).logical_not().to(rewards.dtype).mul_(gamma)
        base = rewards
    else:
        discount = done.logical_not().to(rewards.dtype).mul_(gamma)  # γ (1 − done_t)
        base = rewards
        if truncation_values is not None:
            trunc_only = (truncated & terminated.logical_not()).to(rewards.dtype)
            base = torch.addcmul(rewards, trunc_only.unsqueeze(-1), truncation_values, value=gamma)
    discount = discount.unsqueeze(-1)  # (T, E, 1)
    ret = bootstrap_value
    out = []
    for t in reversed(range(rewards.shape[0])):
        ret = torch.addcmul(base[t], discount[t], ret)
        out.append(ret)
    return torch.stack(out[::-1])


def a2c_losses(
    logits: torch.Tensor,  # (N, B, K)
    actions: torch.Tensor,  # (N, B) long
    values: torch.Tensor,  # (N, B)
    returns: torch.Tensor,  # (N, B)
    value_coef: float,
    entropy_coef: float,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Per-agent means over the batch, summed over agents (spec §1.3 step 4)."""
    logp_all = F.log_softmax(logits, dim=-1)
    logp = logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    entropy = -(logp_all.exp() * logp_all).sum(-1).mean(-1)  # (N,)
    advantages = returns - values
    value_loss = advantages.pow(2).mean(-1)
    actor_loss = -(advantages.detach() * logp).mean(-1)
    per_agent = actor_loss + value_coef * value_loss - entropy_coef * entropy
    return per_agent.sum(), {"actor_loss": actor_loss, "value_loss": value_loss, "entropy": entropy}


class _WithGradients(torch.autograd.Function):
    """`total` as a function of `logits` and `values` whose gradients are already known: the
    backward returns `d_logits` and `d_values` scaled by the incoming gradient. One autograd node
    instead of the ~20 of the composed formula (per-op overhead dominates at these sizes)."""

    @staticmethod
    def forward(ctx, logits, values, total, d_logits, d_values):  # type: ignore[override]
        ctx.save_for_backward(d_logits, d_values)
        return total.clone()

    @staticmethod
    def backward(ctx, grad_total):  # type: ignore[override]
        d_logits, d_values = ctx.saved_tensors
        return d_logits * grad_total, d_values * grad_total, None, None, None


def a2c_loss_fused(
    logits: torch.Tensor,  # (N, B, K)
    actions: torch.Tensor,  # (N, B) long
    values: torch.Tensor,  # (N, B)
    returns: torch.Tensor,  # (N, B)
    value_coef: float,
    entropy_coef: float,
) -> tuple[torch.Tensor, Any]:
    """The total of `a2c_losses` with the closed-form gradient of `a2c_loss_and_grads` for
    autograd, and a function returning its per-agent parts (computed only when asked for: they
    are needed only for logging)."""
    with torch.no_grad():
        total, d_logits, d_values, parts = a2c_loss_and_grads(logits, actions, values, returns, value_coef, entropy_coef)
    return _WithGradients.apply(logits, values, total, d_logits, d_values), parts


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
        self.target_critics = copy.deepcopy(self.critics)
        self.target_critics.requires_grad_(False)
        params = list(self.actors.parameters()) + list(self.critics.parameters())
        self.optimiser = make_adam(params, lr=cfg.lr, eps=profile.adam_eps)
        # parameter lists built once (walking the modules costs tens of µs per update)
        self._params = params
        self._actor_params = list(self.actors.parameters())
        self._critic_params = list(self.critics.parameters())
        self._target_params = list(self.target_critics.parameters())
        # The gradients live in one preallocated buffer (`.grad` of each parameter is a view of
        # it): the hand-written update writes them in place (`maa2c_gradients`), and clipping
        # reads one tensor. They are never set to None; autograd accumulates into them.
        self._grad_flat = torch.zeros(sum(p.numel() for p in params))
        grads: list[torch.Tensor] = []
        offset = 0
        for p in params:
            p.grad = self._grad_flat[offset : offset + p.numel()].view_as(p)
            grads.append(p.grad)
            offset += p.numel()
        n_actor = len(self._actor_params)  # `params` is the actors' then the critics'
        self._actor_grads, self._critic_grads = grads[:n_actor], grads[n_actor:]

    def zero_grad_fast(self) -> None:
        """Zero the gradient buffer (for `loss.backward()`, which accumulates into it)."""
        self._grad_flat.zero_()

    def initial_hidden(self, batch: int) -> torch.Tensor:
        return torch.zeros(self.n_agents, batch, self.cfg.actor_hidden)

    @staticmethod
    def actor_inputs(obs: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """obs  # (B, N, D), emb  # (B, N, 2d) → (N, B, D + 2d) (a view when there is no embedding)."""
        if emb.shape[-1] == 0:
            return obs.transpose(0, 1)
        return torch.cat([obs, emb], dim=-1).transpose(0, 1)

    def critic_inputs(self, obs: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """Joint observation plus the agent's own embedding → (N, B, N·D + 2d)."""
        b = obs.shape[0]
        joint = obs.reshape(1, b, -1).expand(self.n_agents, b, -1)
        if emb.shape[-1] == 0:
            return joint
        return torch.cat([joint, emb.transpose(0, 1)], dim=-1)

    @torch.inference_mode()
    def act(
        self,
        obs: torch.Tensor,
        emb: torch.Tensor,
        hidden: torch.Tensor,
        greedy: bool = False,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sampled (or greedy) actions  # (B, N) and the new actor hidden state.

        Sampling is Gumbel-max, `argmax(logits + g)` with `g = −log(−log u)`: an exact sample of
        the softmax policy in two ops. `noise  # (N, B, K)` may be drawn ahead (the training loop
        draws a whole rollout's at once); otherwise it is drawn here from `generator`.
        """
        return self.sample_actions(obs, emb, hidden, greedy, generator, noise)

    def sample_actions(
        self, obs, emb, hidden, greedy=False, generator=None, noise=None, out: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """`act` without the `inference_mode` wrapper, for loops that already run under it.
        `out  # (B, N)` long: write the actions there (the rollout buffer) instead of a new tensor."""
        logits, h_new = self.actors.forward(self.actor_inputs(obs, emb), hidden)
        if not greedy:
            logits.add_(noise if noise is not None else gumbel_noise(logits.shape, generator))
        if out is None:
            return logits.argmax(-1).t(), h_new
        torch.argmax(logits, -1, out=out.t())
        return out, h_new

    @torch.no_grad()
    def target_values(self, obs: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        """Target-critic values  # (B, N)."""
        return self.target_critics(self.critic_inputs(obs, emb)).t()

    def step(self) -> None:
        """Optimiser step on the accumulated gradients (clipped if configured), then the soft
        update of the target critics."""
        if self.cfg.max_grad_norm:
            clip_grad_flat(self._grad_flat, self.cfg.max_grad_norm)
        adam_step(self.optimiser)
        lerp_params(self._target_params, self._critic_params, self.cfg.tau)


def gumbel_noise(shape: tuple[int, ...] | torch.Size, generator: torch.Generator | None = None) -> torch.Tensor:
    """Standard Gumbel samples `−log(−log u)`, u ~ U(0, 1) (u = 0 mapped to the smallest float)."""
    u = torch.rand(shape, generator=generator).clamp_(min=torch.finfo(torch.float32).tiny)
    return u.log_().neg_().log_().neg_()


@dataclass
class Rollout:
    """Preallocated buffers of one n-step rollout (T steps × E envs × N agents)."""

    obs: torch.Tensor  # (T+1, E, N, D) obs[t] is the input of step t; obs[T] the bootstrap obs
    next_obs: torch.Tensor  # (T, E, N, D) true next observation (final_obs where the episode ended)
    emb: torch.Tensor  # (T, E, N, 2d) embedding used at step t
    final_emb: torch.Tensor  # (T, E, N, 2d) embedding of the trajectory including step t (paper)
    actions: torch.Tensor  # (T, E, N) long
    rewards: torch.Tensor  # (T, E, N) raw rewards
    terminated: torch.Tensor  # (T, E) bool
    truncated: torch.Tensor  # (T, E) bool
    actor_hidden: torch.Tensor  # (T, N, E, H) actor state fed into step t
    encoder_hidden: torch.Tensor  # (T, encoders, E, He) encoder state before transition t
    # the actors' activations while acting (training loop only): the update's actor forward
    actor_cache: RecurrentCache | None = None

    def __post_init__(self) -> None:
        # numpy views of the buffers the env results are copied into (numpy copies of these
        # small arrays cost about a microsecond, a torch op a few)
        self.obs_np = self.obs.numpy()
        self.next_obs_np = self.next_obs.numpy()
        self.actions_np = self.actions.numpy()
        self.rewards_np = self.rewards.numpy()
        self.terminated_np = self.terminated.numpy()
        self.truncated_np = self.truncated.numpy()

    @classmethod
    def allocate(cls, t: int, e: int, n: int, d: int, emb_dim: int, h: int, n_enc: int, he: int, n_actions: int = 0) -> Rollout:
        """Zeroed buffers; with `n_actions`, also the `RecurrentCache` the training loop fills."""
        return cls(
            obs=torch.zeros(t + 1, e, n, d),
            next_obs=torch.zeros(t, e, n, d),
            emb=torch.zeros(t, e, n, emb_dim),
            final_emb=torch.zeros(t, e, n, emb_dim),
            actions=torch.zeros(t, e, n, dtype=torch.long),
            rewards=torch.zeros(t, e, n),
            terminated=torch.zeros(t, e, dtype=torch.bool),
            truncated=torch.zeros(t, e, dtype=torch.bool),
            # stored agents-major, so that the update's (agents, T·E, ·) batch is a view
            actor_hidden=torch.zeros(n, t, e, h).transpose(0, 1),
            encoder_hidden=torch.zeros(n_enc, t, e, he).transpose(0, 1),
            actor_cache=RecurrentCache(n, t, e, h, n_actions) if n_actions else None,
        )


def maa2c_update(agent: Maa2c, batch: Rollout, bootstrap_emb: torch.Tensor, prev_done: torch.Tensor) -> dict[str, Any]:
    """One MAA2C optimiser step on a rollout, then the soft update of the target critics."""
    return maa2c_update_lazy(agent, batch, bootstrap_emb, prev_done)()


def maa2c_update_lazy(agent: Maa2c, batch: Rollout, bootstrap_emb: torch.Tensor, prev_done: torch.Tensor) -> Any:
    """`maa2c_update`, returning a function that builds the metrics dict when called (the
    training loop asks only at its logging steps; the float conversions cost per update).

    With the rollout's acting-time actor cache (the training loop) the gradients are computed
    by hand, without autograd (`maa2c_gradients`); otherwise by `loss.backward()` through
    `maa2c_loss`. Both fill the agent's gradient buffers with the same values."""
    cache = batch.actor_cache
    if cache is not None and cache.valid:
        loss, parts = maa2c_gradients(agent, batch, bootstrap_emb, prev_done)
    else:
        loss, parts = maa2c_loss(agent, batch, bootstrap_emb, prev_done, fused=True)
        if not torch.isfinite(loss):
            raise NonFiniteLossError(f"non-finite MAA2C loss {loss.item()}")
        agent.zero_grad_fast()
        loss.backward()
    if cache is not None:
        cache.valid = False  # the parameters change now
    agent.step()
    loss = loss.detach()

    def metrics() -> dict[str, Any]:
        out: dict[str, Any] = {"loss": loss.item()}
        for key, per_agent in parts().items():
            for i, v in enumerate(per_agent.detach().tolist()):
                out[f"agent_{i}/{key}"] = v
        return out

    return metrics


def _loss_inputs(agent: Maa2c, batch: Rollout, bootstrap_emb: torch.Tensor, prev_done: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The MAA2C loss's inputs from a rollout: returns  # (N, B), the actors' inputs x  # (N, B, ·)
    and hidden states  # (N, B, H), the critics' inputs  # (N, B, ·), actions  # (N, B)."""
    cfg, profile = agent.cfg, agent.profile
    t_len, e, n = batch.rewards.shape
    rewards = standardise_rewards(batch.rewards) if cfg.standardise_rewards else batch.rewards
    bootstrap_value = agent.target_values(batch.obs[t_len], bootstrap_emb)  # (E, N)
    truncation_values = None
    if profile.bootstrap_truncation and profile.returns_mask_offset == 1 and bool(batch.truncated.any()):
        # V_target(final_obs_t, e) where step t was truncated; other entries are never used
        where = batch.truncated.nonzero(as_tuple=True)
        truncation_values = torch.zeros_like(rewards)
        truncation_values[where] = agent.target_values(batch.next_obs[where], batch.final_emb[where])
    returns = n_step_returns(
        rewards,
        batch.terminated,
        batch.truncated,
        bootstrap_value,
        cfg.gamma,
        truncation_values=truncation_values,
        mask_offset=profile.returns_mask_offset,
        prev_done=prev_done,
    )
    b = t_len * e
    obs = batch.obs[:t_len].reshape(b, n, -1)
    emb = batch.emb.reshape(b, n, -1)
    hidden = batch.actor_hidden.transpose(0, 1).reshape(n, b, -1)  # (N, B, H), a view of `allocate`'s buffer
    x = agent.actor_inputs(obs, emb)
    return returns.reshape(b, n).t(), x, hidden, agent.critic_inputs(obs, emb), batch.actions.reshape(b, n).t()


def maa2c_loss(
    agent: Maa2c, batch: Rollout, bootstrap_emb: torch.Tensor, prev_done: torch.Tensor, fused: bool = False
) -> tuple[torch.Tensor, Any]:
    """The MAA2C loss of a rollout (summed over agents) and its per-agent parts (a dict; with
    `fused`, the closed-form-gradient loss and a function returning that dict). The autograd
    form of the update (`maa2c_gradients` is the hand-written one)."""
    returns, x, hidden, critic_x, actions = _loss_inputs(agent, batch, bootstrap_emb, prev_done)
    cache = batch.actor_cache
    if fused and cache is not None and cache.valid and not x.requires_grad:
        # the rollout's acting forward, by the same parameters: only the backward is left to do
        logits = outputs_from_cache(agent.actors, x, hidden, cache)
    else:
        logits, _ = agent.actors.forward(x, hidden)
    values = agent.critics.forward(critic_x)
    cfg = agent.cfg
    return (a2c_loss_fused if fused else a2c_losses)(logits, actions, values, returns, cfg.value_coef, cfg.entropy_coef)


def a2c_loss_and_grads(
    logits: torch.Tensor,  # (N, B, K)
    actions: torch.Tensor,  # (N, B) long
    values: torch.Tensor,  # (N, B)
    returns: torch.Tensor,  # (N, B)
    value_coef: float,
    entropy_coef: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, Any]:
    """The total of `a2c_losses` and its gradient in closed form, without autograd: the total,
    ∂/∂logits, ∂/∂values and the function returning the per-agent parts.

    With `p = softmax(logits)`, `Â = stopgrad(R − V)` and per-agent means over B samples:
    `∂/∂logits = [Â (p − onehot(a)) + c_ent p (log p + H)] / B` and `∂/∂V = −2 c_v (R − V) / B`
    (tested equal to autograd through `a2c_losses`)."""
    logp_all = F.log_softmax(logits, dim=-1)  # (N, B, K)
    p = logp_all.exp()
    idx = actions.unsqueeze(-1)
    logp = logp_all.gather(-1, idx).squeeze(-1)  # (N, B)
    entropy = (p * logp_all).sum(-1).neg_()  # (N, B)
    adv = returns - values  # (N, B)
    b = logits.shape[1]
    total = (torch.sum(adv * logp).neg_() + value_coef * torch.sum(adv * adv) - entropy_coef * entropy.sum()) / b
    scale = 1.0 / b
    adv_k = adv.unsqueeze(-1)
    d_logits = torch.addcmul((logp_all + entropy.unsqueeze(-1)).mul_(p).mul_(entropy_coef), p, adv_k)
    d_logits.scatter_add_(-1, idx, adv_k.neg())
    d_values = adv * (-2.0 * value_coef)

    def parts() -> dict[str, torch.Tensor]:
        return {
            "actor_loss": (adv * logp).mean(-1).neg(),
            "value_loss": (adv * adv).mean(-1),
            "entropy": entropy.mean(-1),
        }

    return total, d_logits.mul_(scale), d_values.mul_(scale), parts


def maa2c_gradients(agent: Maa2c, batch: Rollout, bootstrap_emb: torch.Tensor, prev_done: torch.Tensor) -> tuple[torch.Tensor, Any]:
    """The MAA2C loss of a rollout with a valid actor cache, its gradients written into the
    agent's gradient buffers by hand: the critics' forward without autograd, the closed-form
    loss gradient (`a2c_loss_and_grads`), then the critics' and actors' hand-written backward
    (`Critics.backward_cached`, `CachedRecurrentMlp.backward_cached`). The same ops autograd runs
    for `maa2c_loss(..., fused=True).backward()` (tested equal). Raises `NonFiniteLossError`
    before touching the gradients when the loss is not finite. Returns the loss and its parts."""
    cache = batch.actor_cache
    assert cache is not None and cache.valid
    cfg = agent.cfg
    with torch.no_grad():
        returns, x, hidden, critic_x, actions = _loss_inputs(agent, batch, bootstrap_emb, prev_done)
        flat = cache.flat()
        values, acts = agent.critics.forward_cached(critic_x)
        total, d_logits, d_values, parts = a2c_loss_and_grads(flat["logits"], actions, values, returns, cfg.value_coef, cfg.entropy_coef)
        if not torch.isfinite(total):
            raise NonFiniteLossError(f"non-finite MAA2C loss {total.item()}")
        agent.actors.backward_cached(x, hidden, flat, d_logits, out=agent._actor_grads)
        agent.critics.backward_cached(critic_x, acts, d_values, out=agent._critic_grads)
    return total, parts


# ---------------------------------------------------------------------------------------------
# evaluation on separate env instances


@torch.inference_mode()
def evaluate(
    agent: Maa2c,
    mate: TaskEmbedding | None,
    env: Any,
    profile: ProfileConfig,
    *,
    greedy: bool,
    seed: int,
) -> list[dict]:
    """Exactly `env.num_envs` episodes, the first one of each env instance.

    The env is reset with `seed` and actions are sampled from a generator seeded with `seed`, so
    evaluation neither reads nor advances the training RNG streams.
    """
    gen = torch.Generator().manual_seed(seed)
    e = env.num_envs
    obs = torch.from_numpy(np.array(env.reset(seed=seed), dtype=np.float32))
    env.pop_episodes()
    hidden = agent.initial_hidden(e)
    embed = EmbeddingRollout(mate, e, agent.n_agents, agent.obs_dim, profile, evaluation=True)
    actions = torch.zeros(e, agent.n_agents, dtype=torch.long)
    finished: dict[int, dict] = {}
    for step in range(10 * env.episode_limit + 10):
        emb, _ = embed.before_act(obs, step)
        sampled, hidden = agent.act(obs, emb, hidden, greedy=greedy, generator=gen)
        actions.copy_(sampled)
        next_obs, rewards, term, trunc = env.step(actions.numpy())
        done_np = np.logical_or(term, trunc)
        any_done = bool(done_np.any())
        done = torch.from_numpy(done_np)
        embed.after_step(obs, actions, torch.from_numpy(np.array(rewards, dtype=np.float32)), done, any_done=any_done)
        obs = torch.from_numpy(np.array(next_obs, dtype=np.float32))
        if any_done:
            hidden = hidden.masked_fill(done[None, :, None], 0.0)
        for ep in env.pop_episodes():
            finished.setdefault(ep["env"], ep)
        if len(finished) == e:
            break
    return [finished[i] for i in sorted(finished)]


# ---------------------------------------------------------------------------------------------
# run folder


class RunLog:
    """CSV logs of a run folder plus TensorBoard. Files are appended; on resume they are cut back
    to the sizes recorded in the checkpoint so that a resumed run's logs equal an uninterrupted one."""

    FILES = ("episodes.csv", "eval.csv", "metrics.csv")

    def __init__(self, run_dir: Path, n_agents: int, tensorboard: bool, offsets: dict[str, int] | None = None):
        self.run_dir = run_dir
        headers = {
            "episodes.csv": ["step", "env", "variant", "length", "return"] + [f"return_agent_{i}" for i in range(n_agents)],
            "eval.csv": ["step", "mode", "episodes", "mean_return", "std_return", "mean_length", "returns"],
            "metrics.csv": ["step", "update", "key", "value"],
        }
        self.files = {}
        for name in self.FILES:
            path = run_dir / name
            if offsets is not None and path.exists():
                with open(path, "r+b") as f:
                    f.truncate(offsets.get(name, 0))
            fresh = not path.exists() or path.stat().st_size == 0
            self.files[name] = open(path, "a", newline="")
            if fresh:
                csv.writer(self.files[name]).writerow(headers[name])
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(str(run_dir / "tb"))
            except Exception:  # tensorboard not installed: CSV logs are still written
                self.writer = None

    def row(self, name: str, values: list[Any]) -> None:
        csv.writer(self.files[name]).writerow(values)

    def scalar(self, key: str, value: float, step: int) -> None:
        if self.writer is not None:
            self.writer.add_scalar(key, value, step)

    def offsets(self) -> dict[str, int]:
        for f in self.files.values():
            f.flush()
        return {name: os.path.getsize(self.run_dir / name) for name in self.FILES}

    def close(self) -> None:
        for f in self.files.values():
            f.close()
        if self.writer is not None:
            self.writer.close()


@dataclass
class TrainResult:
    """What `train()` returns: the run folder and summary figures."""

    run_dir: Path
    global_step: int
    updates: int
    episodes: int
    wall_time: float
    steps_per_second: float
    recent_return: float | None
    final_eval: dict[str, float] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# setup helpers


def _env_module(env_module: Any | None) -> Any:
    if env_module is not None:
        return env_module
    import mate.envs as me

    return me


def task_info(env_module: Any, task: str) -> Any:
    tasks = {t.id: t for t in env_module.list_tasks()}
    if task not in tasks:
        raise TrainingError(f"unknown task {task!r}; valid tasks: {', '.join(sorted(tasks))}")
    return tasks[task]


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_states() -> dict[str, Any]:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def set_rng_states(states: dict[str, Any]) -> None:
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])
    random.setstate(states["python"])


def build_models(cfg: TrainConfig, n_agents: int, obs_dim: int, n_actions: int) -> tuple[Maa2c, TaskEmbedding | None]:
    mate = None
    if cfg.uses_mate:
        mate = make_mate(cfg.algorithm, n_agents, obs_dim, n_actions, cfg.mate, cfg.profile_settings)
    emb_dim = mate.emb_dim if mate is not None else 0
    agent = Maa2c(n_agents, obs_dim, n_actions, emb_dim, cfg.maa2c, cfg.profile_settings)
    return agent, mate


def load_source(agent: Maa2c, mate: TaskEmbedding | None, cfg: TrainConfig, source: str) -> None:
    """Fine-tuning: load actors and critics (targets, optimiser per profile) and, for MATE, the
    encoders, decoder and mixer, which are then frozen when `cfg.mate.frozen`."""
    ckpt = load_checkpoint(source)
    src_cfg = ckpt["config"]
    spec = ckpt["env_spec"]
    mine = {"n_agents": agent.n_agents, "obs_dim": agent.obs_dim, "n_actions": agent.n_actions}
    if any(spec[k] != v for k, v in mine.items()):
        raise TrainingError(
            f"fine-tune source {source} was trained on {src_cfg['task']} with {spec}, which does not fit {cfg.task} with {mine}"
        )
    if src_cfg["algorithm"] != cfg.algorithm:
        raise TrainingError(
            f"fine-tune source {source} used algorithm {src_cfg['algorithm']!r}, this run uses {cfg.algorithm!r}; "
            "a fine-tune must keep the algorithm (MATE variant) of its source"
        )
    if cfg.uses_mate and src_cfg["mate"]["latent_dim"] != cfg.mate.latent_dim:
        raise TrainingError(f"fine-tune source latent_dim {src_cfg['mate']['latent_dim']} != {cfg.mate.latent_dim}")
    state = ckpt["agent"]
    agent.actors.load_state_dict(_prefixed(state, "actors."))
    agent.critics.load_state_dict(_prefixed(state, "critics."))
    if cfg.profile_settings.finetune_load_targets:
        agent.target_critics.load_state_dict(_prefixed(state, "target_critics."))
    if cfg.profile_settings.finetune_load_optimiser:
        agent.optimiser.load_state_dict(ckpt["optimiser"])
        for group in agent.optimiser.param_groups:  # keep the configured lr and eps
            group["lr"], group["eps"] = cfg.maa2c.lr, cfg.profile_settings.adam_eps
    if mate is not None:
        mate.load_state_dict(ckpt["mate"])
        if cfg.mate.frozen:
            mate.freeze()


def _prefixed(state: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}


# ---------------------------------------------------------------------------------------------
# the training loop


def train(
    cfg: TrainConfig,
    run_dir: str | Path,
    *,
    resume: bool = False,
    env_module: Any | None = None,
    progress: bool = False,
    _interrupt_at_step: int | None = None,
) -> TrainResult:
    """Train `cfg` into `run_dir` (or continue the run there with `resume=True`)."""
    cfg.validate()
    run_dir = Path(run_dir)
    ckpt_path = run_dir / CHECKPOINT_NAME
    ckpt = None
    if resume:
        if not ckpt_path.exists():
            raise TrainingError(f"cannot resume {run_dir}: no checkpoint {ckpt_path.name} there")
        ckpt = load_checkpoint(ckpt_path)
        total_steps = cfg.total_steps
        cfg = TrainConfig.from_dict(ckpt["config"])
        cfg.total_steps = max(total_steps, cfg.total_steps)
    elif run_dir.exists() and any(run_dir.iterdir()):
        raise TrainingError(f"run folder {run_dir} already exists and is not empty; pass --resume to continue it or choose another folder")

    torch.set_num_threads(cfg.torch_threads)
    envs = _env_module(env_module)
    task_info(envs, cfg.task)  # unknown task: a clear error listing the valid ones
    seed_everything(cfg.seed)
    env = envs.VecEnv(cfg.task, cfg.maa2c.num_envs, seed=cfg.seed)
    eval_env = envs.VecEnv(cfg.task, cfg.eval_episodes, seed=cfg.seed + 1_000_003) if cfg.eval_episodes > 0 else None
    n, d, k = env.n_agents, env.obs_dim, env.n_actions
    agent, mate = build_models(cfg, n, d, k)
    if cfg.init_from and ckpt is None:
        load_source(agent, mate, cfg, cfg.init_from)
    elif cfg.uses_mate and cfg.mate.frozen and mate is not None:
        mate.freeze()

    p = cfg.maa2c
    t_len, e = p.n_steps, p.num_envs
    n_enc = mate.n_encoders if mate is not None else 0
    enc_hidden = mate.cfg.encoder_hidden if mate is not None else 0
    batch = Rollout.allocate(t_len, e, n, d, agent.emb_dim, p.actor_hidden, n_enc, enc_hidden, n_actions=k)
    cache = batch.actor_cache
    embed = EmbeddingRollout(mate, e, n, d, cfg.profile_settings)

    # state carried between rollouts
    obs = torch.from_numpy(np.array(env.reset(seed=cfg.seed), dtype=np.float32))
    env.pop_episodes()
    actor_hidden = agent.initial_hidden(e)
    prev_done = torch.ones(e, dtype=torch.bool)  # reference mask offset: m_0 = 0 at the first update
    global_step, updates, episodes, eval_count = 0, 0, 0, 0
    next_log = next_eval = next_save = 0
    recent: list[float] = []

    if ckpt is not None:
        agent.load_state_dict(ckpt["agent"])
        agent.optimiser.load_state_dict(ckpt["optimiser"])
        if mate is not None:
            mate.load_state_dict(ckpt["mate"])
            if ckpt["mate_frozen"]:
                mate.freeze()
            elif ckpt["mate_optimiser"] is not None:
                assert mate.optimiser is not None
                mate.optimiser.load_state_dict(ckpt["mate_optimiser"])
        env.set_state(ckpt["env"]["train"])
        env.set_rng_state(ckpt["env"]["rng"])
        roll = ckpt["rollout"]
        obs, actor_hidden, prev_done = roll["obs"], roll["actor_hidden"], roll["prev_done"]
        embed.load_state_dict(roll["embedding"])
        c = ckpt["counters"]
        global_step, updates, episodes, eval_count = c["global_step"], c["updates"], c["episodes"], c["eval_count"]
        next_log, next_eval, next_save, recent = c["next_log"], c["next_eval"], c["next_save"], list(c["recent"])
        set_rng_states(ckpt["rng"])
    else:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(cfg.to_json() + "\n")
        next_log, next_eval, next_save = cfg.log_interval, cfg.eval_interval, cfg.save_interval

    enc_cache = embed.attach_cache(t_len)
    log = RunLog(run_dir, n, cfg.tensorboard, offsets=ckpt["log_offsets"] if ckpt else None)

    def checkpoint() -> None:
        payload = {
            "format": 1,
            "config": cfg.to_dict(),
            "env_spec": {"task": cfg.task, "n_agents": n, "obs_dim": d, "n_actions": k},
            "agent": agent.state_dict(),
            "optimiser": agent.optimiser.state_dict(),
            "mate": mate.state_dict() if mate is not None else None,
            "mate_optimiser": mate.optimiser.state_dict() if mate is not None and mate.optimiser is not None else None,
            "mate_frozen": bool(mate is not None and mate.frozen),
            "rng": rng_states(),
            "env": {"train": env.get_state(), "rng": env.rng_state()},
            "rollout": {"obs": obs, "actor_hidden": actor_hidden, "prev_done": prev_done, "embedding": embed.state_dict()},
            "counters": {
                "global_step": global_step,
                "updates": updates,
                "episodes": episodes,
                "eval_count": eval_count,
                "next_log": next_log,
                "next_eval": next_eval,
                "next_save": next_save,
                "recent": list(recent),
            },
            "log_offsets": log.offsets(),
        }
        save_checkpoint(ckpt_path, payload)

    def run_evaluation() -> dict[str, float]:
        nonlocal eval_count
        out: dict[str, float] = {}
        if eval_env is None:
            return out
        for mode, greedy in (("stochastic", False), ("greedy", True)):
            eps = evaluate(agent, mate, eval_env, cfg.profile_settings, greedy=greedy, seed=cfg.seed * 7919 + eval_count)
            rets = np.array([ep["return"] for ep in eps], dtype=np.float64)
            lens = np.array([ep["length"] for ep in eps], dtype=np.float64)
            mean = float(rets.mean()) if len(rets) else float("nan")
            log.row(
                "eval.csv",
                [
                    global_step,
                    mode,
                    len(eps),
                    mean,
                    float(rets.std()) if len(rets) else float("nan"),
                    float(lens.mean()) if len(lens) else float("nan"),
                    ";".join(f"{r:.6g}" for r in rets),
                ],
            )
            log.scalar(f"eval/{mode}_return", mean, global_step)
            out[mode] = mean
        eval_count += 1
        return out

    bar = None
    if progress:
        try:
            from tqdm import tqdm

            bar = tqdm(total=cfg.total_steps, initial=global_step, unit="step", dynamic_ncols=True)
        except ImportError:
            bar = None

    start_time, start_step = time.perf_counter(), global_step
    final_eval: dict[str, float] = {}
    steps_per_update = t_len * e
    all_valid = torch.ones(t_len, e, dtype=torch.bool)
    no_done = torch.zeros(e, dtype=torch.bool)
    if cfg.flush_denormal:
        # Adam moments of rarely-active inputs decay into the denormal range, where every
        # arithmetic op on them becomes tens of times slower (seen here: the fused Adam step
        # 17x slower). Flushing values below 1.2e-38 to zero changes no update visibly.
        torch.set_flush_denormal(True)  # undone in `finally`
    try:
        while global_step + steps_per_update <= cfg.total_steps:
            # ---- collect an n-step rollout -------------------------------------------------
            # Per-step work is a handful of torch ops on (agents, envs, ·) tensors and numpy
            # copies of the env's buffers into the preallocated rollout (see Rollout).
            with torch.inference_mode():
                batch.obs[0].copy_(obs)
                noise = gumbel_noise((t_len, n, e, k))  # the rollout's action-sampling noise
                for t in range(t_len):
                    obs_t = batch.obs[t]
                    emb, enc_h = embed.before_act(obs_t, t)
                    if enc_h is not None:
                        batch.encoder_hidden[t].copy_(enc_h)
                    if agent.emb_dim:
                        batch.emb[t].copy_(emb)
                    batch.actor_hidden[t].copy_(actor_hidden)
                    if cache is not None:
                        logits, actor_hidden = agent.actors.forward_cached(agent.actor_inputs(obs_t, emb), actor_hidden, cache.step(t))
                        torch.argmax(torch.add(logits, noise[t]), -1, out=batch.actions[t].t())
                    else:
                        _, actor_hidden = agent.sample_actions(obs_t, emb, actor_hidden, noise=noise[t], out=batch.actions[t])
                    next_obs, rewards, term, trunc = env.step(batch.actions_np[t])
                    np.copyto(batch.rewards_np[t], rewards)
                    np.copyto(batch.terminated_np[t], term)
                    np.copyto(batch.truncated_np[t], trunc)
                    np.copyto(batch.obs_np[t + 1], next_obs)
                    np.copyto(batch.next_obs_np[t], next_obs)
                    any_done = bool(term.any() or trunc.any())
                    done = no_done
                    if any_done:
                        done_np = np.logical_or(term, trunc)
                        batch.next_obs_np[t][done_np] = np.asarray(env.final_obs)[done_np]
                        done = torch.from_numpy(done_np)
                        actor_hidden = actor_hidden.masked_fill(done[None, :, None], 0.0)
                    final_emb = embed.after_step(obs_t, batch.actions[t], batch.rewards[t], done, any_done=any_done, step=t)
                    if final_emb is not None and any_done:
                        batch.final_emb[t].copy_(final_emb)
                    global_step += e
                    for ep in env.pop_episodes():
                        episodes += 1
                        recent = (recent + [ep["return"]])[-100:]
                        log.row("episodes.csv", [global_step, ep["env"], ep["variant"], ep["length"], ep["return"], *ep["agent_returns"]])
                obs = batch.obs[t_len].clone()
                actor_hidden = actor_hidden.clone()  # not a view of the cache, which the next rollout overwrites
                if cache is not None:
                    cache.valid = True
                embed.release_cache()

            # ---- MAA2C update, then the MATE update on the same batch ----------------------
            rl_metrics = maa2c_update_lazy(agent, batch, embed.bootstrap_embedding(), prev_done)
            mate_metrics: dict[str, torch.Tensor] = {}
            if mate is not None and not mate.frozen:
                if cfg.profile_settings.mate_terminal_transitions == "include":
                    valid = all_valid
                else:
                    valid = (batch.terminated | batch.truncated).logical_not()
                mate_metrics = mate.update_lazy(
                    batch.obs[:t_len], batch.actions, batch.rewards, batch.next_obs, batch.encoder_hidden, valid, cache=enc_cache
                )
            prev_done = batch.terminated[-1] | batch.truncated[-1]
            updates += 1

            # ---- logging, evaluation, checkpoints -----------------------------------------
            if global_step >= next_log:
                next_log += max(cfg.log_interval, 1)
                metrics = rl_metrics()
                metrics.update({key: value.item() for key, value in mate_metrics.items()})
                for key, value in metrics.items():
                    log.row("metrics.csv", [global_step, updates, key, repr(value)])
                    log.scalar(f"train/{key}", value, global_step)
                if recent:
                    log.scalar("train/episode_return", float(np.mean(recent[-10:])), global_step)
                sps = (global_step - start_step) / max(time.perf_counter() - start_time, 1e-9)
                log.scalar("perf/steps_per_second", sps, global_step)
            if cfg.eval_interval and global_step >= next_eval:
                next_eval += cfg.eval_interval
                run_evaluation()
            if cfg.save_interval and global_step >= next_save:
                next_save += cfg.save_interval
                checkpoint()
            if bar is not None:
                bar.update(steps_per_update)
                if recent:
                    bar.set_postfix(ret=f"{np.mean(recent[-10:]):.3g}", refresh=False)
            if _interrupt_at_step is not None and global_step >= _interrupt_at_step:
                raise KeyboardInterrupt("test interruption")

        final_eval = run_evaluation()
        checkpoint()
    except FloatingPointError as err:
        raise NonFiniteLossError(
            f"training stopped at step {global_step}: {err}. The last good checkpoint "
            f"({ckpt_path if ckpt_path.exists() else 'none yet'}) was kept."
        ) from err
    except NonFiniteLossError as err:
        raise NonFiniteLossError(
            f"training stopped at step {global_step}: {err}. The last good checkpoint "
            f"({ckpt_path if ckpt_path.exists() else 'none yet'}) was kept."
        ) from err
    finally:
        if cfg.flush_denormal:
            torch.set_flush_denormal(False)
        if bar is not None:
            bar.close()
        log.close()

    wall = time.perf_counter() - start_time
    result = TrainResult(
        run_dir=run_dir,
        global_step=global_step,
        updates=updates,
        episodes=episodes,
        wall_time=wall,
        steps_per_second=(global_step - start_step) / max(wall, 1e-9),
        recent_return=float(np.mean(recent[-20:])) if recent else None,
        final_eval=final_eval,
    )
    summary = {k: (str(v) if isinstance(v, Path) else v) for k, v in result.__dict__.items()}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return result
