"""MATE as a TorchRL plug-in: the task encoder as an env transform that adds the embedding to
any policy's input, and the MATE loss as a ``LossModule`` — the very modules and loss of
:mod:`mate.algo.mate` (`IndMate`, `CenMate`, `MixMate`, `TaskEmbedding.loss` → `mate_loss`), not a
second copy.

Use it with any TorchRL env whose multi-agent group follows :mod:`mate.interop.torchrl_env`'s
layout (observations, actions and rewards under ``"agents"``, the team's done flags at the root,
no autoreset):

    mate = make_task_embedding("cen-mate", env)                 # a mate.algo.mate.TaskEmbedding
    env = TransformedEnv(env, MateTransform(mate))               # adds ("agents", "task_embedding")
    policy reads ("agents", "observation") and ("agents", "task_embedding")
    loss = MateLoss(mate); loss(batch)["loss_mate"].backward()   # batch: a collector's (E, T) batch

TensorDict keys the transform adds (batch shape (E,)):

- ``("agents", "task_embedding")``: float32 (E, N, 2d), `[μ, log σ²]` of each agent's posterior
  (for Cen-MATE the team's, repeated per agent), computed without gradients (the stop-gradient
  of the paper: no RL loss reaches the encoders). Zero (the prior) at an episode's first step;
  after step t it encodes the transitions up to t (the paper's alignment: the embedding acted on
  at `o_{t+1}` has seen `(o_t, a_t, r_t)`).
- ``"mate_hidden"``: float32 (E, encoders, H), the encoders' GRU state before the transition taken
  from this observation (what the loss unrolls from: encoder BPTT through the batch, reset where
  an episode starts).
- ``"mate_episode_start"``: bool (E, 1), this observation is an episode's first.

`MateLoss` reads a batch of shape (E, T) (a collector's batch, time last): the keys above plus
``("agents", "observation")``, ``("agents", "action")``, ``("next", "agents", "observation")``,
``("next", "agents", "reward")``, ``("next", "terminated")``, ``("next", "truncated")``, and returns
``loss_mate`` with its parts (``mate/obs_loss``, ``mate/rew_loss``, ``mate/kl_loss``) as in our
trainer's metrics. The profile (default `paper`) selects the same objective switches as
`mate train` does (docs/training.md, "The MATE objective"); the transform implements the paper's
carried-state alignment (profiles with ``encoder_state="carried"``).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, Transform
from torchrl.objectives import LossModule

from mate.algo.buffer import Rollout
from mate.algo.mate import TaskEmbedding, make_mate, mate_valid
from mate.config.profile import ProfileConfig, make_profile
from mate.config.train import MateConfig
from mate.errors import ConfigError

__all__ = ["MateLoss", "MateTransform", "make_task_embedding"]

EMBEDDING_KEY = ("agents", "task_embedding")
HIDDEN_KEY = "mate_hidden"
START_KEY = "mate_episode_start"


def make_task_embedding(variant: str, env: EnvBase, profile: str | ProfileConfig = "paper", **mate_settings: Any) -> TaskEmbedding:
    """A MATE variant (`ind-mate`, `cen-mate`, `mix-mate`) sized for `env`'s ``agents`` group, with
    `mate_settings` overriding :class:`mate.config.train.MateConfig` fields (latent_dim, kl_coef, ...)."""
    obs = env.full_observation_spec["agents", "observation"]
    act = env.full_action_spec["agents", "action"]
    n, d = obs.shape[-2], obs.shape[-1]
    k = int(getattr(act, "n", 0) or act.space.n)
    prof = make_profile(profile) if isinstance(profile, str) else profile
    if prof.encoder_state != "carried":
        raise ConfigError("MateTransform implements the carried encoder state of the paper; use a profile with encoder_state='carried'")
    cfg = MateConfig(**mate_settings)
    return make_mate(variant, n, d, k, cfg, prof)


class MateTransform(Transform):
    """Runs `mate`'s encoders alongside the env and writes the keys of the module doc."""

    def __init__(self, mate: TaskEmbedding):
        super().__init__(in_keys=[], out_keys=[EMBEDDING_KEY, HIDDEN_KEY, START_KEY])
        self.mate = mate

    # -- specs ------------------------------------------------------------------------------
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        e = observation_spec.shape
        m = self.mate
        observation_spec["agents", "task_embedding"] = Unbounded(shape=(*e, m.n_agents, m.emb_dim), dtype=torch.float32)
        observation_spec[HIDDEN_KEY] = Unbounded(shape=(*e, m.n_encoders, m.cfg.encoder_hidden), dtype=torch.float32)
        observation_spec[START_KEY] = Categorical(2, shape=(*e, 1), dtype=torch.bool)
        return observation_spec

    # -- reset / step -----------------------------------------------------------------------
    def _blank(self, batch: torch.Size) -> dict[Any, torch.Tensor]:
        m = self.mate
        return {
            EMBEDDING_KEY: torch.zeros(*batch, m.n_agents, m.emb_dim),
            HIDDEN_KEY: torch.zeros(*batch, m.n_encoders, m.cfg.encoder_hidden),
            START_KEY: torch.ones(*batch, 1, dtype=torch.bool),
        }

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        for key, blank in self._blank(batch).items():
            old = tensordict.get(key, None) if tensordict is not None else None
            if mask is None or old is None:
                tensordict_reset.set(key, blank)
            else:  # a partial reset: only the masked instances start afresh
                where = mask.view(*batch, *([1] * (blank.dim() - len(batch))))
                tensordict_reset.set(key, torch.where(where, blank, old))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(("agents", "observation"))
        action = tensordict.get(("agents", "action"))
        if action.dim() == obs.dim():  # one-hot actions
            action = action.argmax(-1)
        reward = next_tensordict.get(("agents", "reward")).squeeze(-1)
        hidden = tensordict.get(HIDDEN_KEY).transpose(0, 1)  # (encoders, E, H)
        emb, h_new = self.mate.embed(obs, action, reward, hidden)
        next_tensordict.set(EMBEDDING_KEY, emb)
        next_tensordict.set(HIDDEN_KEY, h_new.transpose(0, 1).contiguous())
        next_tensordict.set(START_KEY, torch.zeros(*tensordict.batch_size, 1, dtype=torch.bool))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict


