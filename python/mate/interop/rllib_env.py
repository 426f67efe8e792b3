"""RLlib (new API stack) over the Rust environments: the multi-agent path, batched, and the
batched single-agent path that RLlib supports out of the box.

What RLlib 2.60 allows decides the layout:

- **Multi-agent** (``MultiAgentEnvRunner``, ``ray/rllib/env/multi_agent_env_runner.py``): its
  ``make_env`` always builds the env with ``ray.rllib.env.vector.registration.make_vec``, a
  ``SyncVectorMultiAgentEnv`` (``ray/rllib/env/vector/sync_vector_multi_agent_env.py``) of
  ``num_envs_per_env_runner`` separate ``MultiAgentEnv`` objects stepped one after the other in
  Python; ``"sync"`` is the only ``gym_env_vectorize_mode`` it implements and the config has no
  place for a vector env of one's own. :class:`MateMultiAgentEnv` is one native instance as a
  ``MultiAgentEnv`` for that stock runner. :class:`MateMultiAgentEnvRunner` (pass it as
  ``config.env_runners(env_runner_cls=...)``) is the stock runner with only ``make_env``
  replaced: it builds one :class:`MateVectorMultiAgentEnv`, a ``VecEnv`` of E instances stepped in
  one native call behind the ``VectorMultiAgentEnv`` interface
  (``ray/rllib/env/vector/vector_multi_agent_env.py``) that the runner's sampling loop steps.
  :func:`multi_agent_config` sets either up, with one shared policy or one per agent.
- **Single-agent, batched** (``SingleAgentEnvRunner``, ``ray/rllib/env/single_agent_env_runner.py``):
  with ``gym_env_vectorize_mode="vector_entry_point"`` the runner calls the env class once for a
  whole Gymnasium ``VectorEnv`` (the documented mode). :class:`MateTeamVectorEnv` makes each
  instance's team one agent (joint observation, ``MultiDiscrete`` joint action, team reward):
  one policy over the team, not a multi-agent algorithm. :func:`team_config` sets it up.

The multi-agent classes speak RLlib's dicts: agents ``agent_0 .. agent_{N-1}`` (the PettingZoo
adapter's names), each with its own ``Box((D,))`` observation and ``Discrete(K)`` action space,
per-agent rewards, and ``"__all__"`` in ``terminateds`` / ``truncateds`` (every agent of an
instance ends together).

**Autoreset.** Both runners expect ``"next_step"`` autoreset (``SyncVectorMultiAgentEnv``'s, and
Gymnasium's ``NEXT_STEP``): the step that ends an instance's episode returns its last observation
with the end flags; the next step does not step it (its action is ignored; the multi-agent runner
sends ``{}``) and returns the first observation of its next episode (rewards 0, flags false). The
native batch resets an ended instance inside the step that ends it (``VecEnv`` autoreset) and
always steps every instance, so the batched classes return the kept final observation
(``VecEnv.final_obs``) on the ending step, and on the next one: when every instance is starting a
new episode, they do not step the batch at all (the first observations are already there); when
only some are, they step the batch and put those instances back to their state before the step
(``VecEnv.get_state`` / ``set_state`` of the whole batch, about 13 µs per instance each way).
Episodes of equal length end together, so that case costs one step per group of instances whose
episodes are out of phase. For the same seed and actions, the observations and rewards are those
of a ``VecEnv``, with one extra step (the reset one) after every episode end.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from ray.rllib.callbacks.utils import make_callback
from ray.rllib.env.env_context import EnvContext
from ray.rllib.env.multi_agent_env import MultiAgentEnv
from ray.rllib.env.multi_agent_env_runner import MultiAgentEnvRunner
from ray.rllib.env.vector.vector_multi_agent_env import VectorMultiAgentEnv
from ray.rllib.utils.pre_checks.env import check_multiagent_environments

from mate.envs import MateParallelEnv, VecEnv, task_info

_Dict = dict[Any, Any]
"""One agent-keyed dict (RLlib's ``MultiAgentDict``; keys typed Any, RLlib's are ``Hashable | str``)."""

__all__ = [
    "MateMultiAgentEnv",
    "MateVectorMultiAgentEnv",
    "MateMultiAgentEnvRunner",
    "MateTeamVectorEnv",
    "multi_agent_config",
    "team_config",
]


def _agent_spaces(task: str) -> tuple[list[Any], dict[Any, spaces.Space[Any]], dict[Any, spaces.Space[Any]]]:
    """Agent ids and their spaces (keys typed Any: RLlib annotates agent ids as Hashable | str)."""
    info = task_info(task)
    agents = [f"agent_{i}" for i in range(info.n_agents)]
    box: spaces.Space[Any] = spaces.Box(info.obs_low, info.obs_high, shape=(info.obs_dim,), dtype=np.float32)
    act: dict[Any, spaces.Space[Any]] = {a: spaces.Discrete(info.n_actions) for a in agents}
    return agents, dict.fromkeys(agents, box), act


def _task_of(config: Any) -> tuple[str, int | None]:
    config = dict(config or {})
    if "task" not in config:
        raise ValueError("the env_config must name the task: env_config={'task': 'lbf-8x8-2p-2f'} (optional: 'seed')")
    unknown = sorted(set(config) - {"task", "seed", "num_envs"})
    if unknown:
        raise ValueError(f"the env_config takes 'task' and 'seed' only, got {unknown}")
    return str(config["task"]), config.get("seed")


class MateMultiAgentEnv(MultiAgentEnv):
    """One native instance of ``config["task"]`` as an RLlib ``MultiAgentEnv`` (see the module
    doc). ``config``: RLlib's ``env_config`` (an ``EnvContext``), ``{"task": id}``, optionally
    ``"seed"`` for the constructor; RLlib's stock runner makes every copy from the same
    ``env_config``, so seed the copies with ``config.debugging(seed=...)`` instead (the runner
    resets copy ``i`` with ``seed + i``)."""

    def __init__(self, config: dict[str, Any] | None = None):
        task, seed = _task_of(config)
        self.par_env = MateParallelEnv(task, seed=seed, render_mode="rgb_array")
        self.task = task
        agents, obs_spaces, act_spaces = _agent_spaces(task)
        self.possible_agents = agents
        self.agents = list(agents)
        self.observation_spaces = obs_spaces
        self.action_spaces = act_spaces
        super().__init__()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[_Dict, _Dict]:
        obs, infos = self.par_env.reset(seed=seed, options=options)
        self.agents = list(self.possible_agents)
        return obs, infos

    def step(self, action_dict: _Dict) -> tuple[_Dict, _Dict, _Dict, _Dict, _Dict]:  # type: ignore[override]  # RLlib's own signature (gymnasium's Env.step returns one agent's tuple)
        obs, rewards, terminated, truncated, infos = self.par_env.step(action_dict)
        terminated["__all__"] = any(terminated.values())
        truncated["__all__"] = any(truncated.values())
        self.agents = list(self.par_env.agents)
        return obs, rewards, terminated, truncated, infos

    def render(self) -> Any:
        return self.par_env.render()

    def close(self) -> None:
        self.par_env.close()


class _Instance(MultiAgentEnv):
    """Instance ``index`` of a :class:`MateVectorMultiAgentEnv` as RLlib's runner reads its
    ``envs[i]``: the agents and their spaces. Step the vector env, not this."""

    def __init__(self, vector: MateVectorMultiAgentEnv, index: int):
        self.index = index
        self.task = vector.task
        self.possible_agents = list(vector.agents)
        self.agents = list(vector.agents)
        self.observation_spaces = dict[Any, spaces.Space[Any]](vector.single_observation_spaces or {})
        self.action_spaces = dict[Any, spaces.Space[Any]](vector.single_action_spaces or {})
        super().__init__()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:  # noqa: ARG002
        raise NotImplementedError("an instance of MateVectorMultiAgentEnv steps with the whole batch: reset the vector env")

    def step(self, action_dict: _Dict) -> Any:  # noqa: ARG002
        raise NotImplementedError("an instance of MateVectorMultiAgentEnv steps with the whole batch: step the vector env")


class _NextStepBatch:
    """A :class:`~mate.envs.VecEnv` with the ``"next_step"`` autoreset RLlib's runners expect
    (see the module doc): arrays in, arrays out, copies."""

    def __init__(self, task: str, num_envs: int, seed: int | None):
        self.vec = VecEnv(task, num_envs, seed=seed)
        self.starting = np.zeros(num_envs, dtype=bool)  # ended in the last step: start their next episode now
        self.juggled_steps = 0
        """Steps that put some instances back (the get_state / set_state case), for benchmarks."""

    def reset(self, seed: int | None) -> np.ndarray:
        obs = self.vec.reset(seed=seed).copy()
        self.vec.pop_episodes()
        self.starting[:] = False
        return obs

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        vec, starting = self.vec, self.starting
        e = vec.num_envs
        if starting.all():  # every instance starts a new episode: its first observation is there
            obs = vec.obs.copy()
            rewards = np.zeros((e, vec.n_agents), dtype=np.float32)
            terminated, truncated = np.zeros(e, dtype=bool), np.zeros(e, dtype=bool)
        elif starting.any():  # step the batch, then put the starting instances back
            self.juggled_steps += 1
            before = vec.get_state()
            _, rewards, terminated, truncated = vec.step(actions)
            after = vec.get_state()
            for i in np.flatnonzero(starting):
                after[i] = before[i]
            vec.set_state(after)  # rewrites vec.obs from the states
            obs, rewards = vec.obs.copy(), rewards.copy()
            rewards[starting] = 0
            terminated, truncated = terminated & ~starting, truncated & ~starting
        else:
            obs, rewards, terminated, truncated = vec.step(actions)
            obs, rewards, terminated, truncated = obs.copy(), rewards.copy(), terminated.copy(), truncated.copy()
        done = terminated | truncated
        if done.any():
            obs[done] = vec.final_obs[done]  # the last observation now, the next episode's first at the next step
            vec.pop_episodes()
        self.starting = done
        return obs, rewards, terminated, truncated


class MateVectorMultiAgentEnv(VectorMultiAgentEnv):
    """``num_envs`` instances of ``task`` in one :class:`~mate.envs.VecEnv`, as RLlib's
    ``VectorMultiAgentEnv``: ``step`` takes one action dict per instance and returns one dict per
    instance of observations, rewards, terminateds, truncateds (with ``"__all__"``) and infos;
    ``"next_step"`` autoreset (see the module doc)."""

    def __init__(self, task: str, num_envs: int = 8, seed: int | None = None):
        super().__init__()
        self.batch = _NextStepBatch(task, num_envs, seed)
        self.vec = self.batch.vec
        self.task = task
        self.num_envs = num_envs
        self.agents, self.single_observation_spaces, self.single_action_spaces = _agent_spaces(task)
        self.single_observation_space = spaces.Dict(self.single_observation_spaces)
        self.single_action_space = spaces.Dict(self.single_action_spaces)
        self.metadata = {"autoreset_mode": "next_step", "render_modes": ["rgb_array"]}
        self.envs = [_Instance(self, i) for i in range(num_envs)]
        self._actions = np.zeros((num_envs, self.vec.n_agents), dtype=np.int64)
        self._index = {a: j for j, a in enumerate(self.agents)}

    def reset(  # type: ignore[override]  # RLlib's base annotates a bare TypeVar; the runner reads lists of dicts
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[list[_Dict], list[_Dict]]:
        """Reset every instance; ``seed``: one int (instance i draws stream i of it)."""
        if options:
            raise ValueError(f"MateVectorMultiAgentEnv.reset takes no options, got {sorted(options)}")
        super().reset(seed=seed)
        return self._obs_dicts(self.batch.reset(seed)), [{} for _ in range(self.num_envs)]

    def step(self, actions: list[_Dict]) -> tuple[list[_Dict], ...]:  # type: ignore[override]  # as reset
        """One action dict per instance (``{}`` for an instance starting its next episode)."""
        if len(actions) != self.num_envs:
            raise ValueError(f"step takes one action dict per instance ({self.num_envs}), got {len(actions)}")
        acts, index = self._actions, self._index
        acts[:] = 0
        for i, d in enumerate(actions):
            for a, v in d.items():
                acts[i, index[a]] = v
        obs, rewards, terminated, truncated = self.batch.step(acts)
        agents = self.agents
        rew_d = [dict(zip(agents, row, strict=True)) for row in rewards.tolist()]
        term_d, trunc_d = [], []
        for te, tr in zip(terminated.tolist(), truncated.tolist(), strict=True):
            t = dict.fromkeys(agents, te)
            t["__all__"] = te
            term_d.append(t)
            u = dict.fromkeys(agents, tr)
            u["__all__"] = tr
            trunc_d.append(u)
        return self._obs_dicts(obs), rew_d, term_d, trunc_d, [{} for _ in range(self.num_envs)]

    def _obs_dicts(self, obs: np.ndarray) -> list[_Dict]:
        agents = self.agents
        return [dict(zip(agents, row, strict=True)) for row in obs]

    def render(self) -> tuple[Any, ...] | None:  # one (H, W, 3) uint8 frame per instance
        return tuple(self.vec.render(i) for i in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:  # noqa: ARG002 - RLlib's signature
        self.vec.close()


class MateTeamVectorEnv(gymnasium.vector.VectorEnv):
    """The batched path of RLlib's single-agent ``SingleAgentEnvRunner``: ``num_envs`` instances
    of ``task`` as a Gymnasium ``VectorEnv`` in which each instance's team is one agent. The
    observation is the joint one, flat (``Box((N·D,))``, agent ``i`` at ``[i·D, (i+1)·D)``: RLlib's
    default encoders take 1-D boxes), the action ``MultiDiscrete([K] * N)``, the reward the team
    reward (the sum over agents; ``infos["agent_rewards"]`` has each agent's); ``NEXT_STEP``
    autoreset, what the runner expects (see the module doc). Create it through
    :func:`team_config` (``gym_env_vectorize_mode="vector_entry_point"``: RLlib then calls the
    class with its ``env_config``, ``{"task": id, "seed": int}`` plus ``num_envs``), or directly
    as ``MateTeamVectorEnv(task, num_envs, seed)``."""

    def __init__(self, task: str | Mapping[str, Any], num_envs: int = 8, seed: int | None = None):
        if isinstance(task, Mapping):  # RLlib's env_config
            num_envs = int(task.get("num_envs", num_envs))
            task, seed = _task_of(task)
        self.batch = _NextStepBatch(task, num_envs, seed)
        self.vec = self.batch.vec
        self.task = task
        self.num_envs = num_envs
        self.metadata = {"autoreset_mode": gymnasium.vector.AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"]}
        self.render_mode = None
        info, n = self.vec.info, self.vec.n_agents
        self.single_observation_space = spaces.Box(info.obs_low, info.obs_high, shape=(n * info.obs_dim,), dtype=np.float32)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.single_action_space = spaces.MultiDiscrete(np.full(n, info.n_actions, dtype=np.int64))
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every instance; ``seed``: one int (instance i draws stream i of it)."""
        if isinstance(seed, list):
            if len(set(seed)) != 1:
                raise ValueError("MateTeamVectorEnv seeds its instances from one seed (instance i draws stream i): pass an int")
            seed = seed[0]
        if options:
            raise ValueError(f"MateTeamVectorEnv.reset takes no options, got {sorted(options)}")
        return self.batch.reset(seed).reshape(self.num_envs, -1), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, rewards, terminated, truncated = self.batch.step(np.asarray(actions, dtype=np.int64).reshape(self.num_envs, -1))
        team = rewards.sum(axis=1, dtype=np.float32)
        return obs.reshape(self.num_envs, -1), team, terminated, truncated, {"agent_rewards": rewards}

    def render(self) -> tuple[Any, ...] | None:  # one (H, W, 3) uint8 frame per instance
        return tuple(self.vec.render(i) for i in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:  # noqa: ARG002 - Gymnasium's signature
        self.vec.close()


class MateMultiAgentEnvRunner(MultiAgentEnvRunner):
    """RLlib's ``MultiAgentEnvRunner`` stepping one :class:`MateVectorMultiAgentEnv` of
    ``config.num_envs_per_env_runner`` instances instead of as many separate envs. Use with
    ``config.environment(MateMultiAgentEnv, env_config={"task": ...})`` and
    ``config.env_runners(env_runner_cls=MateMultiAgentEnvRunner)``; RLlib's env checker
    (unless ``disable_env_checking``) runs on one :class:`MateMultiAgentEnv` of the task."""

    def make_env(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
        env_ctx = self.config.env_config
        if not isinstance(env_ctx, EnvContext):
            env_ctx = EnvContext(env_ctx, worker_index=self.worker_index, num_workers=self.config.num_env_runners)
        if self.config.env not in (None, MateMultiAgentEnv):
            raise ValueError(
                f"MateMultiAgentEnvRunner builds MateVectorMultiAgentEnv: set config.environment(MateMultiAgentEnv, ...), got {self.config.env!r}"
            )
        task, seed = _task_of(env_ctx)
        if not self.config.disable_env_checking:
            check_env = MateMultiAgentEnv(env_ctx)
            check_multiagent_environments(check_env)
            check_env.close()
        self.env = MateVectorMultiAgentEnv(task, self.config.num_envs_per_env_runner, seed=seed)
        self.num_envs = self.env.num_envs
        self._needs_initial_reset = True
        make_callback(
            "on_environment_created",
            callbacks_objects=self._callbacks,
            callbacks_functions=self.config.callbacks_on_environment_created,
            kwargs={"env_runner": self, "metrics_logger": self.metrics, "env": self.env.unwrapped, "env_context": env_ctx},
        )


def multi_agent_config(
    config: Any, task: str, num_envs: int = 8, batched: bool = True, shared_policy: bool = True, seed: int | None = None
) -> Any:
    """``config`` (an RLlib ``AlgorithmConfig``, e.g. ``PPOConfig()``) set up for ``task``: the
    env, ``num_envs`` instances per EnvRunner (in one ``VecEnv`` when ``batched``, else RLlib's
    own ``SyncVectorMultiAgentEnv`` of :class:`MateMultiAgentEnv`), and one shared policy
    (``"shared"``) or one per agent (named as the agents). ``seed`` is RLlib's
    (``config.debugging(seed=...)``: EnvRunner ``w`` resets its envs with ``seed + w``, and seeds
    torch and numpy)."""
    config = config.environment(MateMultiAgentEnv, env_config={"task": task})
    if seed is not None:
        config = config.debugging(seed=seed)
    runner: Any = MateMultiAgentEnvRunner if batched else MultiAgentEnvRunner
    config = config.env_runners(num_envs_per_env_runner=num_envs, env_runner_cls=runner)
    agents = [f"agent_{i}" for i in range(task_info(task).n_agents)]
    if shared_policy:
        return config.multi_agent(policies={"shared"}, policy_mapping_fn=_shared)
    return config.multi_agent(policies=set(agents), policy_mapping_fn=_own)


def team_config(config: Any, task: str, num_envs: int = 8, seed: int | None = None) -> Any:
    """``config`` (an RLlib ``AlgorithmConfig``, e.g. ``PPOConfig()``) set up for ``task`` as
    one agent per team: RLlib's ``SingleAgentEnvRunner`` steps one :class:`MateTeamVectorEnv` of
    ``num_envs`` instances (``gym_env_vectorize_mode="vector_entry_point"``), one policy with a
    ``MultiDiscrete`` action over the joint observation. ``seed``: as in :func:`multi_agent_config`."""
    config = config.environment(MateTeamVectorEnv, env_config={"task": task})
    if seed is not None:
        config = config.debugging(seed=seed)
    return config.env_runners(num_envs_per_env_runner=num_envs, gym_env_vectorize_mode="vector_entry_point")


def _shared(agent_id: str, episode: Any, **kwargs: Any) -> str:  # noqa: ARG001 - RLlib's signature
    return "shared"


def _own(agent_id: str, episode: Any, **kwargs: Any) -> str:  # noqa: ARG001 - RLlib's signature
    return agent_id
