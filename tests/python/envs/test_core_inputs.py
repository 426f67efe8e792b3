"""Arguments of ``mate._core`` (Reliability round 2, item 14): seeds and counts are integers in
range (never bools, floats or negative numbers) or a ``ConfigError`` saying what was wrong and the
valid range; a task id that is not a string is an ``UnknownTaskError`` saying where the ids are
listed; concurrent use of one env from several threads is a ``LifecycleError`` ("in use by
another thread"), never pyo3's bare ``RuntimeError: Already borrowed``; ``set_state`` checks
every field and leaves the env exactly as it was when it refuses a state."""

from __future__ import annotations

import copy
import threading

import numpy as np
import pytest

from mate import _core, envs, errors
from mate.errors import ConfigError, LifecycleError, StateError, UnknownTaskError

TASK = "lbf-8x8-2p-2f"  # N = 2, D = 75, episode limit 50
N, D = 2, 75

BAD_SEEDS = [-1, 2**64, 10**30, 1.5, 2.0, np.float64(3.0), True, False, np.True_, "3", [1]]
GOOD_SEEDS = [0, 7, 2**64 - 1, np.int64(5), np.uint64(2**64 - 1), np.int8(3)]


def _vec_obs(e: int = 2) -> np.ndarray:
    return np.zeros((e, N, D), np.float32)


SEED_CALLS = {
    "Env(seed)": lambda s: _core.Env(TASK, s),
    "Env.reset(seed)": lambda s: _core.Env(TASK, 0).reset(s),
    "VecEnv(seed)": lambda s: _core.VecEnv(TASK, 2, s),
    "VecEnv.reset(seed)": lambda s: _core.VecEnv(TASK, 2, 0).reset(_vec_obs(), s),
}


@pytest.mark.parametrize("call", SEED_CALLS.values(), ids=SEED_CALLS.keys())
@pytest.mark.parametrize("seed", BAD_SEEDS, ids=repr)
def test_bad_seeds_are_config_errors_naming_the_range(call, seed) -> None:
    with pytest.raises(ConfigError, match=r"seed must be (an integer )?in 0\.\.=18446744073709551615, got") as exc:
        call(seed)
    assert isinstance(exc.value, ValueError) and not isinstance(exc.value, OverflowError | TypeError)


@pytest.mark.parametrize("call", SEED_CALLS.values(), ids=SEED_CALLS.keys())
@pytest.mark.parametrize("seed", GOOD_SEEDS, ids=repr)
def test_integer_seeds_of_any_integer_type_are_accepted(call, seed) -> None:
    call(seed)


def test_numpy_and_python_seeds_give_the_same_episode() -> None:
    a = _core.Env(TASK, 0).reset(2**64 - 1)
    b = _core.Env(TASK, 0).reset(np.uint64(2**64 - 1))
    assert a.tobytes() == b.tobytes()


@pytest.mark.parametrize("n", [True, 1.0, -1, "2", None, 2**64])
def test_bad_num_envs_are_config_errors(n) -> None:
    with pytest.raises(ConfigError, match="num_envs"):
        _core.VecEnv(TASK, n, 0)


COUNT_CALLS = {
    "Env(variant)": lambda v: _core.Env("rware-tiny-2ag", 0, v),
    "VecEnv.set_fixed_variant": lambda v: _core.VecEnv("rware-tiny-2ag", 2, 0).set_fixed_variant(v),
    "VecEnv.reset_env(index)": lambda i: _reset_vec().reset_env(i, np.zeros((N, D), np.float32)),
    "VecEnv.render_rgb(index)": lambda i: _reset_vec().render_rgb(i),
    "VecEnv.render_text(index)": lambda i: _reset_vec().render_text(i),
    "Env.step_scripted(picks)": lambda p: _core.Env(TASK, 0).step_scripted(np.zeros(N, np.int64), picks=[p]),
}


def _reset_vec() -> _core.VecEnv:
    vec = _core.VecEnv(TASK, 2, 0)
    vec.reset(_vec_obs())
    return vec


@pytest.mark.parametrize("call", COUNT_CALLS.values(), ids=COUNT_CALLS.keys())
@pytest.mark.parametrize("value", [True, -1, 1.5, "1", 2**70], ids=repr)
def test_bad_counts_and_indices_are_config_errors(call, value) -> None:
    with pytest.raises(ConfigError, match=r"(variant|index|picks\[0\]) must be|variant .* does not exist"):
        call(value)


def test_an_env_index_out_of_range_names_the_valid_indices() -> None:
    with pytest.raises(ConfigError, match=r"index must be in 0\.\.=1 \(the env indices\), got 2"):
        _reset_vec().render_text(2)
    assert _reset_vec().render_text(np.int64(1))


