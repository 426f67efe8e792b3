"""Multi-agent task embeddings (MATE): Ind-MATE, Cen-MATE and Mix-MATE, and the MATE loss.

Each variant is a variational encoder-decoder trained to reconstruct the joint next observation and
every agent's reward (paper eq. 2/3). Policies and critics receive the distribution parameters
`[μ, log σ²]` (2d numbers) computed without gradients, so no RL gradient reaches the encoders.

- `IndMate`: one encoder per agent on its own transitions; the shared decoder decodes every
  agent's sample separately; each agent's sample is one term of the average.
- `CenMate`: one encoder on the joint transition; its embedding is given to every agent.
- `MixMate`: per-agent encoders; the decoder is trained on the mixture `q = Σ_i w_i(o) q_i` with
  weights from a mixing network on the joint observation.

The loss is `mate_loss`; `TaskEmbedding.loss` gathers its inputs from a rollout. The settings
that select between the paper's objective and the released code's are documented in
docs/training.md ("The MATE objective").

The Mix-MATE objective (`mixer_training = "expected_loss"`, `mixture_kl = "weighted"`). With the
mixture posterior the ELBO's reconstruction term is an expectation over the component,
`E_{z~q}[ℓ(z)] = Σ_k w_k E_{q_k}[ℓ(z^k)]`, estimated with one reparameterised sample per
component (exact in the component, so differentiable in w). Its KL, `KL(Σ_k w_k q_k ‖ p)`, has no
closed form; by convexity of the KL in its first argument it is bounded by `Σ_k w_k KL(q_k ‖ p)`,
so `Σ_k w_k [ℓ(z^k) + β KL(q_k ‖ p)]` is an upper bound of the negative ELBO (a lower bound of
the ELBO, as the paper's objective requires), and that is what is minimised. The released code
samples one component and gives the mixer no gradient (`none` / `per_agent`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from mate.algo.maa2c import make_adam
from mate.algo.networks import MixingNetwork, TaskDecoder, VaeEncoders
from mate.config.profile import ProfileConfig
from mate.config.train import MateConfig
from mate.errors import NonFiniteLossError, TrainingError

if TYPE_CHECKING:
    from mate.algo.buffer import Rollout

# ---------------------------------------------------------------------------------------------
# the maths


def gaussian_kl(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(μ, σ²) ‖ N(0, I)) per latent dimension  # like mu: `−½ (1 + log σ² − μ² − σ²)`."""
    return -0.5 * (1.0 + logvar - mu.pow(2) - logvar.exp())


def squared_errors(pred: torch.Tensor, target: torch.Tensor, reduction: str) -> torch.Tensor:
    """Per-sample reconstruction error over the last axis: the squared norm (`sum`, eq. 3) or the
    mean of the squared elements (`mean`, as released)."""
    sq = (pred - target).pow(2)
    return sq.sum(-1) if reduction == "sum" else sq.mean(-1)


