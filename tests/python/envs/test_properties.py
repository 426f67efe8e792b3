"""Property and fuzz tests: random and malformed input never escapes as anything but a
``MateError`` (never a panic, never a stray builtin), and random play keeps every domain's
invariants."""

from __future__ import annotations

import json

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from conftest import PAPER_TASKS, unique_task_id
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mate import _core, envs
from mate.errors import MateError

TASKS = sorted(PAPER_TASKS)
_SUPPRESS = [HealthCheck.too_slow, HealthCheck.data_too_large]
# database=None: no .hypothesis folder in the checkout; examples stay random across runs.
FAST = settings(max_examples=30, deadline=None, database=None, suppress_health_check=_SUPPRESS)
SLOW = settings(max_examples=8, deadline=None, database=None, suppress_health_check=_SUPPRESS)

F32_01 = float(np.float32(0.1))
F32_11 = float(np.float32(np.float32(0.1) + np.float32(1.0)))


def outcome(f):
    """Run ``f``; return (True, result) or (False, MateError). Anything else (a builtin error,
    or a Rust panic, which PyO3 raises as a BaseException) fails the test."""
    try:
        return True, f()
    except MateError as e:
        assert str(e), "error messages must say what was wrong"
        return False, e
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001 - a PanicException derives from BaseException
        pytest.fail(f"{type(e).__module__}.{type(e).__name__} escaped instead of a MateError: {e}")


_envs: dict[str, _core.Env] = {}


def running(task: str) -> _core.Env:
    """One cached running env per task (fuzzing does not need a fresh one each time)."""
    env = _envs.get(task)
    if env is None:
        env = _envs[task] = _core.Env(task, 0)
        env.reset()
    if env.get_state()["phase"] != "running":
        env.reset()
    return env


# ---------------------------------------------------------------------------------------------
# Malformed input

INT_DTYPES = [np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64]
OTHER_DTYPES = [np.float16, np.float32, np.float64, np.bool_, np.complex64, ">i4", ">i8", "<U3", "S2"]


def action_arrays(n: int) -> st.SearchStrategy:
    shapes = st.one_of(st.just((n,)), hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=6))
    ints = hnp.arrays(st.sampled_from(INT_DTYPES), shapes)
    small_ints = hnp.arrays(st.sampled_from(INT_DTYPES), st.just((n,)), elements=st.integers(0, 7))
    others = hnp.arrays(st.sampled_from(OTHER_DTYPES).map(np.dtype), shapes)
    pyobjs = st.one_of(
        st.lists(st.integers(min_value=-(2**70), max_value=2**70), min_size=0, max_size=n + 2),
        st.lists(st.integers(0, 6), min_size=n, max_size=n),
        st.lists(st.one_of(st.floats(allow_nan=True), st.booleans(), st.none(), st.text(max_size=2)), max_size=n + 1),
        st.none(),
        st.text(max_size=5),
        st.integers(),
        st.floats(),
        st.dictionaries(st.text(max_size=3), st.integers(), max_size=3),
    )
    return st.one_of(ints, small_ints, small_ints, others, pyobjs)


def is_valid(actions, n: int, k: int) -> bool | None:
    """True/False where the contract is clear, None where either answer is acceptable."""
    if isinstance(actions, np.ndarray):
        if actions.dtype.kind in "iu" and actions.dtype.isnative:
            return actions.shape == (n,) and bool(((actions >= 0) & (actions < k)).all())
        if actions.dtype.kind in "fbcUS":
            return False
        return None
    if isinstance(actions, list) and all(type(a) is int for a in actions):
        return len(actions) == n and all(0 <= a < k for a in actions)
    if isinstance(actions, type(None) | str | int | float | dict):
        return False
    return None


@FAST
@given(task=st.sampled_from(TASKS), data=st.data())
def test_random_and_malformed_core_actions(task, data):
    env = running(task)
    n, k = env.n_agents, env.n_actions
    actions = data.draw(action_arrays(n))
    before = env.get_state()
    ok, _ = outcome(lambda: env.step(actions))
    expected = is_valid(actions, n, k)
    if expected is not None:
        assert ok == expected, (actions, ok)
    if not ok:
        assert env.get_state() == before


