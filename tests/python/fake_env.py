"""A tiny pure-Python stand-in for `mate.envs.VecEnv` with exactly its API.

Cooperative gridworld: two agents on a 5x5 grid must both stand on the goal cell. The goal is one
of two corners (the task "variant", sampled per episode). Reaching it together ends the episode
with +1 for every agent (termination); otherwise the episode is truncated after `episode_limit`
steps. Used by the training tests so they do not depend on the compiled Rust bindings.
"""

from __future__ import annotations

import copy
import pickle
from dataclasses import dataclass

import numpy as np

SIZE = 5
GOALS = np.array([[0, 0], [SIZE - 1, SIZE - 1]])
MOVES = np.array([[0, 0], [0, 1], [0, -1], [-1, 0], [1, 0]])


@dataclass
class TaskInfo:
    id: str
    family: str
    n_agents: int
    obs_dim: int
    n_actions: int
    episode_limit: int
    n_variants: int
    description: str


FAKE_TASK = TaskInfo("fake-grid-2ag", "fake", 2, 6, 5, 12, 2, "fake cooperative 5x5 grid, 2 agents")
FAKE_TASK_3AG = TaskInfo("fake-grid-3ag", "fake", 3, 6, 5, 12, 2, "fake cooperative 5x5 grid, 3 agents")
TASKS = {t.id: t for t in (FAKE_TASK, FAKE_TASK_3AG)}


def list_tasks() -> list[TaskInfo]:
    return list(TASKS.values())


class VecEnv:
    def __init__(self, task_id: str, num_envs: int, seed: int = 0):
        if task_id not in TASKS:
            raise ValueError(f"unknown task {task_id!r}")
        info = TASKS[task_id]
        self.task = info
        self.num_envs, self.n_agents = num_envs, info.n_agents
        self.obs_dim, self.n_actions, self.episode_limit = info.obs_dim, info.n_actions, info.episode_limit
        self._rngs = [np.random.default_rng(seed + i) for i in range(num_envs)]
        self._pos = np.zeros((num_envs, self.n_agents, 2), dtype=np.int64)
        self._variant = np.zeros(num_envs, dtype=np.int64)
        self._t = np.zeros(num_envs, dtype=np.int64)
        self._ret = np.zeros((num_envs, self.n_agents))
        self._obs = np.zeros((num_envs, self.n_agents, self.obs_dim), dtype=np.float32)
        self._rew = np.zeros((num_envs, self.n_agents), dtype=np.float32)
        self._term = np.zeros(num_envs, dtype=bool)
        self._trunc = np.zeros(num_envs, dtype=bool)
        self.final_obs = np.zeros_like(self._obs)
        self._episodes: list[dict] = []
        for e in range(num_envs):
            self._reset_env(e)

    def _reset_env(self, e: int) -> None:
        rng = self._rngs[e]
        self._variant[e] = rng.integers(len(GOALS))
        self._pos[e] = rng.integers(0, SIZE, size=(self.n_agents, 2))
        self._t[e] = 0
        self._ret[e] = 0.0

    def _write_obs(self, out: np.ndarray) -> None:
        goal = GOALS[self._variant]  # (E, 2)
        for i in range(self.n_agents):
            other = self._pos[:, (i + 1) % self.n_agents]
            out[:, i, 0:2] = self._pos[:, i] / (SIZE - 1)
            out[:, i, 2:4] = other / (SIZE - 1)
            out[:, i, 4:6] = goal / (SIZE - 1)

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self._rngs = [np.random.default_rng(seed + i) for i in range(self.num_envs)]
        for e in range(self.num_envs):
            self._reset_env(e)
        self._episodes.clear()
        self._write_obs(self._obs)
        return self._obs

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.int64)
        assert actions.shape == (self.num_envs, self.n_agents)
        self._pos = np.clip(self._pos + MOVES[actions], 0, SIZE - 1)
        self._t += 1
        goal = GOALS[self._variant]
        on_goal = (self._pos == goal[:, None, :]).all(-1)  # (E, N)
        self._term[:] = on_goal.all(-1)
        self._trunc[:] = (~self._term) & (self._t >= self.episode_limit)
        self._rew[:] = np.where(self._term[:, None], 1.0, 0.0) - 0.01 * (~on_goal)
        self._ret += self._rew
        self._write_obs(self._obs)
        done = self._term | self._trunc
        for e in np.flatnonzero(done):
            self.final_obs[e] = self._obs[e]
            self._episodes.append(
                {
                    "env": int(e),
                    "return": float(self._ret[e].sum()),
                    "agent_returns": [float(x) for x in self._ret[e]],
                    "length": int(self._t[e]),
                    "variant": int(self._variant[e]),
                }
            )
            self._reset_env(e)
        if done.any():
            self._write_obs(self._obs)
        return self._obs, self._rew, self._term, self._trunc

    def variant_indices(self) -> np.ndarray:
        return self._variant.copy()

    def pop_episodes(self) -> list[dict]:
        out, self._episodes = self._episodes, []
        return out

    def rng_state(self) -> bytes:
        return pickle.dumps([r.bit_generator.state for r in self._rngs])

    def set_rng_state(self, state: bytes) -> None:
        for r, s in zip(self._rngs, pickle.loads(state), strict=False):
            r.bit_generator.state = s

    def get_state(self) -> list[dict]:
        return [
            {
                "pos": self._pos[e].tolist(),
                "variant": int(self._variant[e]),
                "t": int(self._t[e]),
                "ret": self._ret[e].tolist(),
                "rng": copy.deepcopy(self._rngs[e].bit_generator.state),
            }
            for e in range(self.num_envs)
        ]

    def set_state(self, states: list[dict]) -> None:
        for e, s in enumerate(states):
            self._pos[e] = s["pos"]
            self._variant[e] = s["variant"]
            self._t[e] = s["t"]
            self._ret[e] = s["ret"]
            self._rngs[e].bit_generator.state = copy.deepcopy(s["rng"])
        self._write_obs(self._obs)