class MateLoss(LossModule):
    """The MATE loss of `mate` on a collector's batch (E, T): `TaskEmbedding.loss` on the batch
    as a rollout buffer (encoder BPTT from the stored states, decoder targets `next` observations,
    every agent's reward). `valid` transitions as `mate train` picks them (the profile's
    `mate_terminal_transitions`)."""

    def __init__(self, mate: TaskEmbedding):
        super().__init__()
        self.mate = mate

    def rollout(self, batch: TensorDictBase) -> Rollout:
        """The batch (E, T) as a :class:`mate.algo.buffer.Rollout` (T, E, ...)."""
        if batch.batch_dims != 2:
            raise ConfigError(f"MateLoss needs a batch of shape (envs, time), got batch size {tuple(batch.batch_size)}")
        t_first = batch.transpose(0, 1)  # (T, E, ...)
        obs = t_first.get(("agents", "observation"))
        nxt = t_first.get(("next", "agents", "observation"))
        t_len, e, n = obs.shape[:3]
        action = t_first.get(("agents", "action"))
        if action.dim() == obs.dim():
            action = action.argmax(-1)
        zeros_emb = torch.zeros(t_len, e, n, self.mate.emb_dim)
        return Rollout(
            obs=torch.cat([obs, nxt[-1:]], dim=0),
            next_obs=nxt,
            emb=zeros_emb,
            final_emb=zeros_emb,
            actions=action.long(),
            rewards=t_first.get(("next", "agents", "reward")).squeeze(-1),
            terminated=t_first.get(("next", "terminated")).view(t_len, e),
            truncated=t_first.get(("next", "truncated")).view(t_len, e),
            actor_hidden=torch.zeros(n, t_len, e, 0),
            encoder_hidden=t_first.get(HIDDEN_KEY).permute(2, 0, 1, 3),  # (encoders, T, E, H)
            prev_done=t_first.get(START_KEY)[0].view(e),
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        from tensordict import TensorDict

        batch = self.rollout(tensordict)
        valid = mate_valid(batch, self.mate.profile)
        if not bool(valid.any()):
            raise ConfigError("MateLoss: the batch holds no valid transition (every step ended an episode)")
        total, metrics = self.mate.loss(batch, valid)
        out = {"loss_mate": total}
        out.update({k: v.detach() for k, v in metrics.items() if v.dim() == 0 and k != "mate/loss"})
        return TensorDict(out, batch_size=[])