def mate_loss(
    pred: torch.Tensor,  # (S, M, N·D + N) decoded [next joint obs, rewards], S samples per transition
    target: torch.Tensor,  # (M, N·D + N)
    kl: torch.Tensor,  # (encoders, M) KL of each encoder's posterior, summed over latent dims
    weights: torch.Tensor | None,  # (S, M) mixture weights Σ_s = 1 (Mix-MATE), or None: plain mean over S
    *,
    obs_dim: int,  # N·D, the width of the next-observation block
    obs_coef: float,
    rew_coef: float,
    beta: float,
    recon_reduction: str = "sum",
    kl_weights: torch.Tensor | None = None,  # (encoders, M) weights of the KL terms, or None: plain mean
    kl_sum: bool = False,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The MATE loss `c_o ‖ô − o'‖² + c_r ‖r̂ − r‖² + β KL`, averaged over transitions (paper eq. 3).

    With `weights` the per-sample terms are combined as `Σ_s w_s(·)` (the expectation under the
    mixture posterior), else averaged over the S samples; likewise the KL terms with `kl_weights`.
    `kl_sum` reproduces the released code's KL summed over samples and encoders."""
    obs_err = squared_errors(pred[..., :obs_dim], target[..., :obs_dim], recon_reduction)  # (S, M)
    rew_err = squared_errors(pred[..., obs_dim:], target[..., obs_dim:], recon_reduction)

    def combine(x: torch.Tensor, w: torch.Tensor | None) -> torch.Tensor:
        return (w * x).sum(0).mean() if w is not None else x.mean()

    obs_loss, rew_loss = combine(obs_err, weights), combine(rew_err, weights)
    kl_loss = kl.sum() if kl_sum else combine(kl, kl_weights)
    total = obs_coef * obs_loss + rew_coef * rew_loss + beta * kl_loss
    return total, {"mate/obs_loss": obs_loss, "mate/rew_loss": rew_loss, "mate/kl_loss": kl_loss, "mate/loss": total}


# ---------------------------------------------------------------------------------------------
# the variants


class TaskEmbedding(nn.Module):
    """Common parts of the three MATE variants: encoders, decoder, optimiser, loss, freezing."""

    variant = "base"

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, cfg: MateConfig, profile: ProfileConfig):
        super().__init__()
        self.n_agents, self.obs_dim, self.n_actions = n_agents, obs_dim, n_actions
        self.cfg, self.profile = cfg, profile
        self.latent_dim = cfg.latent_dim
        self.emb_dim = 2 * cfg.latent_dim
        self.encoders = VaeEncoders(self.n_encoders, self.encoder_input_dim, cfg.latent_dim, cfg.encoder_hidden)
        self.decoder = TaskDecoder(cfg.latent_dim, n_agents * obs_dim, n_agents * n_actions, n_agents, cfg.decoder_hidden)
        self.frozen = False
        self.optimiser: torch.optim.Optimizer | None = None

    def make_optimiser(self) -> None:
        """Adam over all MATE parameters (encoders, decoder and, for Mix, the mixer)."""
        self.optimiser = make_adam(list(self.parameters()), lr=self.cfg.lr, eps=self.profile.adam_eps)

    def onehot(self, actions: torch.Tensor) -> torch.Tensor:
        """actions  # (...) int → one-hot  # (..., K) float32."""
        return nn.functional.one_hot(actions.long(), self.n_actions).to(torch.float32)

    # -- sizes ------------------------------------------------------------------------------
    @property
    def n_encoders(self) -> int:
        return self.n_agents

    @property
    def encoder_input_dim(self) -> int:
        return self.obs_dim + self.n_actions + 1

    def initial_hidden(self, batch: int) -> torch.Tensor:
        return torch.zeros(self.n_encoders, batch, self.cfg.encoder_hidden)

    # -- encoding ---------------------------------------------------------------------------
    def encoder_inputs(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor) -> torch.Tensor:
        """obs  # (..., N, D), actions  # (..., N) int, rewards  # (..., N) → (N, ..., D + K + 1)."""
        return torch.cat([obs, self.onehot(actions), rewards.unsqueeze(-1)], dim=-1).movedim(-2, 0)

    def packed_embedding(self, packed: torch.Tensor) -> torch.Tensor:
        """`[μ, log σ²]  # (encoders, B, 2d)` → the agents' embeddings  # (B, N, 2d)."""
        return packed.transpose(0, 1)

    @torch.no_grad()
    def embed(self, obs, actions, rewards, hidden) -> tuple[torch.Tensor, torch.Tensor]:
        """Acting-time encoding of one transition  # (B, ...) from `hidden  # (encoders, B, H)`
        → (agent embeddings  # (B, N, 2d), new hidden)."""
        packed, h = self.encoders.forward_packed(self.encoder_inputs(obs, actions, rewards), hidden)
        return self.packed_embedding(packed), h

    # -- loss -------------------------------------------------------------------------------
    def encode_segment(self, batch: Rollout) -> torch.Tensor:
        """`[μ, log σ²]  # (encoders, T, E, 2d)` of every transition of the rollout, with
        gradients. `encoder_bptt`: unrolled from the stored state before the segment's first
        transition, through time (reset where an episode starts). Otherwise
        each transition is encoded from the state stored for it while acting (a constant)."""
        x = self.encoder_inputs(batch.obs[:-1], batch.actions, batch.rewards)  # (encoders, T, E, in)
        if self.profile.encoder_bptt:
            packed, _ = self.encoders.unroll(x, batch.encoder_hidden[:, 0], batch.episode_starts())
            return packed
        packed, _ = self.encoders.forward_packed(x.flatten(1, 2), batch.encoder_hidden.flatten(1, 2))
        return packed.unflatten(1, x.shape[1:3])

    def loss(self, batch: Rollout, valid: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """`mate_loss` on the rollout's transitions where `valid  # (T, E)` (decoder target: the
        joint next observation, `final_obs` where the episode ended, and every agent's raw reward).
        At least one transition must be valid."""
        packed = self.encode_segment(batch).flatten(1, 2)  # (encoders, T·E, 2d)
        keep = valid.reshape(-1)
        obs, actions = batch.obs[:-1].flatten(0, 1), batch.actions.flatten(0, 1)  # (T·E, N, ·)
        next_obs, rewards = batch.next_obs.flatten(0, 1), batch.rewards.flatten(0, 1)
        if not bool(keep.all()):
            idx = keep.nonzero().squeeze(-1)
            packed, obs, actions, next_obs, rewards = packed[:, idx], obs[idx], actions[idx], next_obs[idx], rewards[idx]
        m = obs.shape[0]
        mu, logvar = packed.chunk(2, dim=-1)  # (encoders, M, d)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        kl_dims = gaussian_kl(mu, logvar)  # (encoders, M, d)
        pred, weights, kl_weights = self.decode(z, obs, actions)
        target = torch.cat([next_obs.reshape(m, -1), rewards], dim=-1)
        profile = self.profile
        total, metrics = mate_loss(
            pred,
            target,
            kl_dims.sum(-1),
            weights,
            obs_dim=self.n_agents * self.obs_dim,
            obs_coef=self.cfg.obs_loss_coef,
            rew_coef=self.cfg.rew_loss_coef,
            beta=self.cfg.kl_coef,
            recon_reduction=profile.recon_reduction,
            kl_weights=kl_weights,
            kl_sum=profile.kl_reduction == "sum",
        )
        # inputs of the embedding diagnostics (`mate.algo.diagnostics.kl_diagnostics`)
        metrics["mate/kl_per_dim"] = kl_dims.detach().mean((0, 1))  # (d,)
        metrics["mate/mu_variance"] = mu.detach().var(1) if m > 1 else torch.zeros_like(mu[:, 0])  # (encoders, d)
        return total, metrics

    def decode(self, z: torch.Tensor, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None, Any]:
        """Decode the samples z  # (encoders, M, d) → predictions  # (S, M, ·), the weights of the S
        samples in the loss (None: a plain mean) and the weights of the encoders' KL terms."""
        m = obs.shape[0]
        return self.decoder(z, obs.reshape(m, -1), self.onehot(actions).reshape(m, -1)), None, None

    def update(self, batch: Rollout, valid: torch.Tensor) -> dict[str, torch.Tensor]:
        """One MATE optimiser step on a rollout; returns the loss parts and the diagnostics'
        inputs (tensors). Nothing happens when frozen or when no transition is valid."""
        if self.frozen or not bool(valid.any()):
            return {}
        if self.optimiser is None:
            self.make_optimiser()
        assert self.optimiser is not None
        total, metrics = self.loss(batch, valid)
        if not torch.isfinite(total):
            raise NonFiniteLossError(f"non-finite MATE loss {total.item()}")
        self.optimiser.zero_grad()
        total.backward()
        nn.utils.clip_grad_norm_(self.optimiser.param_groups[0]["params"], self.cfg.max_grad_norm, foreach=True)
        self.optimiser.step()
        return {k: v.detach() for k, v in metrics.items()}

    def freeze(self) -> None:
        """Encoders, decoder and mixer stop learning; the encoders still produce embeddings."""
        self.frozen = True
        self.requires_grad_(False)


class IndMate(TaskEmbedding):
    """Independent MATE: one encoder per agent on its own trajectory; shared joint decoder."""

    variant = "ind-mate"


class CenMate(TaskEmbedding):
    """Centralised MATE: one encoder on the joint trajectory; the embedding is shared by all."""

    variant = "cen-mate"

    @property
    def n_encoders(self) -> int:
        return 1

    @property
    def encoder_input_dim(self) -> int:
        return self.n_agents * (self.obs_dim + self.n_actions + 1)

    def encoder_inputs(self, obs, actions, rewards):
        x = torch.cat([obs.flatten(-2), self.onehot(actions).flatten(-2), rewards], dim=-1)
        return x.unsqueeze(0)

    def packed_embedding(self, packed):
        return packed[0].unsqueeze(1).expand(-1, self.n_agents, -1)


class MixMate(TaskEmbedding):
    """Mixed MATE: per-agent encoders; the decoder is trained on the mixture Σ_i w_i(o) q_i."""

    variant = "mix-mate"

    def __init__(self, n_agents, obs_dim, n_actions, cfg: MateConfig, profile: ProfileConfig):
        super().__init__(n_agents, obs_dim, n_actions, cfg, profile)
        hidden = cfg.mixer_hidden if profile.mixer_architecture == "mlp" else 0
        self.mixer = MixingNetwork(n_agents * obs_dim, n_agents, hidden)

    def mixing_weights(self, obs: torch.Tensor) -> torch.Tensor:
        """obs  # (B, N, D) → w  # (B, N), one weight per agent's embedding."""
        return self.mixer(obs.reshape(obs.shape[0], -1))

    def decode(self, z, obs, actions):
        m = obs.shape[0]
        joint_obs, joint_act = obs.reshape(m, -1), self.onehot(actions).reshape(m, -1)
        profile = self.profile
        if profile.mixer_training == "expected_loss":
            w = self.mixing_weights(obs).t()  # (N, M): every component decoded, weighted by w
            kl_w = w if profile.mixture_kl == "weighted" else None
            return self.decoder(z, joint_obs, joint_act), w, kl_w
        # released: one component k ~ Cat(w(o)) per transition (no gradient to the mixer)
        with torch.no_grad():
            w = self.mixing_weights(obs)
        k = torch.multinomial(w, 1).squeeze(-1)  # (M,)
        z_k = z.transpose(0, 1)[torch.arange(m), k].unsqueeze(0)  # (1, M, d)
        kl_w = w.t() if profile.mixture_kl == "weighted" else None
        return self.decoder(z_k, joint_obs, joint_act), None, kl_w


def mate_valid(batch: Rollout, profile: ProfileConfig) -> torch.Tensor:
    """(T, E) bool: the transitions the MATE loss uses (episode ends dropped as released, or kept
    with `final_obs` as the decoder target)."""
    if profile.mate_terminal_transitions == "include":
        return torch.ones_like(batch.terminated)
    return batch.done.logical_not()


MATE_VARIANTS: dict[str, type[TaskEmbedding]] = {"ind-mate": IndMate, "cen-mate": CenMate, "mix-mate": MixMate}


def make_mate(algorithm: str, n_agents: int, obs_dim: int, n_actions: int, cfg: MateConfig, profile: ProfileConfig) -> TaskEmbedding:
    if algorithm not in MATE_VARIANTS:
        raise TrainingError(f"unknown MATE variant {algorithm!r}; valid: {', '.join(MATE_VARIANTS)}")
    mate = MATE_VARIANTS[algorithm](n_agents, obs_dim, n_actions, cfg, profile)
    mate.make_optimiser()
    return mate
