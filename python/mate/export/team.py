"""A team bundle acting in Python (ONNX Runtime): the documented `Team` API, and the evaluation
that `mate eval` runs on a bundle.

    from mate.export.team import Team, evaluate_bundle
    team = Team("out/demo-team", batch=8)               # one env instance per batch row
    actions = team.act(obs)                             # obs (B, N, D) float32 -> (B, N) int64
    team.observe(obs, actions, rewards, done)           # the transition just taken; resets ended rows
    team.embeddings()                                   # (B, N, 2d): each agent's task embedding
    team.mixing_weights(obs)                            # Mix-MATE: (B, N), else None

Each agent acts from its own observation and recurrent state, and (MATE) its own encoder state:
decentralised, as the Rust runtime (`mate-runtime::Team`) runs it; the two follow the same
contract (models/README.md: tensors, the `runtime` semantics of the manifest) and are tested to
act alike. Greedy actions are the argmax of the logits; sampled actions draw from `rng` (a numpy
Generator), so a seeded team is reproducible, though not the same stream as mate-rt's sampler.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mate.errors import ExportError
from mate.export.bundle import TeamBundle, load_manifest

__all__ = ["Team", "evaluate_bundle", "evaluation_result", "summarise_returns"]


class Team:
    """The agents of a bundle under ONNX Runtime, `batch` env instances at a time. A bundle of
    a custom task (one from a task file) carries the task's definition, which loading registers,
    so ``envs.VecEnv(team.task, ...)`` works without the task file."""

    def __init__(self, bundle: TeamBundle | str | Path, batch: int = 1, *, greedy: bool = False, seed: int = 0, threads: int = 1):
        try:
            import onnxruntime as ort
        except ImportError as err:
            from mate._extras import missing_extra

            raise missing_extra("onnxruntime", "export") from err
        if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
            raise ExportError(f"batch must be a positive int, got {batch!r}")
        self.bundle = bundle if isinstance(bundle, TeamBundle) else load_manifest(bundle)
        man = self.bundle.manifest
        self.batch, self.greedy = batch, greedy
        self.rng = np.random.default_rng(seed)
        self.n, self.k = int(man["n_agents"]), int(man["n_actions"])
        self.task, self.variant = man["task"], man["variant"]
        if man.get("task_definition") is not None:
            # a team of a custom task carries the task: register it (a no-op when it is known)
            from mate import envs

            source = f"the task_definition of {self.bundle.path / 'manifest.json'}"
            defined = envs.register_task_definition(json.dumps(man["task_definition"]), source)
            if defined != self.task:
                raise ExportError(f"{source} defines task {defined!r}, but the team was trained on {self.task!r}")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1

        def session(entry: dict[str, Any]) -> Any:
            return ort.InferenceSession(self.bundle.file(entry["file"]).read_bytes(), opts, providers=["CPUExecutionProvider"])

        self._policies = [session(m) for m in sorted(self.bundle.models("policy"), key=lambda m: m["agent"])]
        self._encoders = [session(m) for m in sorted(self.bundle.models("encoder"), key=lambda m: m["agent"])]
        joint = self.bundle.models("joint_encoder")
        self._joint = session(joint[0]) if joint else None
        mixer = self.bundle.models("mixer")
        self._mixer = session(mixer[0]) if mixer else None
        self.semantics = man["runtime"]
        self.reset()

    def reset(self) -> None:
        """Every batch row starts an episode: recurrent states and embeddings to zero (the prior)."""
        man, b, n = self.bundle.manifest, self.batch, self.n
        self._actor_h = np.zeros((n, b, man["actor_hidden"]), np.float32)
        self._emb = np.zeros((b, n, man["embedding_dim"]), np.float32)
        n_enc = 1 if self._joint is not None else n
        self._enc_h = np.zeros((n_enc, b, man["encoder_hidden"]), np.float32)

    def _check(self, name: str, x: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
        x = np.asarray(x)
        if x.shape != shape:
            raise ExportError(f"{name} must have shape {shape} (batch, agents, ...), got {x.shape}")
        return x

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """Each agent's action logits (B, N, K) for observations (B, N, D); advances the actors' states."""
        obs = self._check("obs", obs, (self.batch, self.n, int(self.bundle.manifest["obs_dim"]))).astype(np.float32, copy=False)
        out = np.empty((self.batch, self.n, self.k), np.float32)
        for i, sess in enumerate(self._policies):
            feeds = {"obs": np.ascontiguousarray(obs[:, i]), "state_in": self._actor_h[i]}
            if self._emb.shape[-1]:
                feeds["task_embedding"] = np.ascontiguousarray(self._emb[:, i])
            out[:, i], self._actor_h[i] = sess.run(None, feeds)
        return out

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (B, N) int64 for observations (B, N, D): argmax if greedy, else sampled."""
        logits = self.logits(obs).astype(np.float64)
        if self.greedy:
            return logits.argmax(-1).astype(np.int64)
        p = np.exp(logits - logits.max(-1, keepdims=True))
        p /= p.sum(-1, keepdims=True)
        u = self.rng.random(p.shape[:-1] + (1,))
        return np.minimum((p.cumsum(-1) < u).sum(-1), self.k - 1).astype(np.int64)

    def observe(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, done: np.ndarray) -> None:
        """The transition just taken from `obs` (B, N, D) with `actions` (B, N), its `rewards`
        (B, N) and whether it ended each row's episode `done` (B,): the encoders consume it; ended
        rows start afresh (their states and embeddings reset as the manifest's semantics say)."""
        obs = self._check("obs", obs, (self.batch, self.n, int(self.bundle.manifest["obs_dim"]))).astype(np.float32, copy=False)
        actions = self._check("actions", actions, (self.batch, self.n))
        rewards = self._check("rewards", rewards, (self.batch, self.n)).astype(np.float32, copy=False)
        done = self._check("done", done, (self.batch,)).astype(bool)
        if actions.min(initial=0) < 0 or actions.max(initial=0) >= self.k:
            raise ExportError(f"actions must be in 0..{self.k - 1}")
        onehot = np.eye(self.k, dtype=np.float32)[actions.astype(np.int64)]
        carried = self.semantics["encoder_state"] == "carried"
        h_in = self._enc_h if carried else np.zeros_like(self._enc_h)
        if self._joint is not None:
            mu, logvar, h = self._joint.run(None, {"obs": obs, "action": onehot, "reward": rewards, "state_in": h_in[0]})
            self._emb = np.repeat(np.concatenate([mu, logvar], -1)[:, None], self.n, axis=1)
            self._enc_h = h[None].copy()
        elif self._encoders:
            new_h = np.empty_like(self._enc_h)
            for i, sess in enumerate(self._encoders):
                feeds = {
                    "obs": np.ascontiguousarray(obs[:, i]),
                    "action": onehot[:, i],
                    "reward": rewards[:, i : i + 1],
                    "state_in": h_in[i],
                }
                mu, logvar, new_h[i] = sess.run(None, feeds)
                self._emb[:, i] = np.concatenate([mu, logvar], -1)
            self._enc_h = new_h
        if self._emb.shape[-1] and self.semantics["embedding_after_done"] == "prior":
            self._emb[done] = 0.0
        self._enc_h[:, done] = 0.0
        self._actor_h[:, done] = 0.0

    def embeddings(self) -> np.ndarray:
        """(B, N, 2d): the task embedding each agent acts on next (empty last axis without MATE)."""
        return self._emb.copy()

    def mixing_weights(self, obs: np.ndarray) -> np.ndarray | None:
        """Mix-MATE's mixing weights (B, N) for joint observations (B, N, D); None for other teams."""
        if self._mixer is None:
            return None
        return self._mixer.run(None, {"obs": np.asarray(obs, np.float32)})[0]


