"""A Gymnasium ``VectorEnv`` over :class:`mate.envs.VecEnv`.

One vector env of ``num_envs`` instances of a task; each instance is a whole team:

- ``single_observation_space``: ``Box`` of shape (N, D) (the joint observation, agent axis first);
  ``observation_space``: (E, N, D).
- ``single_action_space``: ``MultiDiscrete([K] * N)``; ``action_space``: (E, N).
- reward: (E,) float32, the team reward (the sum over agents, what the paper's returns count);
  ``infos["agent_rewards"]`` (E, N) has each agent's.
- terminations / truncations: (E,) bool.
- autoreset: ``AutoresetMode.SAME_STEP`` by default (``metadata["autoreset_mode"]``): an instance
  whose episode ends is reset inside the same step, its observation row is the next episode's
  first; ``infos["final_obs"]`` (E, N, D) holds the last observation of the episode that ended in
  the rows where ``infos["_final_obs"]`` is true (bootstrap truncated episodes from it). With
  ``autoreset_mode=AutoresetMode.DISABLED`` an ended instance keeps its final observation until
  ``reset(options={"reset_mask": mask})`` resets the masked instances. In both modes
  ``infos["team_episode"]`` holds the finished episodes' team return and length in the rows
  where ``infos["_team_episode"]`` is true (Gymnasium's ``RecordEpisodeStatistics`` counts for
  ``NEXT_STEP`` envs: under ``SAME_STEP`` its lengths are one short, read these instead). ``NEXT_STEP`` is not offered: it would need to skip stepping
  single instances, which the native batch does not do (so Gymnasium's ``NormalizeObservation``,
  which accepts only ``NEXT_STEP``, does not wrap it; reward, statistics and action wrappers do).

Arrays returned are copies: they stay valid after the next step (the native buffers do not).
Register the tasks with :func:`register` to create them with ``gymnasium.make_vec("mate/<task>")``.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode

from mate.envs import VecEnv, list_tasks

__all__ = ["MateVectorEnv", "register"]


class MateVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` instances of task ``task`` as one Gymnasium vector env (see the module doc)."""

    def __init__(
        self,
        task: str,
        num_envs: int = 8,
        seed: int | None = None,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode = AutoresetMode.SAME_STEP,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if autoreset_mode not in (AutoresetMode.SAME_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"autoreset_mode must be AutoresetMode.SAME_STEP or DISABLED, got {autoreset_mode!r}")
        self.metadata = {"autoreset_mode": autoreset_mode, "render_modes": ["rgb_array"]}
        self.vec = VecEnv(task, num_envs, seed=seed, autoreset=autoreset_mode == AutoresetMode.SAME_STEP)
        self.task = task
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space = self.vec.single_observation_space
        self.observation_space = self.vec.observation_space
        self.single_action_space = self.vec.single_action_space
        self.action_space = self.vec.action_space
        self._returns = np.zeros(num_envs, dtype=np.float64)
        self._lengths = np.zeros(num_envs, dtype=np.int64)

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every instance; `seed`: one int (instance i draws from stream i of it)."""
        if isinstance(seed, list):
            if len(set(seed)) != 1:
                raise ValueError("MateVectorEnv seeds its instances from one seed (instance i draws stream i): pass an int")
            seed = seed[0]
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"MateVectorEnv.reset takes only the option reset_mask, got {sorted(options)}")
        if mask is not None:
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},), got shape {mask.shape}")
            if seed is not None:
                raise ValueError("reset with a reset_mask takes no seed: the instances continue their own streams")
            for i in np.flatnonzero(mask):
                self.vec.reset_env(int(i))
            self.vec.pop_episodes()
            self._returns[mask] = 0
            self._lengths[mask] = 0
            return self.vec.obs.copy(), {}
        obs = self.vec.reset(seed=seed)
        self.vec.pop_episodes()
        self._returns[:] = 0
        self._lengths[:] = 0
        return obs.copy(), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, rewards, terminated, truncated = self.vec.step(np.asarray(actions))
        team = rewards.sum(axis=1, dtype=np.float32)
        self._returns += team
        self._lengths += 1
        done = terminated | truncated
        infos: dict[str, Any] = {"agent_rewards": rewards.copy()}
        if done.any():
            if self.vec.autoreset:
                infos["final_obs"] = np.where(done[:, None, None], self.vec.final_obs, 0.0).astype(np.float32)
                infos["_final_obs"] = done.copy()
            infos["team_episode"] = {"r": np.where(done, self._returns, 0.0), "l": np.where(done, self._lengths, 0)}
            infos["_team_episode"] = done.copy()
            self._returns[done] = 0
            self._lengths[done] = 0
            self.vec.pop_episodes()
        return obs.copy(), team, terminated.copy(), truncated.copy(), infos

    def render(self) -> tuple[Any, ...] | None:  # Gymnasium: one (H, W, 3) uint8 frame per instance
        if self.render_mode != "rgb_array":
            return None
        return tuple(self.vec.render(i) for i in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:  # noqa: ARG002 - Gymnasium's signature
        self.vec.close()


def register(prefix: str = "mate") -> list[str]:
    """Register every task as ``<prefix>/<task>`` for ``gymnasium.make_vec(id, num_envs=E,
    vectorization_mode="vector_entry_point")``; returns the ids."""
    ids = []
    for info in list_tasks():
        env_id = f"{prefix}/{info.id}"
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, vector_entry_point=_entry(info.id))
        ids.append(env_id)
    return ids


def _entry(task: str) -> Any:
    def make(num_envs: int = 8, **kwargs: Any) -> MateVectorEnv:
        if "autoreset_mode" in kwargs and isinstance(kwargs["autoreset_mode"], str):
            kwargs["autoreset_mode"] = AutoresetMode(kwargs["autoreset_mode"])
        return MateVectorEnv(task, num_envs, **kwargs)

    return make
