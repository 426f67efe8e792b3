"""Pickling and copying the environments (``_core.Env``, the PettingZoo env, ``VecEnv``), the
global state of the PettingZoo env, and the vector env's spaces.

A copy must carry the *full* state, generator included: stepped with the same actions as the
original, it must give the same trajectory bit for bit, across episode ends (which draw new
initial states and, for multi-variant tasks, new layouts from the generator).
"""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO_ROOT, unique_task_id
from gymnasium import spaces

from mate import _core, envs
from mate.errors import LifecycleError, StateError

ONE_PER_FAMILY = ["rware-tiny-2ag", "lbf-8x8-2p-2f", "bpush-small-2ag", "mpe-navigation-pen1"]
# Long enough to cross several episode ends for LBF/BPUSH/MPE (limits 50/50/25).
STEPS = 160


def _pz_trajectory(env: envs.MateParallelEnv, seed: int, steps: int) -> list:
    """Random play with actions from `seed` (independent of the env), resetting after each end."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        if not env.agents:
            obs, infos = env.reset()
            out.append(("reset", {a: o.tobytes() for a, o in obs.items()}, infos, env.state().tobytes()))
            continue
        acts = {a: int(rng.integers(env.info.n_actions)) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        out.append(({a: o.tobytes() for a, o in obs.items()}, rew, term, trunc, infos, env.state().tobytes()))
    return out


def _core_trajectory(env: _core.Env, seed: int, steps: int) -> list:
    rng = np.random.default_rng(seed)
    out = []
    done = False
    for _ in range(steps):
        if done:
            out.append(("reset", env.reset().tobytes(), env.variant))
            done = False
            continue
        obs, rew, term, trunc = env.step(rng.integers(0, env.n_actions, size=env.n_agents))
        done = term or trunc
        out.append((obs.tobytes(), rew.tobytes(), term, trunc, env.variant, env.episode_length))
        if len(out) % 10 == 1:  # the pictures too: render-only state must be copied as well
            out.append((env.render_text(), env.render_rgb().tobytes()))
    return out


def _vec_trajectory(vec: envs.VecEnv, seed: int, steps: int) -> list:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        vec.step(rng.integers(0, vec.n_actions, size=(vec.num_envs, vec.n_agents)))
        out.append(
            (
                vec.obs.tobytes(),
                vec.rewards.tobytes(),
                vec.terminated.tobytes(),
                vec.truncated.tobytes(),
                vec.final_obs.tobytes(),
                vec.variant_indices().tobytes(),
            )
        )
    out.append(vec.pop_episodes())
    return out


def _pickle_copy(x):
    return pickle.loads(pickle.dumps(x))


COPIERS = {"pickle": _pickle_copy, "deepcopy": copy.deepcopy, "copy": copy.copy}


# ---------------------------------------------------------------------------------------------
# The compiled Env


@pytest.mark.parametrize("how", sorted(COPIERS))
@pytest.mark.parametrize("task", [*ONE_PER_FAMILY, "rware-wide-onesided"])
def test_core_env_copy_continues_exactly(task, how):
    env = _core.Env(task, 5)
    env.reset()
    _core_trajectory(env, 1, 13)
    twin = COPIERS[how](env)
    assert type(twin) is _core.Env and twin is not env
    assert twin.get_state() == env.get_state()
    steps = 520 if task.startswith("rware") else STEPS  # cross at least one episode end
    a = _core_trajectory(env, 2, steps)
    b = _core_trajectory(twin, 2, steps)
    assert a == b
    assert any(x[0] == "reset" for x in a)
    # a different action stream diverges: the comparison can fail
    assert _core_trajectory(env, 3, 30) != _core_trajectory(twin, 4, 30)


@pytest.mark.parametrize("how", sorted(COPIERS))
def test_core_env_copies_are_independent(how):
    env = _core.Env("lbf-8x8-2p-2f", 0)
    env.reset()
    twin = COPIERS[how](env)
    before = env.get_state()
    for _ in range(5):
        twin.step(np.array([1, 2]))
    assert env.get_state() == before, "stepping the copy moved the original"
    assert twin.get_state() != before


def test_core_env_pickles_every_phase():
    new = _core.Env("bpush-small-2ag", 9, variant=0)
    fresh = _pickle_copy(new)
    assert fresh.get_state() == new.get_state()
    with pytest.raises(LifecycleError):
        fresh.step(np.array([0, 0]))
    np.testing.assert_array_equal(fresh.reset(), new.reset())  # same generator: same first episode

    done = _core.Env("mpe-navigation-pen1", 2)
    done.reset()
    for _ in range(25):
        *_, term, trunc = done.step(np.zeros(3, dtype=np.int64))
    assert trunc
    done_copy = _pickle_copy(done)
    with pytest.raises(LifecycleError, match="ended"):
        done_copy.step(np.zeros(3, dtype=np.int64))
    np.testing.assert_array_equal(done_copy.reset(), done.reset())

    closed = _core.Env("lbf-8x8-2p-2f", 1)
    closed.reset()
    closed.close()
    for twin in (_pickle_copy(closed), copy.deepcopy(closed)):
        with pytest.raises(LifecycleError, match="closed"):
            twin.reset()


def test_core_env_pickle_keeps_pinned_variant_and_rewards():
    env = _core.Env("rware-tiny-2ag", 3, variant=6)
    env.reset()
    env.step(np.array([1, 1]))
    twin = _pickle_copy(env)
    assert twin.variant == 6 and twin.episode_length == env.episode_length == 1
    assert twin.episode_returns == env.episode_returns
    for _ in range(600):
        if twin.episode_length == 0 or twin.episode_length >= 500:
            assert twin.reset().shape == env.reset().shape
        assert twin.step(np.array([2, 4]))[1].tolist() == env.step(np.array([2, 4]))[1].tolist()
        assert twin.variant == env.variant == 6


def test_pickle_of_a_task_file_task_rebuilds_it_in_a_fresh_process(tmp_path):
    """A worker process (SuperSuit, multiprocessing spawn) has not registered the user's task: the
    pickle carries the definition and registers it there."""
    tid = unique_task_id("pickled-forage")
    envs.register_tasks(f'[[task]]\nid = "{tid}"\nenv = "lbf"\nsize = 6\nplayers = 2\nfoods = 1\n')
    env = envs.make(tid, seed=3)
    env.reset()
    blob = tmp_path / "env.pkl"
    blob.write_bytes(pickle.dumps(env))
    script = (
        "import pickle, sys, numpy as np\n"
        "env = pickle.loads(open(sys.argv[1], 'rb').read())\n"
        "rng = np.random.default_rng(0)\n"
        "out = []\n"
        "for _ in range(40):\n"
        "    if not env.agents: env.reset()\n"
        "    o, r, *_ = env.step({a: int(rng.integers(6)) for a in env.agents})\n"
        "    out.append(o['agent_0'].tobytes().hex())\n"
        "print(' '.join(out))\n"
    )
    res = subprocess.run([sys.executable, "-c", script, str(blob)], capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    rng = np.random.default_rng(0)
    ours = []
    for _ in range(40):
        if not env.agents:
            env.reset()
        o, *_ = env.step({a: int(rng.integers(6)) for a in env.agents})
        ours.append(o["agent_0"].tobytes().hex())
    assert res.stdout.split() == ours


def test_unpickling_refuses_a_different_task_under_the_same_id():
    tid = unique_task_id("clash")
    envs.register_tasks(f'[[task]]\nid = "{tid}"\nenv = "mpe"\ncollision_pen = 2\n')
    env = _core.Env(tid, 0)
    fn, (payload,) = env.__reduce__()
    assert fn is _core._restore_env
    doctored = payload.replace(b'"collision_pen":2.0', b'"collision_pen":3.0')
    assert doctored != payload
    with pytest.raises(StateError, match="different variants"):
        fn(doctored)


@pytest.mark.parametrize("payload", [b"x", b"{}", b'{"format": "mate-env-pickle-v0"}', b'{"format": "mate-env-pickle-v1", "task": {}}'])
def test_corrupt_pickle_payloads_are_state_errors(payload):
    with pytest.raises(StateError, match="cannot unpickle"):
        _core._restore_env(payload)
    with pytest.raises(StateError, match="cannot unpickle"):
        _core._restore_vec_env(payload)


def test_corrupt_pickle_state_is_a_state_error():
    env = _core.Env("lbf-8x8-2p-2f", 0)
    env.reset()
    fn, (payload,) = env.__reduce__()
    with pytest.raises(StateError):
        fn(payload.replace(b'"phase":"running"', b'"phase":"flying"'))


# ---------------------------------------------------------------------------------------------
# The PettingZoo env


@pytest.mark.parametrize("how", sorted(COPIERS))
@pytest.mark.parametrize("task", [*ONE_PER_FAMILY, "rware-corridor-4ag"])
def test_parallel_env_copy_continues_exactly(task, how):
    env = envs.make(task, seed=7, render_mode="ansi")
    env.reset()
    _pz_trajectory(env, 1, 11)
    twin = COPIERS[how](env)
    assert type(twin) is envs.MateParallelEnv and twin._env is not env._env
    assert twin.agents == env.agents and twin.render_mode == "ansi"
    assert twin.render() == env.render()
    steps = 520 if task.startswith("rware") else STEPS  # cross at least one episode end
    a = _pz_trajectory(env, 2, steps)
    b = _pz_trajectory(twin, 2, steps)
    assert a == b
    assert sum(1 for x in a if x[0] == "reset") >= 1


def test_parallel_env_shallow_copy_does_not_share_the_native_env():
    env = envs.make("bpush-small-2ag", seed=0)
    env.reset()
    twin = copy.copy(env)
    before = env.get_state()
    twin.step(dict.fromkeys(twin.agents, 0))
    assert env.get_state() == before
    assert twin.agents == env.agents and twin.agents is not env.agents


def test_parallel_env_copy_before_reset_draws_the_same_episodes():
    env = envs.make("rware-wide-both", seed=11)
    twin = pickle.loads(pickle.dumps(env))
    for _ in range(4):
        a, b = env.reset()[1], twin.reset()[1]
        assert a == b
        assert env.state().tobytes() == twin.state().tobytes()


# ---------------------------------------------------------------------------------------------
# The vector env


@pytest.mark.parametrize("how", sorted(COPIERS))
@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_vec_env_copy_continues_exactly(task, how):
    vec = envs.VecEnv(task, 3, seed=4)
    vec.reset()
    for _ in range(31):  # MPE episodes end at 25: their records are still queued when copied
        vec.step(np.ones((3, vec.n_agents), dtype=np.int64))
    twin = COPIERS[how](vec)
    assert type(twin) is envs.VecEnv and twin._core is not vec._core and twin.obs is not vec.obs
    np.testing.assert_array_equal(twin.obs, vec.obs)
    assert twin.get_state() == vec.get_state()
    steps = 520 if task.startswith("rware") else STEPS  # cross at least one episode end
    a = _vec_trajectory(vec, 2, steps)
    b = _vec_trajectory(twin, 2, steps)
    assert a == b
    assert a[-1], "no episode finished: the comparison of pop_episodes would be vacuous"


def test_vec_env_pickle_keeps_unpopped_episodes_autoreset_and_pins():
    vec = envs.VecEnv("mpe-navigation-pen5", 2, seed=0, autoreset=False)
    vec.set_fixed_variant(0)
    vec.reset()
    for _ in range(25):
        vec.step(np.ones((2, 3), dtype=np.int64))
    twin = pickle.loads(pickle.dumps(vec))
    assert twin.autoreset is False and twin._core.autoreset is False
    with pytest.raises(LifecycleError):
        twin.step(np.ones((2, 3), dtype=np.int64))
    assert twin.pop_episodes() == vec.pop_episodes() and len(twin.pop_episodes()) == 0


def test_core_vec_env_copy_and_pickle():
    core = _core.VecEnv("lbf-8x8-2p-2f", 2, 3)
    obs = np.zeros((2, 2, 75), dtype=np.float32)
    core.reset(obs)
    for twin in (pickle.loads(pickle.dumps(core)), copy.copy(core), copy.deepcopy(core)):
        assert twin.get_state() == core.get_state()
        twin.step(
            np.ones((2, 2), dtype=np.int64), obs, np.zeros((2, 2), np.float32), np.zeros(2, bool), np.zeros(2, bool), np.zeros_like(obs)
        )
        assert twin.get_state() != core.get_state()


# ---------------------------------------------------------------------------------------------
# Global state and spaces


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_state_is_the_joint_observation_in_agent_order(task):
    env = envs.make(task, seed=2)
    with pytest.raises(LifecycleError):
        env.state()
    obs, _ = env.reset()
    n, d = env.info.n_agents, env.info.obs_dim
    assert env.state_space == spaces.Box(env.info.obs_low, env.info.obs_high, shape=(n * d,), dtype=np.float32)
    for _ in range(3):
        s = env.state()
        assert s.dtype == np.float32 and s.shape == (n * d,)
        np.testing.assert_array_equal(s, np.concatenate([obs[a] for a in env.possible_agents]))
        assert env.state_space.contains(s)
        obs, *_ = env.step(dict.fromkeys(env.agents, 1))
    assert env.metadata["render_fps"] > 0


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_vec_env_spaces(task):
    vec = envs.VecEnv(task, 3, seed=0)
    info = vec.info
    n, d = info.n_agents, info.obs_dim
    assert vec.single_observation_space == spaces.Box(info.obs_low, info.obs_high, shape=(n, d), dtype=np.float32)
    assert vec.observation_space.shape == (3, n, d) and vec.observation_space.dtype == np.float32
    assert vec.single_action_space == spaces.MultiDiscrete([info.n_actions] * n)
    assert vec.action_space.shape == (3, n)
    obs = vec.reset()
    assert vec.observation_space.contains(obs)
    acts = vec.action_space.sample()
    assert acts.shape == (3, n)
    vec.step(acts)
    assert vec.observation_space.contains(vec.obs)
