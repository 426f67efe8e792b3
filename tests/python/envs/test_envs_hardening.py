"""Regression tests for hostile or careless input to the binding (tracker issues 12 and 13):
caller buffers of the wrong layout, dtype, shape or writability, aliased buffers, oversized
vector envs, ``seed=None``, malformed generator blobs, a pinned variant at construction, and the
exception classes the compiled module raises."""

from __future__ import annotations

import numpy as np
import pytest

from mate import _core, envs, errors
from mate.errors import ConfigError, InvalidActionError, LifecycleError, MateError, StateError

TASK = "lbf-8x8-2p-2f"  # N = 2, D = 75
E, N, D = 3, 2, 75


def _vec() -> envs.VecEnv:
    vec = envs.VecEnv(TASK, E, seed=0)
    vec.reset()
    return vec


def _step_args(vec: envs.VecEnv) -> dict[str, np.ndarray]:
    return {
        "obs": vec.obs,
        "rewards": vec.rewards,
        "terminated": vec.terminated,
        "truncated": vec.truncated,
        "final_obs": vec.final_obs,
    }


def _core_step(vec: envs.VecEnv, **override: object) -> None:
    args = {**_step_args(vec), **override}
    vec._core.step(np.ones((E, N), dtype=np.int64), *args.values())


# ---------------------------------------------------------------------------------------------
# Caller buffers


def test_fortran_ordered_obs_is_rejected_before_anything_moves():
    vec = _vec()
    before = vec.get_state()
    vec.obs = np.asfortranarray(vec.obs)
    assert not vec.obs.flags.c_contiguous
    with pytest.raises(errors.BufferError, match="C-contiguous") as exc:
        vec.step(np.ones((E, N), dtype=np.int64))
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, MateError)
    assert vec.get_state() == before, "the envs moved although the call failed"
    with pytest.raises(errors.BufferError, match="C-contiguous"):
        vec.reset()
    with pytest.raises(errors.BufferError, match="C-contiguous"):
        vec._core.write_obs(vec.obs)
    # a strided view (every other env) is refused as well
    big = np.zeros((2 * E, N, D), dtype=np.float32)
    with pytest.raises(errors.BufferError, match="C-contiguous"):
        vec._core.write_obs(big[::2])


def test_read_only_buffers_are_rejected():
    vec = _vec()
    before = vec.get_state()
    for name in ("obs", "rewards", "terminated", "truncated", "final_obs"):
        buf = getattr(vec, name).copy()
        buf.flags.writeable = False
        with pytest.raises(errors.BufferError, match=f"{name} is read-only"):
            _core_step(vec, **{name: buf})
    assert vec.get_state() == before
    ro = vec.obs.copy()
    ro.flags.writeable = False
    with pytest.raises(errors.BufferError, match="read-only"):
        vec._core.reset(ro)
    with pytest.raises(errors.BufferError, match="read-only"):
        vec._core.reset_env(0, ro[0])


def test_aliased_buffers_are_rejected():
    vec = _vec()
    before = vec.get_state()
    with pytest.raises(errors.BufferError, match="shares memory"):
        _core_step(vec, final_obs=vec.obs)
    vec.final_obs = vec.obs  # the Python wrapper: the same mistake one level up
    with pytest.raises(errors.BufferError, match="shares memory"):
        vec.step(np.ones((E, N), dtype=np.int64))
    both = np.zeros(2 * E, dtype=bool)
    with pytest.raises(errors.BufferError, match="shares memory"):
        _core_step(vec, terminated=both[:E], truncated=both[:E])
    assert vec.get_state() == before


@pytest.mark.parametrize(
    ("name", "bad", "what"),
    [
        ("obs", np.zeros((E, N, D), dtype=np.float64), "dtype"),
        ("obs", np.zeros((E, N, D + 1), dtype=np.float32), "shape"),
        ("obs", np.zeros((E * N, D), dtype=np.float32), "shape"),
        ("rewards", np.zeros((E, N), dtype=np.float64), "dtype"),
        ("rewards", np.zeros(E * N, dtype=np.float32), "shape"),
        ("terminated", np.zeros(E, dtype=np.uint8), "dtype"),
        ("truncated", np.zeros(E + 1, dtype=bool), "shape"),
        ("final_obs", [[0.0]], "numpy array"),
        ("final_obs", None, "numpy array"),
    ],
)
def test_wrong_dtype_shape_or_type_is_a_buffer_error(name, bad, what):
    vec = _vec()
    before = vec.get_state()
    with pytest.raises(errors.BufferError, match=what) as exc:
        _core_step(vec, **{name: bad})
    assert name in str(exc.value)
    assert vec.get_state() == before


