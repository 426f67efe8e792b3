"""PettingZoo's own API and seed tests for every registered task, plus rollout determinism
through the ``ParallelEnv``."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import PAPER_TASKS
from pettingzoo import ParallelEnv
from pettingzoo.test import parallel_api_test, parallel_seed_test

from mate import envs

ALL_TASKS = [t.id for t in envs.list_tasks()]


def test_every_paper_task_is_covered():
    assert set(PAPER_TASKS) <= set(ALL_TASKS)


def _cycles(task: str) -> int:
    # enough steps to see every episode end (and PettingZoo's test resets twice)
    return envs.task_info(task).episode_limit + 5


@pytest.mark.parametrize("task", ALL_TASKS)
def test_parallel_api(task):
    env = envs.make(task, seed=0)
    assert isinstance(env, ParallelEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=_cycles(task))
    relevant = [str(w.message) for w in caught if "agent" in str(w.message).lower()]
    assert not relevant, relevant
    # the API test ran whole episodes: the env has no live agents now
    assert env.agents == []


@pytest.mark.parametrize("task", ALL_TASKS)
def test_parallel_seed(task):
    parallel_seed_test(lambda: envs.make(task), num_cycles=_cycles(task))
    parallel_seed_test(lambda: envs.make(task, seed=5), num_cycles=_cycles(task))


def _rollout(env: envs.MateParallelEnv, seed: int, steps: int, action_seed: int = 0) -> list[tuple]:
    """Play ``steps`` steps of seeded random actions, resetting after each episode."""
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    out = [("reset", np.stack([obs[a] for a in env.possible_agents]), info["agent_0"]["variant"])]
    for _ in range(steps):
        if not env.agents:
            obs, info = env.reset()
            out.append(("reset", np.stack([obs[a] for a in env.possible_agents]), info["agent_0"]["variant"]))
            continue
        acts = {a: int(rng.integers(env.info.n_actions)) for a in env.agents}
        obs, rew, term, trunc, _ = env.step(acts)
        out.append(
            (
                "step",
                np.stack([obs[a] for a in env.possible_agents]),
                tuple(rew[a] for a in env.possible_agents),
                tuple(term.values()),
                tuple(trunc.values()),
            )
        )
    return out


def _same(x: list[tuple], y: list[tuple]) -> bool:
    if len(x) != len(y):
        return False
    for p, q in zip(x, y, strict=True):
        if p[0] != q[0] or not np.array_equal(p[1], q[1]) or p[2:] != q[2:]:
            return False
    return True


@pytest.mark.parametrize("task", ALL_TASKS)
def test_same_seed_same_rollout_different_seed_different(task):
    steps = 120 if envs.task_info(task).episode_limit <= 50 else 150
    a = _rollout(envs.make(task), seed=3, steps=steps)
    b = _rollout(envs.make(task), seed=3, steps=steps)
    c = _rollout(envs.make(task), seed=4, steps=steps)
    assert _same(a, b), "same seed, same actions: identical observations, rewards and flags"
    assert not _same(a, c), "a different seed must give a different rollout"
    assert not np.array_equal(a[0][1], c[0][1]), "a different seed must give a different first observation"
    # the constructor seed is the same as reset(seed=...)
    d = envs.make(task, seed=3)
    obs, _ = d.reset()
    np.testing.assert_array_equal(np.stack([obs[k] for k in d.possible_agents]), a[0][1])
    # continuing without a new seed keeps drawing from the generator: episodes differ
    resets = [r[1] for r in a if r[0] == "reset"]
    if len(resets) > 1:
        assert not np.array_equal(resets[0], resets[1])


@pytest.mark.parametrize("task", ["rware-tiny-2ag", "rware-wide-onesided", "lbf-15x15-4p-6f", "bpush-large-2ag", "mpe-navigation-pen50"])
def test_instances_are_independent(task):
    """Stepping one instance does not disturb another built with the same seed."""
    a, b = envs.make(task, seed=9), envs.make(task, seed=9)
    noise = envs.make(task, seed=9)
    ra = _rollout(a, seed=9, steps=60)
    _rollout(noise, seed=1, steps=77)
    rb = _rollout(b, seed=9, steps=60)
    assert _same(ra, rb)


def test_reset_seed_overrides_and_reseeds():
    env = envs.make("lbf-10x10-4p-2f-coop", seed=1)
    o1, _ = env.reset(seed=123)
    o2, _ = env.reset()
    o3, _ = env.reset(seed=123)
    assert all(np.array_equal(o1[a], o3[a]) for a in o1)
    assert not all(np.array_equal(o1[a], o2[a]) for a in o1)
