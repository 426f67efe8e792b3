"""Python adapters over the Rust environments: PettingZoo ``ParallelEnv`` and a vector env.

No game rules live here: every rule, task definition and observation comes from ``mate._core``
(the ``mate-envs`` crate). This module only reshapes: dicts keyed by agent name for PettingZoo,
and preallocated numpy buffers for the batched :class:`VecEnv`.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from os import PathLike
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mate import _core
from mate.errors import ConfigError, InvalidActionError, StateError, UnknownTaskError

__all__ = [
    "TaskInfo",
    "list_tasks",
    "task_info",
    "find_task",
    "register_task_file",
    "register_tasks",
    "register_task_definition",
    "make",
    "MateParallelEnv",
    "VecEnv",
    "MAX_NUM_ENVS",
    "save_gif",
]

MAX_NUM_ENVS: int = _core.MAX_NUM_ENVS
"""The most instances one :class:`VecEnv` may hold (the limit lives in the Rust crate)."""


@dataclass(frozen=True)
class TaskInfo:
    """What a registered task is: its sizes and its variants."""

    id: str
    """Stable task id, e.g. ``rware-tiny-2ag``."""
    family: str
    """``rware``, ``lbf``, ``bpush`` or ``mpe``."""
    description: str
    """One line for people."""
    n_agents: int
    """Number of agents N."""
    obs_dim: int
    """Observation length D per agent."""
    n_actions: int
    """Discrete actions per agent."""
    episode_limit: int
    """Maximum steps per episode."""
    variants: tuple[str, ...]
    """Variant labels in index order (layouts, column heights...)."""
    variant_configs: tuple[dict[str, Any], ...]
    """The full environment configuration of each variant."""
    source: str
    """``builtin`` or the task file it came from."""
    obs_low: float
    """Lower bound of every observation value."""
    obs_high: float
    """Upper bound of every observation value."""
    definition: str | None = None
    """A task of a task file: its definition as JSON task-file text of this one task (what
    :func:`register_tasks` takes with ``format="json"``); ``mate export`` copies it into the
    bundle, so a bundle of a custom task plays without the file. None for built-in tasks."""

    @property
    def n_variants(self) -> int:
        """Number of variants."""
        return len(self.variants)

    @classmethod
    def _from_core(cls, d: dict[str, Any]) -> TaskInfo:
        return cls(
            id=d["id"],
            family=d["family"],
            description=d["description"],
            n_agents=d["n_agents"],
            obs_dim=d["obs_dim"],
            n_actions=d["n_actions"],
            episode_limit=d["episode_limit"],
            variants=tuple(d["variants"]),
            variant_configs=tuple(d["variant_configs"]),
            source=d["source"],
            obs_low=d["obs_low"],
            obs_high=d["obs_high"],
            definition=d.get("definition"),
        )


def _check_index(name: str, value: int | None, bound: int) -> None:
    """Reject non-integers and values outside ``0..bound`` with a ConfigError (None passes)."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    if not 0 <= int(value) < bound:
        raise ConfigError(f"{name} must be in 0..{bound - 1}, got {value}")


def list_tasks() -> list[TaskInfo]:
    """Every registered task (built-in and from task files), sorted by id."""
    return [TaskInfo._from_core(d) for d in _core.list_tasks()]


def task_info(task_id: str) -> TaskInfo:
    """One task; raises :class:`~mate.errors.UnknownTaskError` listing the valid ids."""
    return TaskInfo._from_core(_core.task_info(task_id))


def find_task(task_id: str) -> TaskInfo | None:
    """The registered task ``task_id``, or None when no task of that id is registered."""
    try:
        return task_info(task_id)
    except UnknownTaskError:
        return None


def register_task_file(path: str | PathLike[str]) -> list[str]:
    """Register the tasks of a ``.toml`` or ``.json`` task file (all or none); returns their ids."""
    return _core.register_task_file(str(path))


def register_tasks(text: str, format: str = "toml") -> list[str]:  # noqa: A002
    """Register tasks from task-file text (``format`` is ``"toml"`` or ``"json"``)."""
    return _core.register_tasks(text, format)


def register_task_definition(definition: str, source: str = "<definition>") -> str:
    """Register the one task of a definition (:attr:`TaskInfo.definition`, or a bundle's
    ``task_definition`` as JSON text) unless the same task is registered already; returns its id.
    A registered task of that id with other variants is a :class:`~mate.errors.TaskFileError`."""
    return _core.register_task_definition(definition, source)