def test_rejected_calls_write_no_buffer_and_move_no_env():
    vec = _vec()
    before, obs0 = vec.get_state(), vec.obs.copy()
    vec.final_obs[:] = 7.0
    with pytest.raises(InvalidActionError):
        vec.step(np.full((E, N), 9))
    ro = vec.rewards.copy()
    ro.flags.writeable = False
    with pytest.raises(errors.BufferError):
        _core_step(vec, rewards=ro)
    assert vec.get_state() == before
    np.testing.assert_array_equal(vec.obs, obs0)
    assert (vec.final_obs == 7.0).all()
    vec.step(np.ones((E, N), dtype=np.int64))  # still usable
    assert vec.get_state() != before


def test_reset_env_row_checks():
    vec = _vec()
    with pytest.raises(errors.BufferError, match="shape"):
        vec._core.reset_env(0, np.zeros((N, D + 1), dtype=np.float32))
    with pytest.raises(errors.BufferError, match="C-contiguous"):
        vec._core.reset_env(0, np.asfortranarray(np.zeros((N, D), dtype=np.float32)))


# ---------------------------------------------------------------------------------------------
# Size limits


def test_max_num_envs_is_one_constant():
    assert envs.MAX_NUM_ENVS == _core.MAX_NUM_ENVS == 65536


@pytest.mark.parametrize("n", [10**7, envs.MAX_NUM_ENVS + 1, 2**64 - 1])
def test_too_many_envs_is_a_config_error_before_allocation(n):
    with pytest.raises(ConfigError, match=str(envs.MAX_NUM_ENVS)):
        envs.VecEnv(TASK, n, seed=0)
    if n < 2**64:
        with pytest.raises(ConfigError, match="exceeds the limit"):
            _core.VecEnv(TASK, n, 0)


@pytest.mark.parametrize("n", [0, -3, 1e8, 2.0, "4", True, None])
def test_bad_num_envs_is_a_config_error(n):
    with pytest.raises(ConfigError, match="num_envs"):
        envs.VecEnv(TASK, n, seed=0)


def test_the_limit_itself_is_allowed():
    # MPE rows are small (3 x 14 values), so the largest vector env costs ~7 MB per buffer.
    vec = envs.VecEnv("mpe-navigation-pen1", envs.MAX_NUM_ENVS, seed=0)
    assert vec.obs.shape == (envs.MAX_NUM_ENVS, 3, 14)


def test_observation_values_are_capped_too(tmp_task_id):
    """E·N·D is capped at 2^28 values (1 GiB of float32) per buffer: a wide LBF view (3 x 41 x 41
    values per agent) fits 8 envs but not 65536."""
    tid = tmp_task_id("wide-view")
    envs.register_tasks(f'[[task]]\nid = "{tid}"\nenv = "lbf"\nsize = 45\nplayers = 2\nfoods = 1\nsight = 20\n')
    assert envs.task_info(tid).obs_dim == 3 * 41 * 41
    assert envs.VecEnv(tid, 8, seed=0).obs.shape == (8, 2, 5043)
    with pytest.raises(ConfigError, match="observation values"):
        envs.VecEnv(tid, envs.MAX_NUM_ENVS, seed=0)


# ---------------------------------------------------------------------------------------------
# Seeds and generator blobs


def test_vec_env_seed_none_works_like_make_seed_none():
    a, b = envs.VecEnv(TASK, 2), envs.VecEnv(TASK, 2, seed=None)
    core = _core.VecEnv(TASK, 2)
    for v in (a, b):
        assert v.reset().shape == (2, N, D)
    assert core.num_envs == 2
    # fresh random seeds: two such vector envs draw different generators
    assert a.rng_state() != b.rng_state()
    env = envs.make(TASK, seed=None)
    env.reset()