class FakeEnvs:
    """Module-like object with `list_tasks` and `VecEnv`, passed to `train(env_module=...)`."""

    list_tasks = staticmethod(list_tasks)
    VecEnv = VecEnv


def ensure_mate_importable() -> None:
    """Make `mate.<training modules>` importable before `mate._core` is built.

    `mate/__init__.py` imports the compiled module; when that is missing, register a bare package
    for `python/mate` so the pure-Python training modules still import.
    """
    import importlib
    import sys
    import types
    from pathlib import Path

    try:
        importlib.import_module("mate")
        return
    except ImportError:
        for name in [m for m in sys.modules if m == "mate" or m.startswith("mate.")]:
            del sys.modules[name]
    pkg = types.ModuleType("mate")
    pkg.__path__ = [str(Path(__file__).resolve().parents[2] / "python" / "mate")]
    sys.modules["mate"] = pkg


class _Interrupting:
    """A VecEnv wrapper that sends this process SIGINT twice once it has stepped `at` env steps:
    the first signal asks the run to stop, the second stops it at once (KeyboardInterrupt from the
    handler, as an impatient Ctrl-C or a kill would), so the run ends without a new checkpoint."""

    def __init__(self, inner, at: int):
        self._inner, self._at, self._steps = inner, at, 0

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def step(self, actions):
        out = self._inner.step(actions)
        self._steps += self._inner.num_envs
        if self._steps >= self._at:
            import os
            import signal

            self._at = float("inf")
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)
        return out


def interrupted_at(env_module, env_steps: int):
    """An env module like `env_module` whose first VecEnv (the training envs) is killed by two real
    SIGINTs after `env_steps` env steps (see `_Interrupting`). Evaluation envs are left alone."""

    class Module:
        list_tasks = staticmethod(env_module.list_tasks)
        made = 0

        @classmethod
        def VecEnv(cls, *args, **kwargs):  # noqa: N802 - the env module's class name
            inner = env_module.VecEnv(*args, **kwargs)
            cls.made += 1
            return _Interrupting(inner, env_steps) if cls.made == 1 else inner

    for name in ("task_info", "make"):
        if hasattr(env_module, name):
            setattr(Module, name, staticmethod(getattr(env_module, name)))
    return Module


def short_maa2c_run(run_dir):
    """Train one short MAA2C run (200 steps, seed 1) on the fake env into `run_dir`; returns it."""
    from mate.config.train import make_config
    from mate.training.loop import train

    cfg = make_config("fake-grid-2ag", "maa2c", total_steps=200, seed=1, eval_episodes=1, tensorboard=False)
    train(cfg, run_dir, env_module=FakeEnvs)
    return run_dir