def save_gif(path: str | PathLike[str], frames: list[np.ndarray], delay_cs: int = 10) -> None:
    """Write (H, W, 3) uint8 frames as a looping GIF (encoded in Rust). ``path`` is a ``str`` or
    an ``os.PathLike`` (anything else, ``None`` included, is a ConfigError, not a file named "None")."""
    _core.save_gif(path, [np.ascontiguousarray(f, dtype=np.uint8) for f in frames], delay_cs)


def make(
    task_id: str,
    seed: int | None = None,
    render_mode: str | None = None,
    variant: int | None = None,
    max_cycles: int | None = None,
) -> MateParallelEnv:
    """A PettingZoo ``ParallelEnv`` for ``task_id``.

    ``seed`` fixes the instance's generator (``reset(seed=...)`` re-seeds it); ``variant`` pins
    every episode to one variant instead of drawing one uniformly; ``render_mode`` is
    ``"rgb_array"``, ``"ansi"``, ``"human"`` or None (see :class:`MateParallelEnv`);
    ``max_cycles`` (PettingZoo's name for an episode limit) truncates every episode after
    min(``max_cycles``, the task's ``episode_limit``) steps.
    """
    return MateParallelEnv(task_id, seed=seed, render_mode=render_mode, variant=variant, max_cycles=max_cycles)


