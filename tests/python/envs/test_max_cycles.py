"""`mate.envs.make(task, max_cycles=...)`, PettingZoo's episode-limit convention: every episode is
truncated after min(the task's episode limit, max_cycles) steps (the limit itself lives in the
Rust task; max_cycles can only shorten it), with the same lifecycle as the task's own limit."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from mate import envs
from mate.errors import ConfigError, LifecycleError


def _play(env, steps: int, rng: np.random.Generator) -> list[tuple[bool, bool]]:
    """Step random actions until the episode ends (or `steps` steps); the (term, trunc) of each step."""
    out = []
    for _ in range(steps):
        actions = {a: int(rng.integers(env.info.n_actions)) for a in env.agents}
        _, _, term, trunc, _ = env.step(actions)
        out.append((any(term.values()), any(trunc.values())))
        if not env.agents:
            break
    return out


def test_episodes_are_truncated_at_max_cycles():
    env = envs.make("rware-tiny-2ag", seed=0, max_cycles=7)
    assert env.max_cycles == 7
    rng = np.random.default_rng(0)
    for _ in range(2):  # every episode, not only the first
        env.reset()
        flags = _play(env, 100, rng)
        assert len(flags) == 7
        assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
        assert env.agents == []
        with pytest.raises(LifecycleError, match="reset"):
            env.step(dict.fromkeys(env.possible_agents, 0))


def test_max_cycles_above_the_task_limit_keeps_the_task_limit():
    limit = envs.task_info("mpe-navigation-pen1").episode_limit
    env = envs.make("mpe-navigation-pen1", seed=0, max_cycles=limit + 100)
    env.reset()
    assert len(_play(env, 10 * limit, np.random.default_rng(1))) == limit


def test_the_default_is_the_task_limit():
    env = envs.make("rware-tiny-2ag", seed=0)
    assert env.max_cycles == envs.task_info("rware-tiny-2ag").episode_limit


def test_copies_and_states_keep_the_cut():
    env = envs.make("rware-tiny-2ag", seed=0, max_cycles=6)
    env.reset()
    rng = np.random.default_rng(2)
    _play(env, 4, rng)
    saved = env.get_state()
    twins = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    restored = envs.make("rware-tiny-2ag", seed=1, max_cycles=6)
    restored.set_state(saved)
    twins.append(restored)
    for twin in twins:
        flags = _play(twin, 100, np.random.default_rng(3))
        assert len(flags) == 2 and flags[-1] == (False, True)
    # a state saved at the cut is an ended episode
    ended = twins[0].get_state()
    again = envs.make("rware-tiny-2ag", seed=1, max_cycles=6)
    again.set_state(ended)
    assert again.agents == []


def test_parallel_api_with_max_cycles():
    parallel_api_test(envs.make("lbf-8x8-2p-2f", seed=0, max_cycles=5), num_cycles=30)


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "5", [5]])
def test_max_cycles_must_be_a_positive_integer(bad):
    with pytest.raises(ConfigError, match="max_cycles"):
        envs.make("rware-tiny-2ag", max_cycles=bad)