@FAST
@given(task=st.sampled_from(TASKS), data=st.data())
def test_random_and_malformed_vector_actions(task, data):
    vec = envs.VecEnv(task, 2, seed=data.draw(st.integers(0, 2**32)))
    vec.reset()
    shape = st.one_of(st.just((2, vec.n_agents)), hnp.array_shapes(min_dims=0, max_dims=3, max_side=5))
    actions = data.draw(
        st.one_of(
            hnp.arrays(st.sampled_from(INT_DTYPES), shape),
            hnp.arrays(st.sampled_from(INT_DTYPES), st.just((2, vec.n_agents)), elements=st.integers(0, 6)),
            hnp.arrays(st.sampled_from(OTHER_DTYPES).map(np.dtype), shape),
            st.none(),
            st.lists(st.integers(0, 6), max_size=4),
        )
    )
    before, obs = vec.get_state(), vec.obs.copy()
    ok, _ = outcome(lambda: vec.step(actions))
    if isinstance(actions, np.ndarray) and actions.dtype.kind in "iu" and actions.dtype.isnative:
        assert ok == (actions.shape == (2, vec.n_agents) and bool(((actions >= 0) & (actions < vec.n_actions)).all()))
    if not ok:
        assert vec.get_state() == before
        np.testing.assert_array_equal(vec.obs, obs)


@FAST
@given(task=st.sampled_from(TASKS), data=st.data())
def test_random_and_malformed_parallel_env_actions(task, data):
    env = envs.make(task, seed=data.draw(st.integers(0, 1000)))
    env.reset()
    value = st.one_of(
        st.integers(0, env.info.n_actions - 1),
        st.integers(min_value=-(2**66), max_value=2**66),
        st.sampled_from([2**31, 2**63 - 1, 2**63, 2**64, -(2**63) - 1]),
        st.sampled_from([np.int64(1), np.uint8(2), np.int16(-1), np.uint64(2**64 - 1), np.float64(1.0), np.bool_(False)]),
        st.floats(),
        st.booleans(),
        st.none(),
        st.text(max_size=2),
        hnp.arrays(st.sampled_from(INT_DTYPES), hnp.array_shapes(max_dims=2, max_side=3)),
    )
    keys = st.sampled_from(env.possible_agents + ["agent_99", "", "AGENT_0"])
    actions = data.draw(st.one_of(st.dictionaries(keys, value, max_size=6), st.fixed_dictionaries(dict.fromkeys(env.agents, value))))
    before = env.get_state()
    ok, _ = outcome(lambda: env.step(actions))
    valid = set(actions) == set(env.possible_agents) and all(
        isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_) and 0 <= v < env.info.n_actions for v in actions.values()
    )
    assert ok == valid, actions
    if not ok:
        assert env.get_state() == before


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(min_value=-(2**70), max_value=2**70), st.floats(), st.text(max_size=6)),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=5)),
    max_leaves=20,
)


def _mutate(state, data):
    """Replace one random leaf or subtree of a JSON value."""
    if isinstance(state, dict) and state and data.draw(st.booleans()):
        key = data.draw(st.sampled_from(sorted(state)))
        return {**state, key: _mutate(state[key], data)}
    if isinstance(state, list) and state and data.draw(st.booleans()):
        i = data.draw(st.integers(0, len(state) - 1))
        return state[:i] + [_mutate(state[i], data)] + state[i + 1 :]
    return data.draw(json_values)


@FAST
@given(task=st.sampled_from(TASKS), data=st.data())
def test_random_states_only_raise_state_errors(task, data):
    env = running(task)
    before = env.get_state()
    full = _mutate(before, data)
    ok, _ = outcome(lambda: env.set_state(full))
    if not ok:
        assert env.get_state() == before
    else:  # whatever was accepted must be a usable, self-consistent state
        outcome(lambda: env.step(np.zeros(env.n_agents, dtype=np.int64)))
        json.dumps(env.get_state())
    env2 = running(task)
    before2 = env2.get_state()
    dom = _mutate(env2.get_env_state(), data)
    ok, _ = outcome(lambda: env2.set_env_state(dom))
    if not ok:
        assert env2.get_state() == before2
    else:
        outcome(lambda: env2.step(np.zeros(env2.n_agents, dtype=np.int64)))
        outcome(env2.render_rgb)
        outcome(env2.render_text)


