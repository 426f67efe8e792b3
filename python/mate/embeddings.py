"""Multi-agent task embeddings (MATE): Ind-MATE, Cen-MATE and Mix-MATE.

Each variant is a variational encoder-decoder trained to reconstruct the joint next observation and
every agent's reward (paper eq. 2). Policies and critics receive the distribution parameters
`[μ, log σ²]` (2d numbers) with gradients stopped, so no RL gradient reaches the encoders.

- `IndMate`: one encoder per agent on its own transitions; the shared decoder decodes every
  agent's sample separately.
- `CenMate`: one encoder on the joint transition; its embedding is given to every agent.
- `MixMate`: per-agent encoders; the decoder is fed the mixture `Σ_i w_i(o) q_i` with weights from
  a mixing network on the joint observation.

`EmbeddingRollout` produces the embedding used at every acting step and implements the two ways of
aligning embeddings with the trajectory (`paper`: trajectory up to t−1 with a carried GRU state;
`reference`: the released code's alignment and non-carried state, spec §2.3, §2.5).

Mix-MATE mixer training (`mixer_training = "expected_loss"`): the reconstruction loss is replaced by
its exact expectation over the mixture component, `E_{k~w(o)}[ℓ(z^k)] = Σ_k w_k(o) ℓ(z^k)`, with
`z^k` the reparameterised sample of agent k. Ancestral sampling (draw k, decode z^k) is an unbiased
one-sample estimate of the same quantity, so encoders and decoder receive the same expected gradient
as in the released code, but the sum is differentiable in `w`: the mixer receives the exact gradient
`∂/∂w_k = ℓ(z^k)` and learns to weight agents whose embedding reconstructs the task best. It has
no variance from the discrete draw (unlike REINFORCE) and costs N decoder passes instead of one.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from mate.config import MateConfig, ProfileConfig, TrainingError
from mate.networks import (
    MixingNetwork,
    RecurrentCache,
    TaskDecoder,
    VaeEncoders,
    adam_step,
    clip_grad_flat,
    clip_grad_norm,
    make_adam,
)


def gaussian_kl(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(μ, σ²) || N(0, I)) summed over the last (latent) axis."""
    return -0.5 * (1.0 + logvar - mu.pow(2) - logvar.exp()).sum(-1)


def reduce_kl(kl: torch.Tensor, reduction: str) -> torch.Tensor:
    """kl  # (encoders, samples). `mean`: average over samples and encoders; `sum`: sum of all."""
    if reduction == "sum":
        return kl.sum()
    return kl.mean()


