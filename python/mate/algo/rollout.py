"""Acting: the task embedding used at every acting step, and the collector that fills a rollout
buffer (:mod:`mate.algo.buffer`) from a vector of environments."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from mate.algo.buffer import Rollout
from mate.algo.maa2c import Maa2c, gumbel_noise
from mate.algo.mate import CenMate, TaskEmbedding

if TYPE_CHECKING:
    from mate.config.profile import ProfileConfig


class EmbeddingRollout:
    """The task embedding used at every acting step, for one vector of envs.

    Per step t: `emb, h = before_act(obs_t, t)`, act with `emb`, step the env, then
    `after_step(obs_t, a_t, r_t, done_t)`. `h` is the encoder state that precedes transition t,
    stored for the MATE update.

    `paper` (`encoder_state="carried"`, `embedding_alignment="previous_transition"`): after each
    step the encoder consumes transition t with the carried GRU state, giving the embedding for
    `o_{t+1}`. Where the episode ended, the state is reset to zeros and the embedding to the prior.
    `after_step` also returns the pre-reset embedding, which belongs to `final_obs`.

    `reference`: the released code (docs/training.md, "Profiles"). Before acting at batch step n
    the encoder consumes the previous transition; at n = 0 its observation slot holds `o_n`
    itself. Ind/Mix always start from a zero state; Cen starts from the previous encode's state at
    n = 0 only (and at every step in evaluation). In evaluation the released loop encodes after
    each step instead.
    """

    def __init__(
        self,
        mate: TaskEmbedding | None,
        num_envs: int,
        n_agents: int,
        obs_dim: int,  # noqa: ARG002 - part of the buffer's sizes, kept for callers
        profile: ProfileConfig,
        evaluation: bool = False,
    ):
        self.mate, self.profile, self.evaluation = mate, profile, evaluation
        self.num_envs, self.n_agents = num_envs, n_agents
        self.emb_dim = mate.emb_dim if mate is not None else 0
        self.reference = profile.embedding_alignment == "reference"
        self.carried = profile.encoder_state == "carried"
        self.encode_after_step = not self.reference or evaluation
        self.state: dict[str, torch.Tensor] = {}
        self.reset()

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

    def after_step(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor, done: torch.Tensor) -> torch.Tensor | None:
        """Consume transition t (`done  # (E,) bool`). Returns (paper alignment) the embedding of
        the trajectory including it, before any reset."""
        if self.mate is None:
            return None
        any_done = bool(done.any())
        final_emb = None
        if self.encode_after_step:
            emb, h_new = self.mate.embed(obs, actions, rewards, self._hidden_in(1))
            final_emb = emb
            if not self.reference and any_done:
                emb = emb.masked_fill(done[:, None, None], 0.0)
            if not self.carried and not isinstance(self.mate, CenMate):
                h_new = torch.zeros_like(h_new)
            self.state["emb"], self.state["hidden"] = emb, h_new
        else:  # only the released alignment reads the previous transition
            self.state["prev_obs"], self.state["prev_act"], self.state["prev_rew"] = obs.clone(), actions.clone(), rewards.clone()
        if any_done:
            self.state["hidden"] = self.state["hidden"].masked_fill(done[None, :, None], 0.0)
        return final_emb

    def bootstrap_embedding(self) -> torch.Tensor:
        """Embedding for the bootstrap observation o_T: its own (paper) or e_{T−1} (reference)."""
        return self.state["emb"]

    def state_dict(self) -> dict[str, Any]:
        return {k: v.clone() for k, v in self.state.items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.state = {k: v.clone() for k, v in state.items()}


class RolloutCollector:
    """Steps a `VecEnv` with the current policy and fills a `Rollout`; owns the state carried from
    one rollout to the next (current observation, actor hidden state, embedding state, whether the
    last step ended an episode)."""

    def __init__(self, env: Any, agent: Maa2c, mate: TaskEmbedding | None, profile: ProfileConfig, n_steps: int, seed: int):
        self.env, self.agent, self.mate = env, agent, mate
        e, n, d, k = env.num_envs, env.n_agents, env.obs_dim, env.n_actions
        n_enc = mate.n_encoders if mate is not None else 0
        he = mate.cfg.encoder_hidden if mate is not None else 0
        self.batch = Rollout.allocate(n_steps, e, n, d, agent.emb_dim, agent.cfg.actor_hidden, n_enc, he)
        self.embed = EmbeddingRollout(mate, e, n, d, profile)
        self.n_actions = k
        self.obs = torch.from_numpy(np.array(env.reset(seed=seed), dtype=np.float32))  # (E, N, D)
        env.pop_episodes()
        self.actor_hidden = agent.initial_hidden(e)
        self.prev_done = torch.ones(e, dtype=torch.bool)  # the first step starts an episode
        # numpy views of the buffers the env's results are copied into
        b = self.batch
        self._np = {name: getattr(b, name).numpy() for name in ("obs", "next_obs", "actions", "rewards", "terminated", "truncated")}

    @torch.inference_mode()
    def collect(self, on_episode: Callable[[dict, int], None]) -> Rollout:
        """One rollout of T steps × E envs; `on_episode(episode, env_steps_so_far)` receives every
        finished episode and how many env steps of this rollout were taken when it ended."""
        b, env, agent, embed, np_ = self.batch, self.env, self.agent, self.embed, self._np
        b.prev_done.copy_(self.prev_done)
        b.obs[0].copy_(self.obs)
        t_len, e = b.actions.shape[:2]
        noise = gumbel_noise((t_len, agent.n_agents, e, self.n_actions))  # the rollout's sampling noise
        for t in range(t_len):
            obs_t = b.obs[t]
            emb, enc_h = embed.before_act(obs_t, t)
            if enc_h is not None:
                b.encoder_hidden[:, t].copy_(enc_h)
            if agent.emb_dim:
                b.emb[t].copy_(emb)
            b.actor_hidden[:, t].copy_(self.actor_hidden)
            actions, self.actor_hidden = agent.act(obs_t, emb, self.actor_hidden, noise=noise[t])
            b.actions[t].copy_(actions)
            next_obs, rewards, term, trunc = env.step(np_["actions"][t])
            np.copyto(np_["rewards"][t], rewards)
            np.copyto(np_["terminated"][t], term)
            np.copyto(np_["truncated"][t], trunc)
            np.copyto(np_["obs"][t + 1], next_obs)
            np.copyto(np_["next_obs"][t], next_obs)
            done_np = np.logical_or(term, trunc)
            done = torch.from_numpy(done_np)
            if done_np.any():
                np_["next_obs"][t][done_np] = np.asarray(env.final_obs)[done_np]
                self.actor_hidden = self.actor_hidden.masked_fill(done[None, :, None], 0.0)
            final_emb = embed.after_step(obs_t, b.actions[t], b.rewards[t], done)
            if final_emb is not None and done_np.any():
                b.final_emb[t].copy_(final_emb)
            for ep in env.pop_episodes():
                on_episode(ep, (t + 1) * e)
        self.obs = b.obs[t_len].clone()
        self.prev_done = b.done[-1].clone()
        return b

    def state_dict(self) -> dict[str, Any]:
        return {"obs": self.obs, "actor_hidden": self.actor_hidden, "prev_done": self.prev_done, "embedding": self.embed.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.obs, self.actor_hidden, self.prev_done = state["obs"], state["actor_hidden"], state["prev_done"]
        self.embed.load_state_dict(state["embedding"])


__all__ = ["EmbeddingRollout", "Rollout", "RolloutCollector"]