@FAST
@given(text=st.one_of(st.text(max_size=200), json_values.map(json.dumps)), fmt=st.sampled_from(["toml", "json", "yaml", ""]))
def test_random_task_text_only_raises_task_file_errors(text, fmt):
    ok, _ = outcome(lambda: envs.register_tasks(text, format=fmt))
    assert not ok


def _layouts(draw) -> str:
    w = draw(st.integers(1, 9))
    h = draw(st.integers(1, 8))
    alphabet = st.sampled_from(list("xX.gG") * 3 + [" ", "#", "\t", "1"])
    rows = [draw(st.text(alphabet, min_size=max(0, w - 1), max_size=w + 1)) for _ in range(h)]
    return "\n".join(rows)


@SLOW
@given(data=st.data())
def test_random_user_tasks_never_panic(data):
    """Random task definitions either load (and then play) or give a TaskFileError / LayoutError."""
    family = data.draw(st.sampled_from(["rware", "lbf", "bpush", "mpe"]))
    tid = unique_task_id("fuzz")
    if family == "rware":
        entry = {"env": "rware", "id": tid, "n_agents": data.draw(st.integers(0, 5))}
        if data.draw(st.booleans()):
            entry["layouts"] = [_layouts(data.draw) for _ in range(data.draw(st.integers(0, 2)))]
        else:
            entry["column_heights"] = data.draw(st.lists(st.integers(0, 6), max_size=2))
            entry["size"] = data.draw(st.sampled_from(["tiny", "small", "medium", "large", "huge"]))
        if data.draw(st.booleans()):
            entry["sensor_range"] = data.draw(st.integers(0, 4))
    elif family == "lbf":
        entry = {
            "env": "lbf",
            "id": tid,
            "size": data.draw(st.integers(0, 12)),
            "players": data.draw(st.integers(0, 6)),
            "foods": data.draw(st.integers(0, 8)),
            "coop": data.draw(st.booleans()),
            "penalty": data.draw(st.floats(-1, 1)),
        }
    elif family == "bpush":
        entry = {"env": "bpush", "id": tid, "size": data.draw(st.integers(0, 10)), "n_agents": data.draw(st.integers(0, 4))}
        if data.draw(st.booleans()):
            entry["push_direction"] = data.draw(st.integers(0, 5))
    else:
        entry = {"env": "mpe", "id": tid, "collision_pen": data.draw(st.floats(-10, 100)), "n_agents": data.draw(st.integers(0, 6))}
    if data.draw(st.booleans()):
        entry["max_steps"] = data.draw(st.integers(0, 30))
    ok, _ = outcome(lambda: envs.register_tasks(json.dumps({"task": [entry]}), format="json"))
    if not ok:
        return
    info = envs.task_info(tid)
    vec = envs.VecEnv(tid, 2, seed=data.draw(st.integers(0, 100)))
    vec.reset()
    rng = np.random.default_rng(0)
    for _ in range(min(3 * max(info.episode_limit, 1), 80)):
        vec.step(rng.integers(0, info.n_actions, size=(2, info.n_agents)))
        assert np.isfinite(vec.obs).all() and np.isfinite(vec.rewards).all()
    assert vec.render(0).ndim == 3 and vec.render_text(1)


# ---------------------------------------------------------------------------------------------
# Invariants under random play


def _biased_actions(rng: np.random.Generator, n: int, k: int, bias: np.ndarray) -> np.ndarray:
    return np.array([rng.choice(k, p=bias) for _ in range(n)], dtype=np.int64)