def sample_mixture_component(weights: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One component index per row of `weights  # (samples, components)` ~ Categorical(w)."""
    return torch.multinomial(weights, 1, generator=generator).squeeze(-1)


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
        self._grad_flat: torch.Tensor | None = None  # see _grad_buffers
        self._grads: list[torch.Tensor] = []
        self._col_scale: torch.Tensor | None = None
        self._n_encoder_params = len(list(self.encoders.parameters()))
        # one-hot rows of the actions, looked up instead of built per call (not a parameter)
        self._onehot = torch.eye(n_actions)

    def make_optimiser(self) -> None:
        """Adam over all MATE parameters (encoders, decoder and, for Mix, the mixer)."""
        self.optimiser = make_adam(list(self.parameters()), lr=self.cfg.lr, eps=self.profile.adam_eps)

    def onehot(self, actions: torch.Tensor) -> torch.Tensor:
        """actions  # (...) int → one-hot  # (..., K) float32."""
        return self._onehot[actions.long()]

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
        """obs  # (B, N, D), actions  # (B, N) int, rewards  # (B, N) → (N, B, D + K + 1)."""
        return torch.cat([obs, self.onehot(actions), rewards.unsqueeze(-1)], dim=-1).transpose(0, 1)

    def encode(
        self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One encoder step on a transition → μ, log σ²  # (encoders, B, d), new hidden."""
        return self.encoders(self.encoder_inputs(obs, actions, rewards), hidden)

    def agent_embedding(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """The `[μ, log σ²]` each agent's policy and critic receive → (B, N, 2d), detached."""
        return torch.cat([mu, logvar], dim=-1).transpose(0, 1).detach()

    @torch.no_grad()
    def embed(self, obs, actions, rewards, hidden) -> tuple[torch.Tensor, torch.Tensor]:
        """Acting-time encoding under no_grad → (agent embeddings (B, N, 2d), new hidden)."""
        packed, h = self.encoders.forward_packed(self.encoder_inputs(obs, actions, rewards), hidden)
        return self.packed_embedding(packed), h

    def embed_cached(self, obs, actions, rewards, hidden, slot: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """`embed` (under no_grad / inference mode) storing the encoders' activations in `slot`
        (a step of a `RecurrentCache`) for the MATE update; bit-identical outputs."""
        packed, h = self.encoders.forward_cached(self.encoder_inputs(obs, actions, rewards), hidden, slot)
        return self.packed_embedding(packed), h

    def make_cache(self, t_len: int, num_envs: int) -> RecurrentCache:
        """A cache for `embed_cached` over a rollout of `t_len` steps × `num_envs` envs."""
        return RecurrentCache(self.n_encoders, t_len, num_envs, self.cfg.encoder_hidden, self.emb_dim)

    def packed_embedding(self, packed: torch.Tensor) -> torch.Tensor:
        """`[μ, log σ²]  # (encoders, B, 2d)` → the agents' embeddings  # (B, N, 2d)."""
        return packed.transpose(0, 1)

    def prior_embedding(self, batch: int) -> torch.Tensor:
        """`[μ = 0, log σ² = 0]` for every agent: the embedding before any transition is seen."""
        return torch.zeros(batch, self.n_agents, self.emb_dim)

    # -- loss -------------------------------------------------------------------------------
    def reconstruction(self, z: torch.Tensor, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor, rewards: torch.Tensor):
        """Per-sample squared errors of decoding z  # (encoders, M, d) → obs, rew  # (encoders, M)."""
        m = obs.shape[0]
        pred = self.decoder.predict(z, obs.reshape(m, -1), self.onehot(actions).reshape(m, -1))  # (encoders, M, N·D + N)
        target = torch.cat([next_obs.reshape(m, -1), rewards], dim=-1)
        obs_sq, rew_sq = (pred - target).pow(2).split_with_sizes([self.n_agents * self.obs_dim, self.n_agents], dim=-1)
        return obs_sq.mean(-1), rew_sq.mean(-1)

    def decoder_losses(self, z, obs, actions, next_obs, rewards) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean reconstruction losses (Ind/Cen: every encoder's sample decoded separately)."""
        obs_err, rew_err = self.reconstruction(z, obs, actions, next_obs, rewards)
        return obs_err.mean(), rew_err.mean()

    def loss(
        self,
        obs: torch.Tensor,  # (M, N, D)
        actions: torch.Tensor,  # (M, N)
        rewards: torch.Tensor,  # (M, N) raw rewards
        next_obs: torch.Tensor,  # (M, N, D)
        hidden: torch.Tensor,  # (encoders, M, H) encoder state before the transition
        packed: torch.Tensor | None = None,  # (encoders, M, 2d) [μ, log σ²] when already computed
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """MATE loss `obs + rew + β KL` on valid transitions."""
        if packed is None:
            mu, logvar, _ = self.encode(obs, actions, rewards, hidden)
        else:
            mu, logvar = packed.chunk(2, dim=-1)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        obs_loss, rew_loss = self.decoder_losses(z, obs, actions, next_obs, rewards)
        kl = reduce_kl(gaussian_kl(mu, logvar), self.profile.kl_reduction)
        total = self.cfg.obs_loss_coef * obs_loss + self.cfg.rew_loss_coef * rew_loss + self.cfg.kl_coef * kl
        return total, {"mate/obs_loss": obs_loss, "mate/rew_loss": rew_loss, "mate/kl_loss": kl, "mate/loss": total}

    def update(self, obs, actions, rewards, next_obs, hidden, valid: torch.Tensor) -> dict[str, float]:
        """One MATE optimiser step on the transitions where `valid  # (T, E)` is true.

        All inputs are (T, E, ...) rollout tensors; hidden is (T, encoders, E, H).
        """
        return {k: v.item() for k, v in self.update_lazy(obs, actions, rewards, next_obs, hidden, valid).items()}

    def update_lazy(
        self, obs, actions, rewards, next_obs, hidden, valid: torch.Tensor, cache: RecurrentCache | None = None
    ) -> dict[str, torch.Tensor]:
        """`update` with the metrics left as 0-d tensors (converted only when logged).

        `cache`: the encoders' activations of exactly these transitions from these hidden states
        (`EmbeddingRollout` fills it under the paper profile, where acting encodes each
        transition as the update does): the update then runs no encoder forward, only the
        hand-written backward (`CachedRecurrentMlp.backward_cached`). Used only when it is
        marked valid and every transition is."""
        if self.frozen:
            return {}
        if self.optimiser is None:
            self.make_optimiser()
        assert self.optimiser is not None
        batch = self.flatten_batch(obs, actions, rewards, next_obs, hidden, valid)
        if batch is None:
            return {}
        use_cache = cache is not None and cache.valid and bool(valid.all())
        total, metrics = self.gradients(*batch, cache=cache if use_cache else None)
        if cache is not None:
            cache.valid = False  # the parameters change now
        self.step()
        return metrics

    def _grad_buffers(self) -> list[torch.Tensor]:
        """The MATE parameters' `.grad`, views of one preallocated flat buffer (made on first use,
        so that a frozen MATE never gets one)."""
        if self._grad_flat is None:
            params = list(self.parameters())
            self._grad_flat = torch.zeros(sum(p.numel() for p in params))
            offset = 0
            for p in params:
                p.grad = self._grad_flat[offset : offset + p.numel()].view_as(p)
                offset += p.numel()
            self._grads = [p.grad for p in params]
        return self._grads

    def gradients(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        next_obs: torch.Tensor,
        hidden: torch.Tensor,
        cache: RecurrentCache | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The MATE loss of `loss(obs, actions, rewards, next_obs, hidden)` and its gradients,
        written by hand into the parameters' `.grad` (no autograd; tested equal to
        `loss(...).backward()`, with the same random draws in the same order).

        Forward: the encoders (or their activations from `cache`, see `update_lazy`), the
        reparameterised sample `z = μ + ε σ`, the decoder (`TaskDecoder.predict_cached`) and,
        for Mix-MATE, the mixer. Backward: `∂L/∂pred = 2 (pred − target) c / (D·S)` per output
        block (c the loss coefficient, D the block's width, S the samples averaged: with the
        mixture weight w_k(o) per sample under Mix-MATE's expected loss), the decoder's and the
        mixer's backward, `∂/∂μ = ∂/∂z + β μ / S_kl`, `∂/∂ log σ² = ∂/∂z ε σ / 2 + β (σ² − 1) / (2 S_kl)`,
        then the encoders' hand-written backward. Raises `FloatingPointError` for a non-finite
        loss before touching any gradient."""
        cfg, n = self.cfg, self.n_agents
        grads = self._grad_buffers()
        n_enc_params = self._n_encoder_params
        enc_grads, dec_grads, mix_grads = grads[:n_enc_params], grads[n_enc_params : n_enc_params + 6], grads[n_enc_params + 6 :]
        with torch.no_grad():
            m = obs.shape[0]
            x = self.encoder_inputs(obs, actions, rewards)
            flat = cache.flat() if cache is not None else self._encoder_forward(x, hidden)
            mu, logvar = flat["logits"].chunk(2, dim=-1)  # (encoders, M, d)
            eps = torch.randn_like(mu)
            std = torch.exp(0.5 * logvar)
            z = mu + eps * std
            joint_obs = obs.reshape(m, -1)
            context_in = torch.cat([joint_obs, self.onehot(actions).reshape(m, -1)], dim=-1)
            target = torch.cat([next_obs.reshape(m, -1), rewards], dim=-1)  # (M, N·D + N)
            mix = self.variant == "mix-mate"
            expected = mix and self.profile.mixer_training == "expected_loss"
            k = None
            if mix:
                w, mix_act = self.mixer.forward_cached(joint_obs)  # type: ignore[attr-defined]
                if expected:
                    z_dec = z
                else:
                    k = sample_mixture_component(w)  # (M,)
                    z_dec = z.transpose(0, 1)[torch.arange(m), k].unsqueeze(0)  # (1, M, d)
            else:
                z_dec = z
            pred, dec_act = self.decoder.predict_cached(z_dec, context_in)  # (S, M, N·D + N)
            diff = pred - target
            obs_sq, rew_sq = diff.pow(2).split_with_sizes([n * self.obs_dim, n], dim=-1)
            obs_err, rew_err = obs_sq.mean(-1), rew_sq.mean(-1)  # (S, M)
            if expected:
                wt = w.t()
                obs_loss, rew_loss = (wt * obs_err).sum(0).mean(), (wt * rew_err).sum(0).mean()
            else:
                obs_loss, rew_loss = obs_err.mean(), rew_err.mean()
            kl_terms = gaussian_kl(mu, logvar)
            kl = reduce_kl(kl_terms, self.profile.kl_reduction)
            total = cfg.obs_loss_coef * obs_loss + cfg.rew_loss_coef * rew_loss + cfg.kl_coef * kl
            if not torch.isfinite(total):
                raise FloatingPointError(f"non-finite MATE loss {total.item()}")

            # backward
            s = z_dec.shape[0]
            col = self._pred_grad_scale(diff.shape[-1])  # 2 c / D per output column
            if expected:
                d_pred = (diff * col).mul_((wt / m).unsqueeze(-1))
                d_w = (cfg.obs_loss_coef * obs_err + cfg.rew_loss_coef * rew_err).t().div_(m)  # (M, N)
                self.mixer.backward_cached(joint_obs, mix_act, w, d_w, mix_grads)  # type: ignore[attr-defined]
            else:
                d_pred = (diff * col).mul_(1.0 / (s * m))
                if mix:  # the sampled mixture: no gradient reaches the mixer (Adam skips it)
                    for g in mix_grads:
                        g.zero_()  # for the norm of the flat buffer
                    for p in self.mixer.parameters():  # type: ignore[attr-defined]
                        p.grad = None
            d_z = self.decoder.backward_cached(z_dec, context_in, dec_act, d_pred, dec_grads)
            if k is not None:  # back to the sampled component of each transition
                d_z_all = torch.zeros_like(z)
                d_z_all.transpose(0, 1)[torch.arange(m), k] = d_z[0]
                d_z = d_z_all
            kl_scale = cfg.kl_coef / (kl_terms.numel() if self.profile.kl_reduction == "mean" else 1.0)
            d_packed = torch.cat(
                [torch.add(d_z, mu, alpha=kl_scale), (d_z * eps).mul_(std).addcmul_(std, std, value=kl_scale).sub_(kl_scale).mul_(0.5)],
                dim=-1,
            )
            self.encoders.backward_cached(x, hidden, flat, d_packed, out=enc_grads)
        metrics = {"mate/obs_loss": obs_loss, "mate/rew_loss": rew_loss, "mate/kl_loss": kl, "mate/loss": total}
        return total, metrics

    def _pred_grad_scale(self, width: int) -> torch.Tensor:
        """`[2 c_obs / (N·D)] * N·D + [2 c_rew / N] * N`, the per-column factor of ∂L/∂pred."""
        if self._col_scale is None or self._col_scale.shape[0] != width:
            n_obs = self.n_agents * self.obs_dim
            self._col_scale = torch.cat(
                [
                    torch.full((n_obs,), 2.0 * self.cfg.obs_loss_coef / n_obs),
                    torch.full((self.n_agents,), 2.0 * self.cfg.rew_loss_coef / self.n_agents),
                ]
            )
        return self._col_scale

    def _encoder_forward(self, x: torch.Tensor, hidden: torch.Tensor) -> dict[str, torch.Tensor]:
        """The encoders' forward on x  # (encoders, M, ·) from hidden, with the activations the
        backward needs (as a `RecurrentCache` step of batch M)."""
        hs, ne, m = self.cfg.encoder_hidden, self.n_encoders, x.shape[1]
        sizes = {"a1": hs, "gh": 3 * hs, "rz": 2 * hs, "n": hs, "h_new": hs, "a2": hs, "logits": self.emb_dim}
        slot = {key: torch.empty(ne, m, f) for key, f in sizes.items()}
        self.encoders.forward_cached(x, hidden, slot)
        return slot

    def flatten_batch(self, obs, actions, rewards, next_obs, hidden, valid: torch.Tensor) -> tuple[torch.Tensor, ...] | None:
        """(T, E, ...) rollout tensors → the `loss` arguments over the valid transitions
        (None when there is none)."""
        h = hidden.transpose(0, 1).reshape(self.n_encoders, -1, hidden.shape[-1])  # (encoders, T·E, H): a view of Rollout's buffer
        flat = [x.reshape(-1, *x.shape[2:]) for x in (obs, actions, rewards, next_obs)]
        if not bool(valid.all()):
            idx = valid.reshape(-1).nonzero().squeeze(-1)
            if idx.numel() == 0:
                return None
            flat, h = [x[idx] for x in flat], h[:, idx]
        return (*flat, h)

    def step(self) -> None:
        """Clip the MATE gradients (norm over all MATE parameters) and take the Adam step."""
        assert self.optimiser is not None
        if self._grad_flat is not None:
            clip_grad_flat(self._grad_flat, self.cfg.max_grad_norm)
        else:
            clip_grad_norm(self.optimiser.param_groups[0]["params"], self.cfg.max_grad_norm)
        adam_step(self.optimiser)

    def freeze(self) -> None:
        """Encoders, decoder and mixer stop learning; the encoders still produce embeddings."""
        self.frozen = True
        for p in self.parameters():
            p.requires_grad_(False)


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
        b = obs.shape[0]
        x = torch.cat([obs.reshape(b, -1), self.onehot(actions).reshape(b, -1), rewards], dim=-1)
        return x.unsqueeze(0)

    def agent_embedding(self, mu, logvar):
        e = torch.cat([mu, logvar], dim=-1)[0]  # (B, 2d)
        return e.unsqueeze(1).expand(-1, self.n_agents, -1).detach().contiguous()

    def packed_embedding(self, packed):
        return packed[0].unsqueeze(1).expand(-1, self.n_agents, -1)


class MixMate(TaskEmbedding):
    """Mixed MATE: per-agent encoders; the decoder sees a sample of the mixture Σ_i w_i(o) q_i."""

    variant = "mix-mate"

    def __init__(self, n_agents, obs_dim, n_actions, cfg: MateConfig, profile: ProfileConfig):
        super().__init__(n_agents, obs_dim, n_actions, cfg, profile)
        self.mixer = MixingNetwork(n_agents * obs_dim, n_agents, cfg.mixer_hidden)

    def mixing_weights(self, obs: torch.Tensor) -> torch.Tensor:
        """obs  # (B, N, D) → w  # (B, N), one weight per agent's embedding."""
        return self.mixer.forward(obs.reshape(obs.shape[0], -1))

    def decoder_losses(self, z, obs, actions, next_obs, rewards):
        if self.profile.mixer_training == "expected_loss":
            w = self.mixing_weights(obs)  # (M, N)
            obs_err, rew_err = self.reconstruction(z, obs, actions, next_obs, rewards)  # (N, M)
            return (w.t() * obs_err).sum(0).mean(), (w.t() * rew_err).sum(0).mean()
        with torch.no_grad():
            w = self.mixing_weights(obs)
        k = sample_mixture_component(w)  # (M,)
        z_k = z.transpose(0, 1)[torch.arange(z.shape[1]), k]  # (M, d)
        obs_err, rew_err = self.reconstruction(z_k.unsqueeze(0), obs, actions, next_obs, rewards)
        return obs_err.mean(), rew_err.mean()


MATE_VARIANTS: dict[str, type[TaskEmbedding]] = {"ind-mate": IndMate, "cen-mate": CenMate, "mix-mate": MixMate}


def make_mate(algorithm: str, n_agents: int, obs_dim: int, n_actions: int, cfg: MateConfig, profile: ProfileConfig) -> TaskEmbedding:
    if algorithm not in MATE_VARIANTS:
        raise TrainingError(f"unknown MATE variant {algorithm!r}; valid: {', '.join(MATE_VARIANTS)}")
    mate = MATE_VARIANTS[algorithm](n_agents, obs_dim, n_actions, cfg, profile)
    mate.make_optimiser()
    return mate


class EmbeddingRollout:
    """The task embedding used at every acting step, for one vector of envs.

    Usage per step t: `emb, h = before_act(obs_t, t)`, act with `emb`, step the env, then
    `after_step(obs_t, a_t, r_t, done_t)`. `h` is the encoder state that precedes transition t,
    stored for the MATE update.

    `paper` (`encoder_state="carried"`, `embedding_alignment="previous_transition"`): after each
    step the encoder consumes transition t with the carried GRU state, giving the embedding for
    `o_{t+1}`. Where the episode ended, the state is reset to zeros and the embedding to the prior.
    `after_step` also returns the pre-reset embedding, which belongs to `final_obs`.

    `reference`: the released code (spec §2.3, §2.5). Before acting at batch step n the encoder
    consumes the previous transition; at n = 0 its observation slot holds `o_n` itself. Ind/Mix
    always start from a zero state; Cen starts from the previous encode's state at n = 0 only (and
    at every step in evaluation). In evaluation, the released loop encodes after each step instead.
    """

    def __init__(
        self, mate: TaskEmbedding | None, num_envs: int, n_agents: int, obs_dim: int, profile: ProfileConfig, evaluation: bool = False
    ):
        self.mate, self.profile, self.evaluation = mate, profile, evaluation
        self.num_envs, self.n_agents = num_envs, n_agents
        self.emb_dim = mate.emb_dim if mate is not None else 0
        self.reference = profile.embedding_alignment == "reference"
        self.carried = profile.encoder_state == "carried"
        # In evaluation the released loop encodes after each step (like the paper mode).
        self.encode_after_step = not self.reference or evaluation
        self.state: dict[str, torch.Tensor] = {}
        # the encoders' activations of the current rollout (training loop, paper alignment):
        # after_step(..., step=t) fills step t; see TaskEmbedding.update_lazy
        self.cache: RecurrentCache | None = None
        self.reset()

    def attach_cache(self, t_len: int) -> RecurrentCache | None:
        """Give this rollout a `RecurrentCache` of `t_len` steps where the update can use one:
        the encoder consumes each transition after the step (paper alignment) from the
        carried state, i.e. exactly the update's encoder input. None otherwise."""
        if self.mate is None or self.mate.frozen or not self.encode_after_step or not self.carried or self.evaluation:
            self.cache = None
        else:
            self.cache = self.mate.make_cache(t_len, self.num_envs)
        return self.cache

    def release_cache(self) -> None:
        """End of a rollout: the carried state stops pointing into the cache (which the next
        rollout overwrites) and the cache becomes valid for the update."""
        if self.cache is not None:
            self.state = {k: v.clone() for k, v in self.state.items()}
            self.cache.valid = True

    def reset(self) -> None:
        e, n = self.num_envs, self.n_agents
        self.state = {"emb": torch.zeros(e, n, self.emb_dim)}
        if self.mate is not None:
            self.state["hidden"] = self.mate.initial_hidden(e)
            self.state["prev_obs"] = torch.zeros(e, n, self.mate.obs_dim)
            self.state["prev_act"] = torch.zeros(e, n, dtype=torch.long)
            self.state["prev_rew"] = torch.zeros(e, n)

    def _hidden_in(self, step: int) -> torch.Tensor:
        assert self.mate is not None
        h = self.state["hidden"]
        if self.carried:
            return h
        # reference: only Cen carries a state, at batch-first steps (always in evaluation)
        if isinstance(self.mate, CenMate) and (step == 0 or self.evaluation):
            return h
        return torch.zeros_like(h)

    def before_act(self, obs: torch.Tensor, step: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The embedding to act with at batch step `step`, and the encoder state for the update."""
        if self.mate is None:
            return self.state["emb"], None
        h_in = self._hidden_in(step)
        if self.encode_after_step:
            return self.state["emb"], h_in
        obs_slot = obs if step == 0 else self.state["prev_obs"]
        emb, h_new = self.mate.embed(obs_slot, self.state["prev_act"], self.state["prev_rew"], h_in)
        self.state["emb"] = emb
        self.state["hidden"] = h_new if isinstance(self.mate, CenMate) else torch.zeros_like(h_new)
        return emb, h_in

    def after_step(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        rewards: torch.Tensor,
        done: torch.Tensor,
        any_done: bool | None = None,
        step: int | None = None,
    ) -> torch.Tensor | None:
        """Consume transition t. Returns (paper) the embedding of the trajectory including it.

        `any_done` (optional) is `done.any()` when the caller knows it already; with no episode
        end the resets are skipped. `step`: the batch step t, to fill the attached cache.
        """
        if self.mate is None:
            return None
        if any_done is None:
            any_done = bool(done.any())
        done_b = done.bool()
        final_emb = None
        if self.encode_after_step:
            h_in = self._hidden_in(1)
            if self.cache is not None and step is not None:
                emb, h_new = self.mate.embed_cached(obs, actions, rewards, h_in, self.cache.step(step))
            else:
                emb, h_new = self.mate.embed(obs, actions, rewards, h_in)
            final_emb = emb
            if not self.reference and any_done:
                emb = emb.masked_fill(done_b[:, None, None], 0.0)
            if not self.carried and not isinstance(self.mate, CenMate):
                h_new = torch.zeros_like(h_new)
            self.state["emb"] = emb
            self.state["hidden"] = h_new
        else:  # only the released alignment reads the previous transition
            self.state["prev_obs"] = obs.clone()
            self.state["prev_act"] = actions.clone()
            self.state["prev_rew"] = rewards.clone()
        if any_done:
            self.state["hidden"] = self.state["hidden"].masked_fill(done_b[None, :, None], 0.0)
        return final_emb

    def bootstrap_embedding(self) -> torch.Tensor:
        """Embedding for the bootstrap observation o_T: its own (paper) or e_{T−1} (reference)."""
        return self.state["emb"]

    def state_dict(self) -> dict[str, Any]:
        return {k: v.clone() for k, v in self.state.items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.state = {k: v.clone() for k, v in state.items()}
