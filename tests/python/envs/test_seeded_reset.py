"""A seeded reset is a function of the seed alone (Reliability round 2, item 1): on any instance of
``mate._core.Env`` / ``VecEnv``, whatever it did before, ``reset(seed=s)`` gives the observations,
``get_state`` and following trajectory of a fresh instance's ``reset(seed=s)``, in every task."""

from __future__ import annotations

import numpy as np
import pytest

from mate import _core

TASKS = [t["id"] for t in _core.list_tasks()]


def _random_history(env: _core.Env, rng: np.random.Generator, steps: int) -> None:
    for _ in range(steps):
        _, _, term, trunc = env.step(rng.integers(0, env.n_actions, env.n_agents))
        if term or trunc:
            env.reset()


def _trajectory(env: _core.Env, actions: np.ndarray) -> list[tuple[bytes, bytes, bool, bool, object]]:
    out = []
    for a in actions:
        obs, rew, term, trunc = env.step(a)
        out.append((obs.tobytes(), rew.tobytes(), term, trunc, env.get_state()))
        if term or trunc:
            env.reset()
    return out


@pytest.mark.parametrize("task", TASKS)
def test_seeded_reset_of_a_used_env_is_a_fresh_envs(task: str) -> None:
    fresh = _core.Env(task, 11)
    used = _core.Env(task, 12)
    rng = np.random.default_rng(0)
    limit = used.episode_limit
    used.reset()
    _random_history(used, rng, limit + 5)  # ends at least one episode
    # many seeds: LBF's leftover positions change a reset only when a respawn hits one of them
    for seed in [*range(12), 2**64 - 1]:
        a, b = fresh.reset(seed=seed), used.reset(seed=seed)
        assert a.tobytes() == b.tobytes(), f"seed {seed}: observations differ"
        assert fresh.get_state() == used.get_state(), f"seed {seed}: get_state differs"
        _random_history(used, rng, int(rng.integers(1, limit + 5)))

    fresh.reset(seed=5)
    used.reset(seed=5)
    # one episode and the start of the next: the unseeded reset after it agrees too
    actions = rng.integers(0, fresh.n_actions, (limit + 3, fresh.n_agents))
    assert _trajectory(fresh, actions) == _trajectory(used, actions)


@pytest.mark.parametrize("task", ["lbf-8x8-4p-4f", "lbf-15x15-4p-6f", "rware-tiny-4ag", "bpush-small-2ag", "mpe-navigation-pen1"])
def test_seeded_vector_reset_of_a_used_vector_env_is_a_fresh_ones(task: str) -> None:
    e = 4
    fresh, used = _core.VecEnv(task, e, 1), _core.VecEnv(task, e, 2)
    n, d = fresh.n_agents, fresh.obs_dim

    def buffers() -> list[np.ndarray]:
        return [
            np.zeros((e, n, d), np.float32),
            np.zeros((e, n), np.float32),
            np.zeros(e, bool),
            np.zeros(e, bool),
            np.zeros((e, n, d), np.float32),
        ]

    fb, ub = buffers(), buffers()
    rng = np.random.default_rng(1)
    used.reset(ub[0], 3)
    for _ in range(fresh.episode_limit + 5):
        used.step(rng.integers(0, used.n_actions, (e, n)), *ub)
    fresh.reset(fb[0], 8)
    used.reset(ub[0], 8)
    assert fb[0].tobytes() == ub[0].tobytes()
    assert fresh.get_state() == used.get_state()
    for _ in range(fresh.episode_limit + 3):
        acts = rng.integers(0, fresh.n_actions, (e, n))
        fresh.step(acts, *fb)
        used.step(acts, *ub)
        assert all(x.tobytes() == y.tobytes() for x, y in zip(fb[:4], ub[:4], strict=True))
    assert fresh.get_state() == used.get_state()
    assert fresh.pop_episodes() == used.pop_episodes()