def check_rware(prev: dict, cur: dict, rewards: np.ndarray, obs: np.ndarray) -> None:
    w, h = cur["width"], cur["height"]
    layout = cur["layout"]
    n_shelf_cells = sum(row.lower().count("x") for row in layout)
    agents = cur["agents"]
    cells = [tuple(a["pos"]) for a in agents]
    assert all(0 <= x < w and 0 <= y < h for x, y in cells)
    assert len(set(cells)) == len(cells), "one agent per cell"
    shelves = [tuple(p) for p in cur["shelves"]]
    assert len(shelves) == n_shelf_cells == len(prev["shelves"]), "shelves are conserved"
    assert len(set(shelves)) == len(shelves), "shelves are in distinct cells"
    assert all(0 <= x < w and 0 <= y < h for x, y in shelves)
    carried = [a["carrying"] for a in agents if a["carrying"] is not None]
    assert len(set(carried)) == len(carried), "a shelf has one carrier"
    for a in agents:
        if a["carrying"] is not None:
            assert tuple(cur["shelves"][a["carrying"]]) == tuple(a["pos"]), "a carried shelf is at its carrier"
    for i, p in enumerate(shelves):
        if i not in carried:
            assert layout[p[1]][p[0]].lower() == "x", "standing shelves are only on shelf locations"
    req = cur["requests"]
    assert len(req) == len(set(req)) == len(agents) and all(0 <= r < len(shelves) for r in req)
    assert cur["step"] == prev["step"] + 1
    goals = {tuple(g) for g in cur["goals"]}
    for i, (a, b) in enumerate(zip(prev["agents"], agents, strict=True)):
        dx, dy = b["pos"][0] - a["pos"][0], b["pos"][1] - a["pos"][1]
        assert abs(dx) + abs(dy) <= 1
        if (dx, dy) != (0, 0):
            assert a["dir"] == b["dir"] and (dx, dy) == [(0, -1), (0, 1), (-1, 0), (1, 0)][a["dir"]], "moves go forward"
        if a["dir"] != b["dir"]:
            assert (dx, dy) == (0, 0)
        assert rewards[i] in (0.0, 1.0)
        if rewards[i] == 1.0:
            assert tuple(b["pos"]) in goals and b["carrying"] is not None and b["carrying"] in prev["requests"]
        # observation features agree with the state
        o = obs[i]
        assert set(np.unique(o)) <= {0.0, 1.0}
        np.testing.assert_array_equal(o[125:129], np.eye(4)[b["dir"]])
        assert o[129] == (layout[b["pos"][1]][b["pos"][0]].lower() in ".g")
        assert o[130] == (b["carrying"] is not None)
        assert o[2 * 25 + 12] == 1.0 and o[4 * 25 + 12] == 0.0, "the agent sees itself, its own cell is not accessible"
        assert o[12] == (tuple(b["pos"]) in shelves)


def check_lbf(prev: dict, cur: dict, rewards: np.ndarray, obs: np.ndarray, penalty: float, high: float) -> None:
    w, h = cur["width"], cur["height"]
    pcells = [tuple(p["pos"]) for p in cur["players"]]
    assert all(0 <= x < w and 0 <= y < h for x, y in pcells)
    assert [p["level"] for p in cur["players"]] == [p["level"] for p in prev["players"]]
    prev_food = {tuple(f["pos"]): f["level"] for f in prev["foods"]}
    food = {tuple(f["pos"]): f["level"] for f in cur["foods"]}
    assert len(food) <= len(prev_food), "food never grows"
    assert all(prev_food.get(p) == lv for p, lv in food.items()), "remaining food keeps its cell and level"
    assert not set(pcells) & set(food), "players never stand on food"
    for a, b in zip(prev["players"], cur["players"], strict=True):
        assert abs(a["pos"][0] - b["pos"][0]) + abs(a["pos"][1] - b["pos"][1]) <= 1
    assert all(r >= -penalty - 1e-12 for r in rewards) and all(r <= 1.0 + 1e-9 for r in rewards)
    if (rewards > 0).any():
        assert len(food) < len(prev_food), "a positive reward means some food was loaded"
    assert cur["step"] == prev["step"] + 1
    assert (obs >= 0).all() and (obs <= high).all()
    for i in range(len(cur["players"])):
        assert obs[i][12] >= 1 and obs[i][50 + 12] == 0, "own level at the centre, own cell not accessible"


