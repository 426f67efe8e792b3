"""A Stable-Baselines3 ``VecEnv`` of parameter-shared agents over :class:`mate.envs.VecEnv`.

SB3 trains one policy on a batch of single-agent envs. Here every agent of every instance is one
of them: ``num_envs`` = E·N rows, row ``e·N + i`` being agent ``i`` of instance ``e``, with
observation (D,), one discrete action, its own reward, and the done flag of its instance. One
policy acting for all rows is parameter sharing (independent learners with shared weights, the
usual way to run SB3's PPO/A2C on a cooperative task). When an instance's episode ends, its rows
are reset in the same step and their ``infos[row]["terminal_observation"]`` holds the last
observation (``"TimeLimit.truncated"`` says whether it was cut by the episode limit), as SB3's own
vector envs do; ``infos[row]["episode"]`` holds the instance's team return and length, so
``VecMonitor`` is not needed for episode statistics.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv as Sb3VecEnv

from mate.envs import VecEnv

__all__ = ["MateSb3VecEnv"]


class MateSb3VecEnv(Sb3VecEnv):
    """E instances of `task` as E·N parameter-shared SB3 envs (see the module doc)."""

    def __init__(self, task: str, num_envs: int = 8, seed: int | None = None):
        self.vec = VecEnv(task, num_envs, seed=seed)
        self.task = task
        self.n_agents = self.vec.n_agents
        info = self.vec.info
        obs_space = spaces.Box(info.obs_low, info.obs_high, shape=(self.vec.obs_dim,), dtype=np.float32)
        self.render_mode = "rgb_array"  # read by SB3's constructor through get_attr
        super().__init__(num_envs * self.n_agents, obs_space, spaces.Discrete(self.vec.n_actions))
        self._seed = seed
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(num_envs, dtype=np.float64)
        self._lengths = np.zeros(num_envs, dtype=np.int64)

    def reset(self) -> np.ndarray:
        seed = self._seeds[0] if any(s is not None for s in self._seeds) else self._seed
        self._reset_seeds()
        obs = self.vec.reset(seed=seed)
        self.vec.pop_episodes()
        self._returns[:] = 0
        self._lengths[:] = 0
        return obs.reshape(self.num_envs, -1).copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.vec.num_envs, self.n_agents)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs, rewards, terminated, truncated = self.vec.step(self._actions)
        self._actions = None
        self._returns += rewards.sum(axis=1)
        self._lengths += 1
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for e in np.flatnonzero(done):
            episode = {"r": float(self._returns[e]), "l": int(self._lengths[e])}
            for i in range(self.n_agents):
                infos[e * self.n_agents + i] = {
                    "terminal_observation": self.vec.final_obs[e, i].copy(),
                    "TimeLimit.truncated": bool(truncated[e] and not terminated[e]),
                    "episode": episode,
                }
            self._returns[e], self._lengths[e] = 0.0, 0
        if done.any():
            self.vec.pop_episodes()
        return (
            obs.reshape(self.num_envs, -1).copy(),
            rewards.reshape(-1).copy(),
            np.repeat(done, self.n_agents),
            infos,
        )

    def close(self) -> None:
        self.vec.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self.vec.render(e) for e in range(self.vec.num_envs)]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:  # noqa: ARG002 - SB3's signature
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:  # noqa: ARG002 - SB3's signature
        return [False for _ in self._indices(indices)]

    def _indices(self, indices: Any) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)