def summarise_returns(returns: np.ndarray, seed: int = 0, resamples: int = 10_000, level: float = 0.95) -> dict[str, Any]:
    """mean, IQM (a quarter cut from each end, as `mate-rt eval` and rliable) and a percentile
    bootstrap CI of the mean, the statistics `mate-rt eval` prints."""
    x = np.asarray(returns, dtype=np.float64)
    if x.size == 0:
        return {"mean": float("nan"), "iqm": float("nan"), "ci95": [float("nan"), float("nan")]}
    s = np.sort(x)
    cut = len(s) // 4
    rng = np.random.default_rng(seed)
    means = np.sort(x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(1))
    tail = (1.0 - level) / 2.0
    at = lambda q: float(means[min(round(q * (resamples - 1)), resamples - 1)])  # noqa: E731
    return {"mean": float(x.mean()), "iqm": float(s[cut : len(s) - cut].mean()), "ci95": [at(tail), at(1.0 - tail)]}


def evaluate_bundle(
    bundle: TeamBundle | str | Path, task: str | None = None, *, episodes: int = 8, seed: int = 0, greedy: bool = False
) -> dict[str, Any]:
    """The first episode of each of `episodes` env instances (instance i: stream i of `seed`),
    played by the bundle's team as `mate-rt eval` plays it; returns, lengths, variants and the
    summary statistics."""
    from mate import envs

    team = Team(bundle, episodes, greedy=greedy, seed=seed)
    task = task or team.task
    vec = envs.VecEnv(task, episodes, seed=seed)
    info = vec.info
    if (info.n_agents, info.obs_dim, info.n_actions) != (team.n, int(team.bundle.manifest["obs_dim"]), team.k):
        raise ExportError(
            f"the team ({team.n} agents, obs {team.bundle.manifest['obs_dim']}, {team.k} actions) does not fit task {task} "
            f"({info.n_agents} agents, obs {info.obs_dim}, {info.n_actions} actions)"
        )
    obs = vec.reset(seed=seed).copy()
    vec.pop_episodes()
    finished: dict[int, dict[str, Any]] = {}
    for _ in range(10 * vec.episode_limit + 10):
        actions = team.act(obs)
        next_obs, rewards, term, trunc = vec.step(actions)
        team.observe(obs, actions, rewards, term | trunc)
        obs = next_obs.copy()
        for ep in vec.pop_episodes():
            finished.setdefault(ep["env"], ep)
        if len(finished) == episodes:
            break
    eps = [finished[i] for i in sorted(finished)]
    return evaluation_result(task, team.variant, eps, seed=seed, greedy=greedy)


def evaluation_result(task: str, variant: str, episodes: list[dict[str, Any]], *, seed: int, greedy: bool) -> dict[str, Any]:
    """What `mate eval` reports of finished episodes (`VecEnv.pop_episodes` records), whoever
    played them (a bundle or a run's torch networks): the per-episode figures and their summary."""
    returns = np.array([sum(ep["agent_returns"]) for ep in episodes])
    return {
        "task": task,
        "variant": variant,
        "episodes": len(episodes),
        "seed": seed,
        "greedy": greedy,
        **summarise_returns(returns, seed),
        "returns": returns.tolist(),
        "lengths": [int(ep["length"]) for ep in episodes],
        "agent_returns": [list(ep["agent_returns"]) for ep in episodes],
        "variants": [int(ep["variant"]) for ep in episodes],
    }