def check_bpush(prev: dict, cur: dict, rewards: np.ndarray, obs: np.ndarray, penalty: float, term: bool) -> None:
    w, h = cur["width"], cur["height"]
    cells = [tuple(a["pos"]) for a in cur["agents"]]
    boulder = {tuple(c) for c in cur["boulder"]["cells"]}
    assert all(0 <= x < w and 0 <= y < h for x, y in cells)
    assert len(set(cells)) == len(cells), "agents in distinct cells"
    assert not set(cells) & boulder, "agents never stand on the boulder"
    assert len(boulder) == len(cur["agents"]) and all(0 <= x < w and 0 <= y < h for x, y in boulder)
    xs, ys = {x for x, _ in boulder}, {y for _, y in boulder}
    assert len(xs) == 1 or len(ys) == 1, "the boulder is a straight segment"
    assert cur["push_direction"] == prev["push_direction"]
    moved = boulder != {tuple(c) for c in prev["boulder"]["cells"]}
    allowed = {0.0, -float(np.float32(penalty)), F32_01, F32_11}
    assert set(rewards.tolist()) <= allowed, rewards
    if moved:
        assert len(set(rewards.tolist())) == 1 and rewards[0] in (F32_01, F32_11), "a push rewards every agent alike"
    else:
        assert all(r in (0.0, -float(np.float32(penalty))) for r in rewards)
    assert term == (moved and boulder == {tuple(g) for g in cur["goal"]})
    for i in range(len(cells)):
        np.testing.assert_array_equal(obs[i][:4], np.eye(4)[cur["push_direction"]])
        assert obs[i][4 + 40] == 1.0 and set(np.unique(obs[i])) <= {0.0, 1.0}


def check_mpe(prev: dict, cur: dict, rewards: np.ndarray, obs: np.ndarray, pen: float) -> None:
    for a in cur["agents"]:
        assert np.isfinite(a["pos"]).all() and np.isfinite(a["vel"]).all()
    assert cur["landmarks"] == prev["landmarks"], "landmarks do not move"
    assert np.isfinite(obs).all() and np.isfinite(rewards).all()
    assert (rewards <= -0.5 * pen + 1e-12).all(), "every agent collides with itself"
    for i, a in enumerate(cur["agents"]):
        np.testing.assert_array_equal(obs[i][0:2], np.float32(a["vel"]))
        np.testing.assert_array_equal(obs[i][2:4], np.float32(a["pos"]))
    assert cur["step"] == prev["step"] + 1


BIASES = {
    "rware": [np.full(5, 0.2), np.array([0.05, 0.55, 0.1, 0.1, 0.2])],
    "lbf": [np.full(6, 1 / 6), np.array([0.05, 0.15, 0.15, 0.15, 0.15, 0.35])],
    "bpush": [np.full(4, 0.25), np.array([0.7, 0.1, 0.1, 0.1])],
    "mpe": [np.full(5, 0.2), np.array([0.1, 0.6, 0.1, 0.1, 0.1])],
}


@SLOW
@given(task=st.sampled_from(TASKS), seed=st.integers(0, 2**40), bias=st.integers(0, 1))
def test_invariants_under_random_play(task, seed, bias):
    env = envs.make(task, seed=seed)
    core = env._env
    info = env.info
    cfg = info.variant_configs[0]
    p = BIASES[info.family][bias]
    rng = np.random.default_rng(seed)
    core.reset()
    prev = core.get_env_state()
    total_positive = 0.0
    steps = 400 if info.family == "rware" else 150
    for _ in range(steps):
        acts = _biased_actions(rng, info.n_agents, info.n_actions, p)
        obs, rewards, term, trunc = core.step(acts)
        cur = core.get_env_state()
        if info.family == "rware":
            check_rware(prev, cur, rewards, obs)
            assert not term and trunc == (cur["step"] == 500)
        elif info.family == "lbf":
            check_lbf(prev, cur, rewards, obs, cfg["penalty"], info.obs_high)
            total_positive += rewards[rewards > 0].sum()
            assert term == (len(cur["foods"]) == 0)
            assert trunc == (not term and cur["step"] == 50)
        elif info.family == "bpush":
            check_bpush(prev, cur, rewards, obs, cfg["penalty"], term)
            assert trunc == (not term and core.episode_length == 50)
        else:
            check_mpe(prev, cur, rewards, obs, cfg["collision_pen"])
            assert not term and trunc == (cur["step"] == 25)
        assert core.episode_length <= info.episode_limit
        if term or trunc:
            assert total_positive <= 1.0 + 1e-9, "LBF rewards are normalised to at most 1 per episode"
            total_positive = 0.0
            core.reset()
            cur = core.get_env_state()
        prev = cur
