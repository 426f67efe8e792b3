"""The PettingZoo env inside the tools MARL users already run: SuperSuit's vector-env
constructors (serial and with worker processes, which copy the env by pickling it) and TorchRL's
``PettingZooWrapper`` with its own spec checker. One task per family."""

from __future__ import annotations

import multiprocessing as mp
import sys

import numpy as np
import pytest

from mate import envs

ss = pytest.importorskip("supersuit", reason="supersuit is a dev dependency (requirements/dev.txt)")


@pytest.fixture(scope="module", autouse=True)
def _forget_supersuit():
    """supersuit's module `__getattr__` raises ImportError (not AttributeError) for any unknown
    name, which breaks `pickle.whichmodule` for the rest of the process (TorchInductor's cache keys
    pickle functions by reference: `--compile` fails after supersuit was imported). Drop it after
    this module's tests, so later tests run as in a process that never imported it."""
    yield
    for name in [m for m in sys.modules if m == "supersuit" or m.startswith("supersuit.")]:
        del sys.modules[name]


ONE_PER_FAMILY = ["rware-tiny-2ag", "lbf-8x8-2p-2f", "bpush-small-2ag", "mpe-navigation-pen1"]


def _concat(task: str, copies: int, num_cpus: int):
    markov = ss.pettingzoo_env_to_vec_env_v1(envs.make(task, seed=0))
    return ss.concat_vec_envs_v1(markov, copies, num_cpus=num_cpus, base_class="gymnasium")


def _play(vec, steps: int, seed: int) -> list[tuple[bytes, bytes]]:
    rng = np.random.default_rng(seed)
    n_actions = vec.action_space.n
    obs, _ = vec.reset(seed=seed)
    out = [(obs.tobytes(), b"")]
    for _ in range(steps):
        obs, rew, term, trunc, _ = vec.step(rng.integers(0, n_actions, size=vec.num_envs))
        out.append((obs.tobytes(), np.asarray(rew, dtype=np.float64).tobytes()))
    return out


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_supersuit_serial_and_two_processes_agree(task):
    info = envs.task_info(task)
    serial = _concat(task, 2, num_cpus=0)
    procs = _concat(task, 2, num_cpus=2)
    try:
        for vec in (serial, procs):
            assert vec.num_envs == 2 * info.n_agents
            assert vec.observation_space.shape == (info.obs_dim,)
            assert vec.action_space.n == info.n_actions
        # 60 steps cross the episode ends of LBF, BPUSH (<= 50) and MPE (25): autoreset included
        a, b = _play(serial, 60, seed=3), _play(procs, 60, seed=3)
        assert a == b, "the process-based vector env diverged from the serial one"
        obs = np.frombuffer(a[-1][0], dtype=np.float32).reshape(2 * info.n_agents, info.obs_dim)
        assert np.isfinite(obs).all()
        # the two copies are independent instances, re-seeded by reset(seed): they differ
        assert not np.array_equal(obs[: info.n_agents], obs[info.n_agents :]) or task.startswith("rware")
    finally:
        serial.close()
        procs.close()


@pytest.fixture
def torchrl():
    """TorchRL's PettingZoo wrapper and spec checker. Importing torchrl makes "spawn" the global
    multiprocessing start method, so it is imported here (not at collection) and the previous
    method is restored afterwards: the rest of the session keeps its default."""
    before = mp.get_start_method(allow_none=True)
    try:
        pz = pytest.importorskip("torchrl.envs.libs.pettingzoo", reason="torchrl is a dev dependency (requirements/dev.txt)")
        utils = pytest.importorskip("torchrl.envs.utils")
        yield pz, utils
    finally:
        mp.set_start_method(before, force=True)


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_torchrl_wrapper_passes_check_env_specs(task, torchrl):
    torchrl_pz, torchrl_utils = torchrl
    info = envs.task_info(task)
    env = torchrl_pz.PettingZooWrapper(env=envs.make(task, seed=0), use_mask=False, categorical_actions=True, return_state=True, seed=0)
    try:
        torchrl_utils.check_env_specs(env, seed=0)
        state_spec = env.observation_spec["state"]
        assert tuple(state_spec.shape) == (info.n_agents * info.obs_dim,), "state_space was not picked up"
        rollout = env.rollout(40, break_when_any_done=False)  # crosses MPE's 25-step limit: resets too
        obs = rollout["agent", "observation"]
        assert tuple(obs.shape) == (40, info.n_agents, info.obs_dim)
        # the global state is the concatenated joint observation
        np.testing.assert_array_equal(rollout["state"].numpy(), obs.reshape(40, -1).numpy())
    finally:
        env.close()


def test_start_method_restored_after_torchrl():
    """Runs after the TorchRL tests above: importing torchrl switched the start method to
    "spawn" (here, or at the collection of the interop tests); the fixtures must have switched it
    back to the session's own for the rest of the session."""
    import sys

    from conftest import START_METHOD

    assert "torchrl" in sys.modules or pytest.skip("torchrl is not installed")
    assert START_METHOD != "spawn", "the session started with spawn: nothing here can tell"
    assert mp.get_start_method(allow_none=True) == START_METHOD
