"""Parity helpers for the export tests: the same acting loop over the torch training modules
(`TorchTeam`) and over onnxruntime sessions of a bundle (`OnnxTeam`), and a rollout that runs both
and returns their largest difference. Test code: the product's own runtime is Rust (`mate-rt`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mate.algo.maa2c import Maa2c
from mate.algo.mate import MixMate, TaskEmbedding
from mate.algo.rollout import EmbeddingRollout
from mate.config.train import TrainConfig
from mate.export.bundle import TeamBundle, load_manifest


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


class OnnxTeam:
    """A bundle acting under onnxruntime in Python: the reference the Rust runtime is held to."""

    def __init__(self, bundle: TeamBundle | str | Path, batch: int):
        import onnxruntime as ort

        self.bundle = bundle if isinstance(bundle, TeamBundle) else load_manifest(bundle)
        man = self.bundle.manifest
        self.batch = batch
        self.n, self.k = man["n_agents"], man["n_actions"]
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1

        def session(entry: dict[str, Any]) -> Any:
            return ort.InferenceSession(str(self.bundle.file(entry["file"])), opts, providers=["CPUExecutionProvider"])

        self.policies = [session(m) for m in sorted(self.bundle.models("policy"), key=lambda m: m["agent"])]
        self.encoders = [session(m) for m in sorted(self.bundle.models("encoder"), key=lambda m: m["agent"])]
        joint = self.bundle.models("joint_encoder")
        self.joint = session(joint[0]) if joint else None
        mixer = self.bundle.models("mixer")
        self.mixer = session(mixer[0]) if mixer else None
        self.semantics = man["runtime"]
        self.reset()

    def reset(self) -> None:
        man, b, n = self.bundle.manifest, self.batch, self.n
        self.actor_h = np.zeros((n, b, man["actor_hidden"]), np.float32)
        self.emb = np.zeros((b, n, man["embedding_dim"]), np.float32)
        n_enc = 1 if self.joint is not None else n
        self.enc_h = np.zeros((n_enc, b, man["encoder_hidden"]), np.float32)

    def logits(self, obs: np.ndarray) -> np.ndarray:
        out = np.empty((obs.shape[0], self.n, self.k), np.float32)
        for i, sess in enumerate(self.policies):
            feeds = {"obs": obs[:, i], "state_in": self.actor_h[i]}
            if self.emb.shape[-1]:
                feeds["task_embedding"] = np.ascontiguousarray(self.emb[:, i])
            out[:, i], self.actor_h[i] = sess.run(None, feeds)
        return out

    def observe(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, done: np.ndarray) -> None:
        done = done.astype(bool)
        onehot = np.eye(self.k, dtype=np.float32)[actions]
        carried = self.semantics["encoder_state"] == "carried"
        h_in = self.enc_h if carried else np.zeros_like(self.enc_h)
        if self.joint is not None:
            mu, logvar, h = self.joint.run(None, {"obs": obs, "action": onehot, "reward": rewards, "state_in": h_in[0]})
            self.emb = np.repeat(np.concatenate([mu, logvar], -1)[:, None], self.n, axis=1)
            self.enc_h = h[None].copy()
        elif self.encoders:
            new_h = np.empty_like(self.enc_h)
            for i, sess in enumerate(self.encoders):
                mu, logvar, new_h[i] = sess.run(
                    None, {"obs": obs[:, i], "action": onehot[:, i], "reward": rewards[:, i : i + 1], "state_in": h_in[i]}
                )
                self.emb[:, i] = np.concatenate([mu, logvar], -1)
            self.enc_h = new_h
        if self.emb.shape[-1] and self.semantics["embedding_after_done"] == "prior":
            self.emb[done] = 0.0
        self.enc_h[:, done] = 0.0
        self.actor_h[:, done] = 0.0

    def mixing_weights(self, obs: np.ndarray) -> np.ndarray | None:
        if self.mixer is None:
            return None
        return self.mixer.run(None, {"obs": obs})[0]

    def embeddings(self) -> np.ndarray:
        return self.emb.copy()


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
        if onnx_team.mixer is not None:
            assert isinstance(torch_team.mate, MixMate)
            w_t = torch_team.mate.mixing_weights(torch.from_numpy(obs)).detach().numpy()
            worst["mixing_weights"] = max(worst["mixing_weights"], float(np.abs(w_t - onnx_team.mixing_weights(obs)).max()))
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