class MateParallelEnv(ParallelEnv):
    """A task as a PettingZoo parallel environment with Gymnasium spaces.

    Agents are named ``agent_0 .. agent_{N-1}``. Rewards are the reference's (float). When an
    episode ends (terminated or truncated), ``agents`` becomes empty until ``reset``.

    **Global state.** :meth:`state` is the joint observation that the centralised critics use:
    the N agents' observations concatenated in agent order (``agent_0`` first), float32 of length
    ``N * obs_dim``; ``state_space`` is the matching Box. It carries no information beyond the
    observations (the environments have no separate global view).

    **Copies.** The env pickles and deep-copies with its full state, the native generator
    included, so a copy continues exactly as the original would (SuperSuit and multiprocessing
    vector envs rely on this). ``copy.copy`` makes the same independent copy: a shallow copy would
    share the native env, and stepping one would step the other.

    **Rendering.** ``render()`` returns an (H, W, 3) uint8 frame under ``render_mode="rgb_array"``
    and the text picture under ``"ansi"``. ``"human"`` shows the frame in a window (pygame, the
    ``render`` extra; opened at the first ``render()``, closed by ``close()``, paced at
    ``metadata["render_fps"]``) and returns None. Where no window can open (Linux without
    ``DISPLAY`` or ``WAYLAND_DISPLAY``, e.g. over SSH or in CI) ``make(..., render_mode="human")``
    is a ConfigError saying so; ``SDL_VIDEODRIVER=dummy`` draws into an off-screen window instead.
    For a video, write the ``rgb_array`` frames as a GIF (:func:`save_gif`). A copy of the env
    opens its own window when it renders.

    **Episode limit.** ``max_cycles`` (a positive integer; default the task's ``episode_limit``)
    truncates every episode after min(``max_cycles``, ``episode_limit``) steps: that step reports
    ``truncated`` for every agent (unless the episode terminated), and the instance is then an
    ended episode, in its state too, as at the task's own limit. The limit of the Rust task
    itself cannot be raised from here; a longer episode needs a task with a larger limit (a task
    file, ``max_steps``).
    """

    RENDER_MODES = ("rgb_array", "ansi", "human")
    RENDER_FPS = 10
    metadata = {"render_modes": list(RENDER_MODES), "name": "mate_v0", "is_parallelizable": True, "render_fps": RENDER_FPS}

    def __init__(
        self,
        task_id: str,
        seed: int | None = None,
        render_mode: str | None = None,
        variant: int | None = None,
        max_cycles: int | None = None,
    ):
        if render_mode not in (None, *self.RENDER_MODES):
            raise ConfigError(f"render_mode {render_mode!r} is not supported; use 'rgb_array', 'ansi', 'human' or None")
        if max_cycles is not None and (isinstance(max_cycles, bool) or not isinstance(max_cycles, int | np.integer) or max_cycles < 1):
            raise ConfigError(f"max_cycles must be a positive integer (steps per episode), got {max_cycles!r}")
        self.info = task_info(task_id)
        self.max_cycles = self.info.episode_limit if max_cycles is None else int(max_cycles)
        """The episode limit asked for; episodes end after min(max_cycles, info.episode_limit) steps."""
        self._cut = min(self.max_cycles, self.info.episode_limit)
        _check_index("seed", seed, 2**64)
        _check_index("variant", variant, self.info.n_variants)
        self.task_id = task_id
        self.render_mode = render_mode
        self._window = _Window(f"mate: {task_id}", self.RENDER_FPS) if render_mode == "human" else None
        self._env = _core.Env(task_id, seed, variant)
        self.possible_agents = [f"agent_{i}" for i in range(self.info.n_agents)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        box = spaces.Box(self.info.obs_low, self.info.obs_high, shape=(self.info.obs_dim,), dtype=np.float32)
        self.observation_spaces = dict.fromkeys(self.possible_agents, box)
        self.action_spaces: dict[str, spaces.Discrete] = {a: spaces.Discrete(self.info.n_actions) for a in self.possible_agents}
        n_state = self.info.n_agents * self.info.obs_dim
        self.state_space = spaces.Box(self.info.obs_low, self.info.obs_high, shape=(n_state,), dtype=np.float32)

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self.action_spaces[agent]

    def reset(
        self,
        seed: int | None = None,
        options: dict[str, Any] | None = None,  # noqa: ARG002 - PettingZoo's signature
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        _check_index("seed", seed, 2**64)
        obs = self._env.reset(seed)
        self.agents = list(self.possible_agents)
        info = {"variant": self._env.variant}
        return {a: obs[i] for i, a in enumerate(self.agents)}, {a: dict(info) for a in self.agents}

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]]:
        if not isinstance(actions, Mapping):
            raise InvalidActionError(f"actions must be a dict of agent name -> action, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self._index]
        if missing or unknown:
            raise InvalidActionError(f"actions must have one entry per live agent {self.agents}; missing {missing}, unknown {unknown}")
        joint = np.empty(self.info.n_agents, dtype=np.int64)
        for a, v in actions.items():
            arr = np.asarray(v)
            if arr.shape != () or not np.issubdtype(arr.dtype, np.integer):
                raise InvalidActionError(f"action of {a} must be one integer, got {v!r}")
            value = int(arr)
            if not 0 <= value < self.info.n_actions:
                raise InvalidActionError(f"invalid action {value} for {a}: valid actions are 0..={self.info.n_actions - 1}")
            joint[self._index[a]] = value
        obs, rewards, terminated, truncated = self._env.step(joint)
        if self._cut < self.info.episode_limit and not (terminated or truncated) and self._env.episode_length >= self._cut:
            truncated = True
            self._env.set_state(self._ended(self._env.get_state()))
        agents = self.agents
        info = {"variant": self._env.variant}
        out = (
            {a: obs[i] for i, a in enumerate(agents)},
            {a: float(rewards[i]) for i, a in enumerate(agents)},
            {a: bool(terminated) for a in agents},
            {a: bool(truncated) for a in agents},
            {a: dict(info) for a in agents},
        )
        if terminated or truncated:
            self.agents = []
        return out

    def render(self) -> np.ndarray | str | None:
        if self.render_mode == "rgb_array":
            return self._env.render_rgb()
        if self.render_mode == "ansi":
            return self._env.render_text()
        if self._window is not None:
            self._window.show(self._env.render_rgb())
        return None

    def state(self) -> np.ndarray:
        """The global state for centralised critics: every agent's current observation,
        concatenated in agent order, float32 ``(N * obs_dim,)`` (see ``state_space``). Raises
        LifecycleError before the first ``reset``."""
        return np.asarray(self._env.obs()).reshape(-1)

    def __copy__(self) -> MateParallelEnv:
        # A shallow copy would share the native env; make the same independent copy as deepcopy.
        return copy.deepcopy(self)

    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly (task, variant, generator, env state)."""
        return self._env.get_state()

    def _ended(self, state: dict[str, Any]) -> dict[str, Any]:
        """`state`, as an ended episode if it runs at or past ``max_cycles`` steps (a copy then)."""
        length = state.get("episode_length")
        if state.get("phase") == "running" and isinstance(length, int) and length >= self._cut:
            return {**state, "phase": "done"}
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state` output; raises StateError and changes nothing if invalid.
        A running episode at or past ``max_cycles`` steps is restored as ended."""
        if isinstance(state, dict):
            state = self._ended(state)
        self._env.set_state(state)
        phase = state.get("phase")
        self.agents = list(self.possible_agents) if phase == "running" else []

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
        self._env.close()
        self.agents = []


def _no_display() -> str | None:
    """Why no window can open in this session (None: one can)."""
    if os.environ.get("SDL_VIDEODRIVER"):  # a video driver chosen explicitly (`dummy`: off-screen)
        return None
    if sys.platform.startswith(("linux", "freebsd", "openbsd", "netbsd")) and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return "this session has no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    return None


class _Window:
    """The window of ``render_mode="human"``: pygame, opened at the first frame. Checked when
    made, so an env that cannot show one fails at ``make`` rather than at its first render. A
    copy (deepcopy, pickle) is a new, unopened window."""

    def __init__(self, title: str, fps: float):
        problem = _no_display()
        if problem is not None:
            raise ConfigError(
                f"render_mode='human' shows a window, and {problem}; use render_mode='rgb_array' for frames "
                "(mate.envs.save_gif writes them as a GIF) or 'ansi' for text, or set SDL_VIDEODRIVER=dummy "
                "to draw into an off-screen window"
            )
        if importlib.util.find_spec("pygame") is None:
            from mate._extras import missing_extra

            raise missing_extra("pygame", "render")
        self.title, self.fps = title, fps
        self._screen: Any = None
        self._clock: Any = None

    def __reduce__(self) -> tuple[Any, ...]:
        return (_Window, (self.title, self.fps))

    def __deepcopy__(self, memo: dict[int, Any]) -> _Window:
        return _Window(self.title, self.fps)

    def show(self, frame: np.ndarray) -> None:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame

        height, width = frame.shape[:2]
        if self._screen is None or not pygame.display.get_init() or self._screen.get_size() != (width, height):
            pygame.display.init()
            self._screen = pygame.display.set_mode((width, height))
            pygame.display.set_caption(self.title)
            self._clock = pygame.time.Clock()
        self._screen.blit(pygame.surfarray.make_surface(np.ascontiguousarray(frame.transpose(1, 0, 2))), (0, 0))
        pygame.event.pump()  # keeps the window responsive
        pygame.display.flip()
        self._clock.tick(self.fps)

    def close(self) -> None:
        if self._screen is not None:
            import pygame

            pygame.display.quit()
            self._screen = self._clock = None


class VecEnv:
    """``num_envs`` instances of one task, stepped in one native call.

    Buffers are allocated once and written in place by Rust with the GIL released:
    ``obs`` (E, N, D) float32, ``rewards`` (E, N) float32, ``terminated`` / ``truncated`` (E,)
    bool, ``final_obs`` (E, N, D) float32. :meth:`step` returns these same arrays, so copy what you
    keep across steps.

    Autoreset (on by default): an env whose episode ends is reset inside the step. Its ``obs`` row
    is then the first observation of the next episode and its ``final_obs`` row the last
    observation of the episode that ended (bootstrap truncated episodes from it). With
    ``autoreset=False`` ended envs must be reset with :meth:`reset_env` before stepping again.
    Instance ``i`` draws from stream ``i`` of ``seed``: the same seed gives the same rollouts
    (``seed=None`` draws a fresh seed, as :func:`make` does). At most :data:`MAX_NUM_ENVS`
    instances.

    Spaces, in Gymnasium's vector-env naming: ``single_observation_space`` is the Box of one
    instance's joint observation (N, D), ``observation_space`` the batch (E, N, D);
    ``single_action_space`` is ``MultiDiscrete([n_actions] * N)``, ``action_space`` its batch (E, N).

    The vector env pickles and deep-copies with its full state (every instance's generator, the
    finished episodes not yet popped, the buffers); ``copy.copy`` makes the same independent copy.
    """

    def __init__(self, task_id: str, num_envs: int, seed: int | None = None, autoreset: bool = True):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer):
            raise ConfigError(f"num_envs must be an integer, got {num_envs!r}")
        if not 1 <= int(num_envs) <= MAX_NUM_ENVS:
            raise ConfigError(f"num_envs must be in 1..{MAX_NUM_ENVS}, got {num_envs}")
        num_envs = int(num_envs)
        _check_index("seed", seed, 2**64)
        self._core = _core.VecEnv(task_id, num_envs, seed, autoreset)
        self.task_id = task_id
        self.info = task_info(task_id)
        self.num_envs = num_envs
        self.n_agents = self.info.n_agents
        self.obs_dim = self.info.obs_dim
        self.n_actions = self.info.n_actions
        self.episode_limit = self.info.episode_limit
        self.autoreset = autoreset
        e, n, d = num_envs, self.n_agents, self.obs_dim
        self.obs = np.zeros((e, n, d), dtype=np.float32)
        self.final_obs = np.zeros((e, n, d), dtype=np.float32)
        self.rewards = np.zeros((e, n), dtype=np.float32)
        self.terminated = np.zeros(e, dtype=bool)
        self.truncated = np.zeros(e, dtype=bool)
        info = self.info
        self.single_observation_space = spaces.Box(info.obs_low, info.obs_high, shape=(n, d), dtype=np.float32)
        self.observation_space = spaces.Box(info.obs_low, info.obs_high, shape=(e, n, d), dtype=np.float32)
        self.single_action_space = spaces.MultiDiscrete(np.full(n, info.n_actions, dtype=np.int64))
        self.action_space = spaces.MultiDiscrete(np.full((e, n), info.n_actions, dtype=np.int64))

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset every env (re-seeding stream ``i`` of ``seed`` if given); returns ``obs``."""
        _check_index("seed", seed, 2**64)
        self._core.reset(self.obs, seed)
        return self.obs

    def reset_env(self, index: int) -> np.ndarray:
        """Reset env ``index`` alone; returns its (N, D) observation row."""
        _check_index("env index", index, self.num_envs)
        self._core.reset_env(index, self.obs[index])
        return self.obs[index]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step every env with integer ``actions`` (E, N); returns (obs, rewards, terminated, truncated)."""
        self._core.step(np.asarray(actions), self.obs, self.rewards, self.terminated, self.truncated, self.final_obs)
        return self.obs, self.rewards, self.terminated, self.truncated

    def variant_indices(self) -> np.ndarray:
        """Variant index (layout) of each env's current episode, int64 (E,)."""
        return np.asarray(self._core.variants(), dtype=np.int64)

    def set_fixed_variant(self, variant: int | None) -> None:
        """Pin all following episodes to one variant (None: draw uniformly again)."""
        _check_index("variant", variant, self.info.n_variants)
        self._core.set_fixed_variant(variant)

    def pop_episodes(self) -> list[dict[str, Any]]:
        """Episodes finished since the last call: env, return (sum over agents), agent_returns, length, variant, terminated."""
        return self._core.pop_episodes()

    def get_state(self) -> list[dict[str, Any]]:
        """Full per-env states (generators included): a resumed run continues bit for bit."""
        return self._core.get_state()

    def set_state(self, states: list[dict[str, Any]]) -> None:
        """Restore :meth:`get_state` output (all or nothing) and refresh ``obs``."""
        self._core.set_state(states)
        if all(s.get("phase") != "new" for s in states):
            self._core.write_obs(self.obs)

    def rng_state(self) -> bytes:
        """The generators of all envs, serialised."""
        return json.dumps([s["rng"] for s in self.get_state()]).encode()

    def set_rng_state(self, blob: bytes) -> None:
        """Restore generators saved with :meth:`rng_state`, keeping everything else. Anything
        else raises StateError and changes nothing."""
        if not isinstance(blob, bytes | bytearray | memoryview):
            raise StateError(f"rng state must be the bytes returned by rng_state(), got {type(blob).__name__}")
        try:
            words = json.loads(bytes(blob))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
            raise StateError(f"rng state is not the output of VecEnv.rng_state() ({e})") from None
        states = self.get_state()
        if not isinstance(words, list) or len(words) != len(states):
            n = len(words) if isinstance(words, list) else "no"
            raise StateError(f"rng state must hold one generator per env: it holds {n} list entries, this VecEnv has {len(states)} envs")
        for s, w in zip(states, words, strict=True):
            s["rng"] = w
        self.set_state(states)

    def render(self, index: int = 0) -> np.ndarray:
        """(H, W, 3) uint8 picture of env ``index``."""
        _check_index("env index", index, self.num_envs)
        return self._core.render_rgb(index)

    def render_text(self, index: int = 0) -> str:
        """Text picture of env ``index``."""
        _check_index("env index", index, self.num_envs)
        return self._core.render_text(index)

    def close(self) -> None:
        self._core.close()

    def __copy__(self) -> VecEnv:
        # A shallow copy would share the native envs and the buffers; copy everything instead.
        return copy.deepcopy(self)

    def __repr__(self) -> str:
        return f"VecEnv({self.task_id!r}, num_envs={self.num_envs}, n_agents={self.n_agents}, obs_dim={self.obs_dim})"