@pytest.mark.parametrize("task_id", [None, 3, b"lbf-8x8-2p-2f", ["lbf-8x8-2p-2f"]], ids=repr)
def test_a_task_id_that_is_not_a_string_lists_where_the_ids_are(task_id) -> None:
    calls = [
        lambda: _core.Env(task_id),
        lambda: _core.VecEnv(task_id, 2),
        lambda: _core.task_info(task_id),
        lambda: envs.make(task_id),
    ]
    for call in calls:
        with pytest.raises(UnknownTaskError, match="task id must be a string") as exc:
            call()
        msg = str(exc.value)
        assert "mate.envs.list_tasks()" in msg and "lbf-8x8-2p-2f" in msg, msg


# ---------------------------------------------------------------------------------------------
# Threads


def test_the_classes_document_that_they_are_not_thread_safe() -> None:
    for cls in (_core.Env, _core.VecEnv):
        doc = " ".join((cls.__doc__ or "").lower().split())
        assert "not thread-safe" in doc and "per thread" in doc and "in use by another thread" in doc, doc


def _run_threads(target, n: int = 4) -> None:
    threads = [threading.Thread(target=target) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def test_concurrent_vector_steps_are_a_typed_error_not_already_borrowed() -> None:
    e, task = 256, "rware-small-4ag"  # a step takes a while: the threads overlap
    vec = _core.VecEnv(task, e, 0)
    n, d = vec.n_agents, vec.obs_dim
    vec.reset(np.zeros((e, n, d), np.float32), 1)
    barrier = threading.Barrier(4)
    failures: list[BaseException] = []
    done = []

    def work() -> None:
        bufs = [
            np.zeros((e, n, d), np.float32),
            np.zeros((e, n), np.float32),
            np.zeros(e, bool),
            np.zeros(e, bool),
            np.zeros((e, n, d), np.float32),
        ]
        acts = np.ones((e, n), np.int64)
        barrier.wait()
        for _ in range(20):
            try:
                vec.step(acts, *bufs)
                done.append(1)
            except Exception as err:  # noqa: BLE001 - every failure is inspected below
                failures.append(err)

    _run_threads(work)
    assert done, "at least one step ran"
    for err in failures:
        assert isinstance(err, LifecycleError), repr(err)
        assert "in use by another thread" in str(err) and "one env per thread" in str(err), str(err)
    # the env is whole: the refused calls changed nothing, and it steps on
    vec.step(np.ones((e, n), np.int64), *_bufs(e, n, d))


def _bufs(e: int, n: int, d: int) -> list[np.ndarray]:
    return [
        np.zeros((e, n, d), np.float32),
        np.zeros((e, n), np.float32),
        np.zeros(e, bool),
        np.zeros(e, bool),
        np.zeros((e, n, d), np.float32),
    ]


def test_shared_buffers_in_use_by_another_call_say_so() -> None:
    # two vector envs, one set of buffers, stepped from two threads at once
    e, task = 256, "rware-small-4ag"
    a, b = _core.VecEnv(task, e, 0), _core.VecEnv(task, e, 1)
    n, d = a.n_agents, a.obs_dim
    bufs = _bufs(e, n, d)
    a.reset(bufs[0])
    b.reset(bufs[0])
    barrier = threading.Barrier(2)
    failures: list[BaseException] = []

    def work(vec: _core.VecEnv) -> None:
        barrier.wait()
        for _ in range(20):
            try:
                vec.step(np.ones((e, n), np.int64), *bufs)
            except Exception as err:  # noqa: BLE001 - inspected below
                failures.append(err)

    threads = [threading.Thread(target=work, args=(v,)) for v in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for err in failures:
        assert isinstance(err, errors.BufferError) and "another call is writing into it" in str(err), repr(err)


def test_concurrent_single_env_calls_never_raise_already_borrowed() -> None:
    env = _core.Env(TASK, 0)
    env.reset(0)
    failures: list[BaseException] = []

    def work() -> None:
        for _ in range(300):
            try:
                _, _, term, trunc = env.step(np.zeros(N, np.int64))
                if term or trunc:
                    env.reset()
                env.get_state()
                env.render_text()
            except Exception as err:  # noqa: BLE001 - inspected below
                failures.append(err)

    _run_threads(work)
    for err in failures:
        assert isinstance(err, errors.MateError) and "Already borrowed" not in str(err), repr(err)


# ---------------------------------------------------------------------------------------------
# set_state


def _running() -> _core.Env:
    env = _core.Env(TASK, 3)
    env.reset()
    for _ in range(4):
        env.step(np.array([1, 4]))
    return env


def _same(a: _core.Env, b: _core.Env) -> None:
    assert a.get_state() == b.get_state()
    assert a.obs().tobytes() == b.obs().tobytes()
    assert (a.variant, a.episode_length, a.episode_returns) == (b.variant, b.episode_length, b.episode_returns)
    for _ in range(60):  # through the end of the episode
        ra, rb = a.step(np.array([2, 3])), b.step(np.array([2, 3]))
        assert ra[0].tobytes() == rb[0].tobytes() and ra[1].tobytes() == rb[1].tobytes() and ra[2:] == rb[2:]
        if ra[2] or ra[3]:
            break


BAD_FIELDS = [
    ("episode_length", 10**6),
    ("episode_length", 2**32 - 1),
    ("episode_length", 2**32),
    ("episode_length", 51),
    ("episode_length", -1),
    ("episode_length", 1.5),
    ("episode_length", True),
    ("episode_length", "4"),
    ("episode_length", None),
    ("episode_returns", [0.0, "x"]),
    ("episode_returns", [0.0]),
    ("rng", ["0", "0", "0", "0"]),
    ("rng", ["-1", "2", "3", "4"]),
    ("variant", 1),
    ("phase", "closed"),
    ("env", None),
]


@pytest.mark.parametrize(("key", "value"), BAD_FIELDS, ids=lambda v: repr(v))
def test_a_refused_state_leaves_the_env_exactly_as_it_was(key, value) -> None:
    env, twin = _running(), _running()
    bad = copy.deepcopy(env.get_state())
    bad[key] = value
    with pytest.raises(StateError, match=key):
        env.set_state(bad)
    _same(env, twin)


@pytest.mark.parametrize("player", [{"pos": [8, 0], "level": 1}, {"pos": [-1, 0], "level": 1}, {"pos": [0, 0], "level": 0}])
def test_positions_and_levels_out_of_range_are_refused(player) -> None:
    env, twin = _running(), _running()
    bad = copy.deepcopy(env.get_state())
    bad["env"]["players"][0] = player
    with pytest.raises(StateError):
        env.set_state(bad)
    _same(env, twin)


def test_the_episode_limit_itself_is_a_valid_episode_length() -> None:
    env = _running()
    state = env.get_state()
    state["episode_length"] = env.episode_limit
    env.set_state(state)
    assert env.episode_length == env.episode_limit


def test_a_vector_state_with_one_bad_env_changes_no_env() -> None:
    vec = _reset_vec()
    twin = _reset_vec()
    states = vec.get_state()
    states[1]["episode_length"] = 2**32 - 1
    with pytest.raises(StateError, match="episode_length"):
        vec.set_state(states)
    assert vec.get_state() == twin.get_state()


# ---------------------------------------------------------------------------------------------
# The module's other arguments


@pytest.mark.parametrize("flag", ["yes", 2, 1, None], ids=repr)
def test_autoreset_is_a_bool(flag) -> None:
    with pytest.raises(ConfigError, match="autoreset must be True or False"):
        _core.VecEnv(TASK, 2, 0, flag)
    assert _core.VecEnv(TASK, 2, 0, np.False_).autoreset is False


@pytest.mark.parametrize("delay", [-1, 2**16, 2**64, True, 1.5], ids=repr)
def test_a_gif_delay_out_of_range_is_a_config_error(tmp_path, delay) -> None:
    with pytest.raises(ConfigError, match=r"delay_cs must be"):
        _core.save_gif(str(tmp_path / "g.gif"), [np.zeros((8, 8, 3), np.uint8)], delay)
    assert not (tmp_path / "g.gif").exists()


def test_a_path_that_is_not_a_path_is_a_config_error(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    for call in (
        lambda: _core.save_gif(None, [np.zeros((8, 8, 3), np.uint8)]),
        lambda: envs.save_gif(None, [np.zeros((8, 8, 3), np.uint8)]),  # type: ignore[arg-type]
        lambda: _core.register_task_file(None),
        lambda: _core.register_task_file(3),
    ):
        with pytest.raises(ConfigError, match="a path must be a str or an os.PathLike, got NoneType None|got int 3"):
            call()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("text", "fmt"), [(None, "toml"), (b"[[task]]", "toml"), ("[[task]]", None), ("[[task]]", "yaml")], ids=repr)
def test_task_text_and_format_must_be_strings(text, fmt) -> None:
    with pytest.raises(errors.TaskFileError):
        _core.register_tasks(text, fmt)


@pytest.mark.parametrize("payload", [None, "x", 3], ids=repr)
def test_a_pickle_payload_that_is_not_bytes_is_a_state_error(payload) -> None:
    for restore in (_core._restore_env, _core._restore_vec_env):
        with pytest.raises(StateError, match="payload must be bytes"):
            restore(payload)