@pytest.mark.parametrize(
    "blob",
    [
        b"x",
        b"",
        b"\xff\xfe",
        b"{}",
        b"[]",
        b"[1, 2, 3]",
        b'[["zz", "0", "0", "0"], ["0", "0", "0", "0"], ["0", "0", "0", "0"]]',
        "text",
        None,
        b"[" * 100_000,  # json's RecursionError escaped as itself
    ],
)
def test_malformed_rng_state_is_a_state_error_and_changes_nothing(blob):
    vec = envs.VecEnv(TASK, 3, seed=1)
    vec.reset()
    before = vec.get_state()
    with pytest.raises(StateError) as exc:
        vec.set_rng_state(blob)
    assert "rng" in str(exc.value)
    assert "Expecting value" not in str(exc.value) or "rng_state()" in str(exc.value)
    assert vec.get_state() == before


def test_rng_state_round_trip_still_works():
    vec = envs.VecEnv(TASK, 3, seed=1)
    vec.reset()
    blob = vec.rng_state()
    vec.step(np.ones((3, N), dtype=np.int64))
    vec.set_rng_state(blob)
    assert vec.rng_state() == blob


# ---------------------------------------------------------------------------------------------
# A pinned variant is laid out at construction


@pytest.mark.parametrize("variant", [0, 3, 7])
def test_core_env_pinned_variant_is_laid_out_at_construction(variant):
    env = _core.Env("rware-tiny-2ag", 0, variant)
    assert env.variant == variant
    assert env.get_state()["variant"] == variant
    layout = env.get_env_state()["layout"]
    assert len(layout) == (variant + 3) + 3, "tiny warehouse of column height ch has ch + 3 rows"
    env.reset()
    assert env.variant == variant and len(env.get_env_state()["layout"]) == len(layout)


def test_parallel_env_pinned_variant_before_reset():
    env = envs.make("rware-corridor-2ag", seed=1, variant=5)
    assert env._env.variant == 5
    assert len(env._env.get_env_state()["layout"]) == 5 + 1 + 5  # corridor k has k + 5 rows
    _, infos = env.reset()
    assert infos["agent_0"]["variant"] == 5
    unpinned = _core.Env("rware-corridor-2ag", 1)
    assert unpinned.variant == 0


# ---------------------------------------------------------------------------------------------
# Exception classes


def test_the_binding_raises_the_classes_of_mate_errors():
    cases = [
        (lambda: _core.Env("no-such-task"), errors.UnknownTaskError),
        (lambda: _core.Env(TASK, 0).step(np.zeros(2, dtype=np.int64)), errors.LifecycleError),
        (lambda: _core.Env(TASK, 0, 5), errors.ConfigError),
        (lambda: _core.register_tasks("[[task]]\nid = 3", "toml"), errors.TaskFileError),
        (lambda: _core.Env(TASK, 0).set_state({}), errors.StateError),
        (lambda: _core.save_gif("/nonexistent-dir/x.gif", [np.zeros((2, 2, 3), np.uint8)]), errors.MateIOError),
    ]
    for call, cls in cases:
        with pytest.raises(MateError) as exc:
            call()
        assert type(exc.value) is cls, (type(exc.value), cls)


def test_exception_classes_are_resolved_once_not_looked_up_per_raise(monkeypatch):
    """The binding imports the classes when it is loaded; replacing the module attribute
    afterwards must not change what is raised (a lookup by name per raise would pick it up)."""
    original = errors.StateError

    class Impostor(Exception):
        pass

    monkeypatch.setattr(errors, "StateError", Impostor)
    with pytest.raises(original):
        _core.Env(TASK, 0).set_state({})
    monkeypatch.setattr(errors, "LifecycleError", Impostor)
    with pytest.raises(LifecycleError):
        _core.Env(TASK, 0).obs()


@pytest.mark.parametrize("actions", [None, [0, 0], 3, "agent_0"])
def test_pettingzoo_step_with_actions_that_are_not_a_dict_is_an_invalid_action_error(actions):
    """step(None) was a bare TypeError ('argument of type NoneType is not iterable')."""
    env = envs.make(TASK)
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match="actions must be a dict of agent name -> action"):
        env.step(actions)
