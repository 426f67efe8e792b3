"""The Python API of ``mate.envs``: registry, spaces, bad input, task files, the vector env,
rendering and the ``mate`` command."""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pytest
from conftest import PAPER_TASKS, unique_task_id
from gymnasium import spaces

import mate.cli
from mate import _core, envs, errors
from mate.errors import (
    ConfigError,
    InvalidActionError,
    LayoutError,
    LifecycleError,
    MateError,
    StateError,
    TaskFileError,
    UnknownTaskError,
)

ONE_PER_FAMILY = ["rware-tiny-2ag", "lbf-8x8-2p-2f", "bpush-small-2ag", "mpe-navigation-pen1"]


def _running(task: str, seed: int = 0, steps: int = 7) -> envs.MateParallelEnv:
    """A PettingZoo env a few random steps into an episode."""
    env = envs.make(task, seed=seed)
    env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        env.step({a: int(rng.integers(env.info.n_actions)) for a in env.agents})
    return env


# ---------------------------------------------------------------------------------------------
# Registry


def test_list_tasks_has_every_paper_task_with_its_sizes():
    tasks = {t.id: t for t in envs.list_tasks()}
    builtin = {i for i, t in tasks.items() if t.source == "builtin"}
    assert builtin == set(PAPER_TASKS), f"extra {builtin - set(PAPER_TASKS)}, missing {set(PAPER_TASKS) - builtin}"
    for tid, (n, d, k, limit, n_variants) in PAPER_TASKS.items():
        t = tasks[tid]
        assert (t.n_agents, t.obs_dim, t.n_actions, t.episode_limit, t.n_variants) == (n, d, k, limit, n_variants), tid
        assert t.family == tid.split("-")[0]
        assert len(t.variant_configs) == t.n_variants and len(set(t.variants)) == t.n_variants
        assert all(c["env"] == t.family for c in t.variant_configs)
        assert t.description
        assert envs.task_info(tid) == t
    ids = [t.id for t in envs.list_tasks()]
    assert ids == sorted(ids)


def test_paper_task_parameters():
    def cfgs(tid):
        return envs.task_info(tid).variant_configs

    for size, rows in [("tiny", 1), ("small", 2)]:
        for n in (2, 4):
            gen = [c["layout"]["generated"] for c in cfgs(f"rware-{size}-{n}ag")]
            assert [g["column_height"] for g in gen] == list(range(3, 11))
            assert all(g["shelf_rows"] == rows and g["shelf_columns"] == 3 for g in gen)
            assert all(c["sensor_range"] == 2 and c["n_agents"] == n and c["max_steps"] == 500 for c in cfgs(f"rware-{size}-{n}ag"))
    for n in (2, 4):
        for k, c in enumerate(cfgs(f"rware-corridor-{n}ag"), start=1):
            rows = c["layout"]["text"].split("\n")
            assert rows == [".....", "xx.xx", *["x...x"] * k, "xx.xx", ".....", "..g.."]
    one = [c["layout"]["text"].split("\n") for c in cfgs("rware-wide-onesided")]
    both = [c["layout"]["text"].split("\n") for c in cfgs("rware-wide-both")]
    for h, rows in zip(range(3, 11), one[:8], strict=True):
        assert rows[1 : h + 1] == [".xx................."] * h and len(rows) == h + 3
    for h, rows in zip(range(3, 11), one[8:], strict=True):
        assert rows[1 : h + 1] == [".................xx."] * h
    for h, rows in zip(range(3, 11), both, strict=True):
        assert rows[1 : h + 1] == [".xx..............xx."] * h and rows[-1] == ".........gg........."
    for tid in PAPER_TASKS:
        if tid.startswith("lbf-"):
            (c,) = cfgs(tid)
            m = re.fullmatch(r"lbf-(\d+)x\d+-(\d)p-(\d)f(-coop|-pen)?", tid)
            assert (c["size"], c["players"], c["max_food"]) == (int(m[1]), int(m[2]), int(m[3]))
            assert c["force_coop"] == (m[4] == "-coop") and c["penalty"] == (0.1 if m[4] == "-pen" else 0.0)
            assert c["sight"] == 2 and c["max_episode_steps"] == 50
        if tid.startswith("bpush-"):
            (c,) = cfgs(tid)
            assert c["size"] == {"small": 8, "medium": 12, "large": 20}[tid.split("-")[1]]
            assert c["penalty"] == pytest.approx(0.01 if "-pen-" in tid else 0.0) and c["n_agents"] == 2
        if tid.startswith("mpe-"):
            (c,) = cfgs(tid)
            assert c["collision_pen"] == float(tid.removeprefix("mpe-navigation-pen")) and c["n_agents"] == 3
            assert c["landmark_range"] == 2.0 and c["local_ratio"] == 0.5


@pytest.mark.parametrize("task", sorted(PAPER_TASKS))
def test_make_spaces_and_first_observation(task):
    n, d, k, limit, _ = PAPER_TASKS[task]
    env = envs.make(task, seed=3)
    assert env.possible_agents == [f"agent_{i}" for i in range(n)]
    assert env.agents == []
    obs, infos = env.reset()
    assert env.agents == env.possible_agents
    assert set(obs) == set(infos) == set(env.agents)
    for a in env.agents:
        box, disc = env.observation_space(a), env.action_space(a)
        assert isinstance(box, spaces.Box) and box.shape == (d,) and box.dtype == np.float32
        assert isinstance(disc, spaces.Discrete) and disc.n == k
        assert obs[a].shape == (d,) and obs[a].dtype == np.float32
        assert box.contains(obs[a]), (task, a)
        assert 0 <= infos[a]["variant"] < env.info.n_variants
    core = env._env
    assert (core.n_agents, core.obs_dim, core.n_actions, core.episode_limit) == (n, d, k, limit)
    assert core.obs().shape == (n, d) and core.obs().dtype == np.float32
    assert env.state().shape == (n * d,)


# ---------------------------------------------------------------------------------------------
# Bad input: typed exception, also the builtin, and the env state unchanged


BAD_CORE_ACTIONS = {
    "out of range": lambda n, k: np.full(n, k, dtype=np.int64),
    "far out of range": lambda n, k: np.array([0] * (n - 1) + [10**9], dtype=np.int64),
    "negative": lambda n, k: np.array([0] * (n - 1) + [-1], dtype=np.int64),
    "negative int8": lambda n, k: np.full(n, -3, dtype=np.int8),
    "uint64 above int64": lambda n, k: np.array([2**63 + 1] + [0] * (n - 1), dtype=np.uint64),
    "too few": lambda n, k: np.zeros(n - 1, dtype=np.int64),
    "too many": lambda n, k: np.zeros(n + 1, dtype=np.int64),
    "2-d": lambda n, k: np.zeros((1, n), dtype=np.int64),
    "scalar": lambda n, k: np.int64(0),
    "float64": lambda n, k: np.zeros(n, dtype=np.float64),
    "float32": lambda n, k: np.zeros(n, dtype=np.float32),
    "bool": lambda n, k: np.zeros(n, dtype=bool),
    "list of floats": lambda n, k: [0.0] * n,
    "string": lambda n, k: "0" * n,
    "None": lambda n, k: None,
}


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
@pytest.mark.parametrize("what", sorted(BAD_CORE_ACTIONS))
def test_bad_actions_raise_invalid_action_and_leave_state_unchanged(task, what):
    env = _running(task)
    core = env._env
    before, obs_before = core.get_state(), core.obs()
    bad = BAD_CORE_ACTIONS[what](core.n_agents, core.n_actions)
    with pytest.raises(InvalidActionError) as exc:
        core.step(bad)
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, MateError)
    assert str(exc.value)
    assert core.get_state() == before
    np.testing.assert_array_equal(core.obs(), obs_before)
    with pytest.raises(InvalidActionError):
        core.step_scripted(bad)
    assert core.get_state() == before
    # the env still works afterwards
    core.step(np.zeros(core.n_agents, dtype=np.int64))


def test_invalid_action_message_says_what_is_valid():
    core = _running("lbf-8x8-2p-2f")._env
    with pytest.raises(InvalidActionError, match=r"7.*agent 1.*0\.\.=5"):
        core.step(np.array([0, 7]))
    with pytest.raises(InvalidActionError, match=r"shape.*\[3\].*\[2\]"):
        core.step(np.zeros(3, dtype=np.int64))


BAD_DICT_ACTIONS = {
    "missing agent": lambda acts: {k: v for k, v in list(acts.items())[1:]},
    "unknown agent": lambda acts: {**acts, "agent_99": 0},
    "out of range": lambda acts: {**acts, "agent_0": 99},
    "negative": lambda acts: {**acts, "agent_0": -1},
    "huge int": lambda acts: {**acts, "agent_0": 2**63},
    "huge uint64": lambda acts: {**acts, "agent_0": np.uint64(2**64 - 1)},
    "float": lambda acts: {**acts, "agent_0": 1.0},
    "numpy float": lambda acts: {**acts, "agent_0": np.float32(1)},
    "bool": lambda acts: {**acts, "agent_0": True},
    "array": lambda acts: {**acts, "agent_0": np.array([1])},
    "string": lambda acts: {**acts, "agent_0": "1"},
    "None": lambda acts: {**acts, "agent_0": None},
}


@pytest.mark.parametrize("task", ["rware-tiny-2ag", "mpe-navigation-pen1"])
@pytest.mark.parametrize("what", sorted(BAD_DICT_ACTIONS))
def test_bad_parallel_env_actions(task, what):
    env = _running(task)
    before, agents = env.get_state(), list(env.agents)
    good = dict.fromkeys(env.agents, 0)
    with pytest.raises(InvalidActionError) as exc:
        env.step(BAD_DICT_ACTIONS[what](good))
    assert isinstance(exc.value, ValueError)
    assert env.get_state() == before and env.agents == agents
    env.step(good)


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_numpy_integer_actions_of_any_width_are_accepted(task):
    env = _running(task)
    for dt in (np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64):
        env._env.step(np.ones(env.info.n_agents, dtype=dt))
    env.step({a: np.int32(1) for a in env.agents})


def test_same_actions_in_any_integer_dtype_give_the_same_step():
    a = _running("rware-tiny-4ag")._env
    b = _running("rware-tiny-4ag")._env
    acts = np.array([1, 4, 2, 3])
    ra = a.step(acts.astype(np.int64))
    rb = b.step(acts.astype(np.uint8))
    np.testing.assert_array_equal(ra[0], rb[0])
    assert a.get_state() == b.get_state()


def test_lifecycle_step_before_reset():
    env = envs.make("rware-tiny-2ag", seed=0)
    before = env.get_state()
    with pytest.raises(LifecycleError) as exc:
        env.step({"agent_0": 0, "agent_1": 0})
    assert isinstance(exc.value, RuntimeError) and "reset" in str(exc.value)
    with pytest.raises(LifecycleError):
        env._env.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(LifecycleError):
        env._env.obs()
    assert env.get_state() == before
    vec = envs.VecEnv("lbf-8x8-2p-2f", 2, seed=0)
    vbefore = vec.get_state()
    with pytest.raises(LifecycleError):
        vec.step(np.zeros((2, 2), dtype=np.int64))
    assert vec.get_state() == vbefore


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_lifecycle_step_after_episode_end(task):
    env = envs.make(task, seed=1)
    env.reset()
    zeros = np.zeros(env.info.n_agents, dtype=np.int64)
    done, t = False, 0
    while not done:
        _, _, term, trunc = env._env.step(zeros)
        done, t = term or trunc, t + 1
    assert t <= env.info.episode_limit
    before = env._env.get_state()
    assert before["phase"] == "done"
    with pytest.raises(LifecycleError) as exc:
        env._env.step(zeros)
    assert isinstance(exc.value, RuntimeError) and "reset" in str(exc.value)
    assert env._env.get_state() == before
    env.reset()
    env._env.step(zeros)


def test_parallel_env_after_episode_end_has_no_agents_and_refuses_steps():
    env = envs.make("mpe-navigation-pen1", seed=0)
    env.reset()
    for _ in range(25):
        assert env.agents
        _, _, term, trunc, _ = env.step(dict.fromkeys(env.agents, 0))
    assert all(trunc.values()) and not any(term.values()) and env.agents == []
    with pytest.raises(LifecycleError):
        env.step({})
    with pytest.raises(LifecycleError):
        env.step(dict.fromkeys(env.possible_agents, 0))


def test_lifecycle_after_close():
    env = _running("lbf-8x8-2p-2f")
    env.close()
    assert env.agents == []
    calls = (
        lambda: env._env.step(np.zeros(2, dtype=np.int64)),
        lambda: env.step({}),
        env.reset,
        env._env.render_rgb,
        env._env.render_text,
        env._env.obs,
    )
    for call in calls:
        with pytest.raises(LifecycleError) as exc:
            call()
        assert isinstance(exc.value, RuntimeError) and "closed" in str(exc.value)
    vec = envs.VecEnv("lbf-8x8-2p-2f", 2, seed=0)
    vec.reset()
    vec.close()
    with pytest.raises(LifecycleError):
        vec.step(np.zeros((2, 2), dtype=np.int64))
    with pytest.raises(LifecycleError):
        vec.reset()


def test_unknown_task_is_a_key_error_listing_valid_ids():
    for call in (
        lambda: envs.make("rware-huge-9ag"),
        lambda: envs.VecEnv("rware-huge-9ag", 2),
        lambda: envs.task_info("rware-huge-9ag"),
        lambda: _core.Env("rware-huge-9ag"),
    ):
        with pytest.raises(UnknownTaskError) as exc:
            call()
        assert isinstance(exc.value, KeyError) and isinstance(exc.value, MateError)
        msg = str(exc.value)
        assert "rware-huge-9ag" in msg and "rware-tiny-2ag" in msg and "mpe-navigation-pen50" in msg
        assert not msg.startswith("'"), "the message must not be quoted like a plain KeyError"
    with pytest.raises(KeyError):
        envs.make("")


def test_bad_parameters_raise_config_error():
    with pytest.raises(ConfigError) as exc:
        envs.make("rware-tiny-2ag", variant=8)
    assert isinstance(exc.value, ValueError) and "0..7" in str(exc.value)
    with pytest.raises(ConfigError):
        envs.VecEnv("lbf-8x8-2p-2f", 0)
    with pytest.raises(ConfigError):
        envs.make("lbf-8x8-2p-2f", render_mode="window")
    vec = envs.VecEnv("lbf-8x8-2p-2f", 2, seed=0)
    with pytest.raises(ConfigError):
        vec.set_fixed_variant(1)
    vec.reset()
    with pytest.raises(ConfigError):
        vec.render(2)


def _bad_state_cases(env: envs.MateParallelEnv) -> dict[str, object]:
    good = env.get_state()

    def edit(f):
        s = copy.deepcopy(good)
        f(s)
        return s

    return {
        "not a dict": [1, 2, 3],
        "empty": {},
        "wrong task": edit(lambda s: s.update(task="lbf-8x8-4p-4f" if s["task"] != "lbf-8x8-4p-4f" else "lbf-8x8-2p-2f")),
        "variant out of range": edit(lambda s: s.update(variant=99)),
        "bad rng": edit(lambda s: s.update(rng=["zz"] * 4)),
        "short rng": edit(lambda s: s.update(rng=s["rng"][:2])),
        "bad phase": edit(lambda s: s.update(phase="sleeping")),
        "closed phase": edit(lambda s: s.update(phase="closed")),
        "returns wrong length": edit(lambda s: s.update(episode_returns=[0.0])),
        "missing env": edit(lambda s: s.pop("env")),
        "env not a dict": edit(lambda s: s.update(env=5)),
    }


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_bad_set_state_raises_state_error_and_changes_nothing(task):
    env = _running(task, steps=5)
    before, obs = env.get_state(), env._env.obs()
    for what, bad in _bad_state_cases(env).items():
        with pytest.raises(StateError) as exc:
            env.set_state(bad)
        assert isinstance(exc.value, ValueError), what
        assert env.get_state() == before, what
        np.testing.assert_array_equal(env._env.obs(), obs)


def _domain_state_edits(family: str) -> dict[str, object]:
    if family == "rware":
        return {
            "agent outside the grid": lambda s: s["agents"][0].update(pos=[s["width"], 0]),
            "two agents in one cell": lambda s: s["agents"][1].update(pos=list(s["agents"][0]["pos"])),
            "bad direction": lambda s: s["agents"][0].update(dir=4),
            "duplicate request": lambda s: s.update(requests=[s["requests"][0]] * len(s["requests"])),
            "request not a shelf": lambda s: s["requests"].__setitem__(0, len(s["shelves"])),
            "two shelves in one cell": lambda s: s["shelves"].__setitem__(1, list(s["shelves"][0])),
            "shelf missing": lambda s: s["shelves"].pop(),
            "carried shelf not at carrier": lambda s: s["agents"][0].update(
                carrying=next(i for i, p in enumerate(s["shelves"]) if p != s["agents"][0]["pos"])
            ),
            "layout differs": lambda s: s.update(layout=["." * s["width"]] * s["height"]),
            "step beyond limit": lambda s: s.update(step=501),
            "agents missing": lambda s: s.pop("agents"),
        }
    if family == "lbf":
        return {
            "player outside": lambda s: s["players"][0].update(pos=[s["width"], 0]),
            "negative position": lambda s: s["players"][0].update(pos=[-1, 0]),
            "level 0": lambda s: s["players"][0].update(level=0),
            "too few players": lambda s: s["players"].pop(),
            "food outside": lambda s: s["foods"][0].update(pos=[0, s["height"] + 3]),
        }
    if family == "bpush":
        return {
            "agent on the boulder": lambda s: s["agents"][0].update(pos=list(s["boulder"]["cells"][0])),
            "agent outside": lambda s: s["agents"][0].update(pos=[s["width"], 0]),
            "agents in one cell": lambda s: s["agents"][1].update(pos=list(s["agents"][0]["pos"])),
            "bad push direction": lambda s: s.update(push_direction=9),
            "too few agents": lambda s: s["agents"].pop(),
        }
    return {
        "too few agents": lambda s: s["agents"].pop(),
        "position not numbers": lambda s: s["agents"][0].update(pos=["a", "b"]),
        "velocity missing": lambda s: s["agents"][0].pop("vel"),
        "landmarks missing": lambda s: s.pop("landmarks"),
        "not finite": lambda s: s["agents"][0].update(pos=[float("inf"), 0.0]),
    }


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_bad_domain_state_raises_state_error_and_changes_nothing(task):
    env = _running(task, steps=3)
    good = env._env.get_env_state()
    before = env.get_state()
    for what, f in _domain_state_edits(env.info.family).items():
        s = copy.deepcopy(good)
        f(s)
        with pytest.raises(StateError):
            env._env.set_env_state(s)
        assert env.get_state() == before, what
        full = copy.deepcopy(before)
        full["env"] = s
        with pytest.raises(StateError):
            env.set_state(full)
        assert env.get_state() == before, what
    env._env.set_env_state(good)  # the unmodified state loads
    assert env._env.get_env_state() == good


def test_set_state_with_values_json_cannot_hold_raises_state_error():
    env = _running("lbf-8x8-2p-2f")
    before = env.get_state()
    bad = copy.deepcopy(before)
    bad["env"]["players"][0]["pos"] = object()
    with pytest.raises(StateError):
        env.set_state(bad)
    assert env.get_state() == before


def test_vec_bad_input_changes_nothing():
    vec = envs.VecEnv("rware-tiny-2ag", 3, seed=0)
    vec.reset()
    vec.step(np.ones((3, 2), dtype=np.int64))
    before, obs = vec.get_state(), vec.obs.copy()
    for bad in (
        np.full((3, 2), 5),
        np.full((3, 2), -1),
        np.zeros((2, 2), dtype=np.int64),
        np.zeros(6, dtype=np.int64),
        np.zeros((3, 2)),
        np.zeros((3, 2), dtype=bool),
    ):
        with pytest.raises(InvalidActionError):
            vec.step(bad)
        assert vec.get_state() == before
        np.testing.assert_array_equal(vec.obs, obs)
    with pytest.raises(InvalidActionError, match="env 2"):
        vec.step(np.array([[0, 0], [0, 0], [0, 9]]))
    with pytest.raises(StateError):
        vec.set_state(before[:2])
    states = copy.deepcopy(before)
    states[2]["env"]["agents"][0]["pos"] = [-5, 0]
    with pytest.raises(StateError):
        vec.set_state(states)  # all or nothing: envs 0 and 1 are not changed either
    assert vec.get_state() == before
    wrong = np.zeros((3, 2, 130), dtype=np.float32)
    with pytest.raises(errors.BufferError):
        vec._core.step(np.zeros((3, 2), dtype=np.int64), wrong, vec.rewards, vec.terminated, vec.truncated, vec.final_obs)
    assert vec.get_state() == before


# ---------------------------------------------------------------------------------------------
# Task files

TOML_TASKS = """
[[task]]
env = "rware"
id = "{p}-rware-text"
description = "two custom layouts"
n_agents = 3
layouts = [\"\"\"
......
.xx.x.
.xx.x.
......
..gg..
\"\"\", \"\"\"
.....
.xxx.
.x.x.
.....
g...g
\"\"\"]

[[task]]
env = "rware"
id = "{p}-rware-gen"
n_agents = 2
size = "small"
column_heights = [2, 4]

[[task]]
env = "lbf"
id = "{p}-lbf"
size = 6
players = 3
foods = 1
coop = true

[[task]]
env = "bpush"
id = "{p}-bpush"
size = 6
penalty = 0.05

[[task]]
env = "mpe"
id = "{p}-mpe"
collision_pen = 1000.0
"""


def _check_user_tasks(p: str, source_contains: str) -> None:
    info = envs.task_info(f"{p}-rware-text")
    assert (info.n_agents, info.obs_dim, info.n_actions, info.n_variants) == (3, 131, 5, 2)
    assert info.description == "two custom layouts" and source_contains in info.source
    e0 = envs.make(f"{p}-rware-text", seed=0, variant=0)
    e0.reset()
    s = e0._env.get_env_state()
    assert s["layout"] == ["......", ".xx.x.", ".xx.x.", "......", "..gg.."] and s["goals"] == [[2, 4], [3, 4]]
    assert len(s["shelves"]) == 6 and len(s["requests"]) == 3
    e1 = envs.make(f"{p}-rware-text", seed=0, variant=1)
    e1.reset()
    assert e1._env.get_env_state()["goals"] == [[0, 4], [4, 4]]

    gen = envs.task_info(f"{p}-rware-gen")
    assert gen.variants == ("ch2", "ch4") and gen.n_agents == 2
    g = envs.make(f"{p}-rware-gen", seed=0, variant=1)
    g.reset()
    gs = g._env.get_env_state()
    assert (gs["width"], gs["height"]) == (10, 2 * 4 + 4) and len(gs["shelves"]) == 10 * 4

    lbf = envs.make(f"{p}-lbf", seed=0)
    lbf.reset()
    ls = lbf._env.get_env_state()
    assert (ls["width"], ls["height"], len(ls["players"])) == (6, 6, 3) and len(ls["foods"]) <= 1
    # coop: the food's level is the sum of the (three lowest) player levels
    assert all(f["level"] == sum(sorted(q["level"] for q in ls["players"])[:3]) for f in ls["foods"])

    bp = envs.make(f"{p}-bpush", seed=0)
    bp.reset()
    assert bp._env.get_env_state()["width"] == 6 and envs.task_info(f"{p}-bpush").variant_configs[0]["penalty"] == pytest.approx(0.05)

    mpe = envs.make(f"{p}-mpe", seed=0)
    mpe.reset()
    _, rewards, _, _, _ = mpe.step(dict.fromkeys(mpe.agents, 0))
    # every agent collides with itself: reward <= 0.5 * (-1000 * 1)
    assert all(r <= -500.0 for r in rewards.values())
    for tid in (f"{p}-rware-text", f"{p}-rware-gen", f"{p}-lbf", f"{p}-bpush", f"{p}-mpe"):
        vec = envs.VecEnv(tid, 2, seed=1)
        vec.reset()
        vec.step(np.zeros((2, vec.n_agents), dtype=np.int64))


def test_register_task_file_toml(tmp_path):
    p = unique_task_id("toml")
    path = tmp_path / "tasks.toml"
    path.write_text(TOML_TASKS.format(p=p))
    ids = envs.register_task_file(path)
    assert ids == [f"{p}-rware-text", f"{p}-rware-gen", f"{p}-lbf", f"{p}-bpush", f"{p}-mpe"]
    assert set(ids) <= {t.id for t in envs.list_tasks()}
    _check_user_tasks(p, str(path))


def _toml_to_json(p: str) -> str:
    import tomllib

    return json.dumps(tomllib.loads(TOML_TASKS.format(p=p)))


def test_register_task_file_json(tmp_path):
    p = unique_task_id("json")
    path = tmp_path / "tasks.json"
    path.write_text(_toml_to_json(p))
    assert len(envs.register_task_file(path)) == 5
    _check_user_tasks(p, str(path))


def test_register_tasks_text_toml_and_json():
    p = unique_task_id("text")
    assert len(envs.register_tasks(TOML_TASKS.format(p=p))) == 5
    _check_user_tasks(p, "<text>")
    q = unique_task_id("textjson")
    assert len(envs.register_tasks(_toml_to_json(q), format="json")) == 5
    _check_user_tasks(q, "<text>")


def test_cli_tasks_file_option(tmp_path, capsys):
    p = unique_task_id("cli")
    path = tmp_path / "t.toml"
    path.write_text(f'[[task]]\nenv = "lbf"\nid = "{p}"\nsize = 7\nplayers = 2\nfoods = 1\n')
    assert mate.cli.main(["--tasks-file", str(path), "tasks"]) == 0
    assert p in capsys.readouterr().out


def _ids() -> set[str]:
    return {t.id for t in envs.list_tasks()}


BAD_TASK_TEXT = {
    "toml syntax": ("[[task]]\nenv = 'lbf'\nid = = 3\n", "toml", (3, None)),
    "toml unknown field": ("[[task]]\nenv = 'lbf'\nid = '{p}'\nsize = 8\nplayers = 2\nfoods = 2\nfoood = 3\n", "toml", None),
    "toml missing field": ("[[task]]\nenv = 'lbf'\nid = '{p}'\nsize = 8\nplayers = 2\n", "toml", None),
    "toml wrong type": ("[[task]]\nenv = 'lbf'\nid = '{p}'\nsize = 'big'\nplayers = 2\nfoods = 2\n", "toml", None),
    "toml unknown env": ("[[task]]\nenv = 'chess'\nid = '{p}'\n", "toml", None),
    "no tasks": ("", "toml", None),
    "json syntax": ('{{"task": [', "json", (1, None)),
    "json syntax later line": ('{{\n "task": [\n  {{"env": }}\n]}}', "json", (3, None)),
    "json not an object": ("[1, 2]", "json", None),
    "bad lbf parameters": ("[[task]]\nenv = 'lbf'\nid = '{p}'\nsize = 2\nplayers = 2\nfoods = 2\n", "toml", None),
    "bad bpush size": ("[[task]]\nenv = 'bpush'\nid = '{p}'\nsize = 1\n", "toml", None),
    "rware both layouts and heights": (
        "[[task]]\nenv = 'rware'\nid = '{p}'\nn_agents = 2\nlayouts = ['..g']\ncolumn_heights = [3]\n",
        "toml",
        None,
    ),
    "rware unknown size": ("[[task]]\nenv = 'rware'\nid = '{p}'\nn_agents = 2\nsize = 'huge'\ncolumn_heights = [3]\n", "toml", None),
    "bad id": ("[[task]]\nenv = 'mpe'\nid = 'has space {p}'\ncollision_pen = 1.0\n", "toml", None),
    "duplicate builtin id": ("[[task]]\nenv = 'mpe'\nid = 'mpe-navigation-pen1'\ncollision_pen = 1.0\n", "toml", None),
    "unknown format": ("[[task]]\nenv = 'mpe'\nid = '{p}'\ncollision_pen = 1.0\n", "yaml", None),
}


@pytest.mark.parametrize("what", sorted(BAD_TASK_TEXT))
def test_malformed_task_text_raises_task_file_error(what):
    text, fmt, where = BAD_TASK_TEXT[what]
    p = unique_task_id("bad")
    before = _ids()
    with pytest.raises(TaskFileError) as exc:
        envs.register_tasks(text.format(p=p), format=fmt)
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, MateError)
    assert str(exc.value)
    if where is not None:
        assert re.search(rf"line {where[0]}\b", str(exc.value)), str(exc.value)
        assert "column" in str(exc.value)
    assert _ids() == before


def test_task_file_is_all_or_nothing(tmp_path):
    p = unique_task_id("aon")
    good = f"[[task]]\nenv = 'lbf'\nid = '{p}-ok'\nsize = 8\nplayers = 2\nfoods = 2\n"
    bad = f"[[task]]\nenv = 'lbf'\nid = '{p}-bad'\nsize = 1\nplayers = 2\nfoods = 2\n"
    dup = f"[[task]]\nenv = 'lbf'\nid = '{p}-ok'\nsize = 9\nplayers = 2\nfoods = 2\n"
    before = _ids()
    for text in (good + bad, good + dup):
        with pytest.raises(TaskFileError):
            envs.register_tasks(text)
        assert _ids() == before
    path = tmp_path / "t.toml"
    path.write_text(good + bad)
    with pytest.raises(TaskFileError) as exc:
        envs.register_task_file(path)
    assert _ids() == before
    assert str(path) in str(exc.value)
    with pytest.raises(TaskFileError):
        envs.register_task_file(tmp_path / "missing.toml")
    yaml = tmp_path / "t.yaml"
    yaml.write_text(good)
    with pytest.raises(TaskFileError, match="extension"):
        envs.register_task_file(yaml)
    assert envs.register_tasks(good) == [f"{p}-ok"]
    with pytest.raises(TaskFileError, match="already registered"):
        envs.register_tasks(good)


# (layout rows, expected line, expected column)
BAD_LAYOUTS = {
    "invalid character": (["....", ".xq.", "..g."], 2, 3),
    "invalid character first row": (["..#.", ".x..", "..g."], 1, 3),
    "ragged row": (["....", ".x.", "..g."], 2, 4),
    "long row": (["....", ".x...", "..g."], 2, 5),
    "no goal": (["....", ".x..", "...."], 1, 1),
}


@pytest.mark.parametrize("what", sorted(BAD_LAYOUTS))
def test_malformed_layout_raises_layout_error_with_line_and_column(what):
    rows, line, column = BAD_LAYOUTS[what]
    p = unique_task_id("layout")
    text = "\n".join(rows)
    before = _ids()
    with pytest.raises(LayoutError) as exc:
        envs.register_tasks(
            json.dumps({"task": [{"env": "rware", "id": p, "n_agents": 2, "layouts": [".xxx\n..g.", text]}]}), format="json"
        )
    e = exc.value
    assert isinstance(e, TaskFileError) and isinstance(e, ValueError) and isinstance(e, MateError)
    assert (e.line, e.column) == (line, column), str(e)
    assert f"line {line}, column {column}" in str(e)
    assert "variant 1" in str(e)
    assert _ids() == before


def test_layout_error_message_lists_valid_cells():
    with pytest.raises(LayoutError) as exc:
        envs.register_tasks(f"[[task]]\nenv = 'rware'\nid = '{unique_task_id('l')}'\nn_agents = 1\nlayouts = [\"xx.\\nxx.\\n.?g\"]\n")
    msg = str(exc.value)
    assert "'?'" in msg and "'x'" in msg and "'.'" in msg and "'g'" in msg


# ---------------------------------------------------------------------------------------------
# Vector env


@pytest.mark.parametrize("task", ONE_PER_FAMILY + ["rware-tiny-4ag"])
def test_vec_buffers_shapes_and_dtypes(task):
    n, d, k, _, _ = PAPER_TASKS[task]
    vec = envs.VecEnv(task, 5, seed=0)
    assert (vec.num_envs, vec.n_agents, vec.obs_dim, vec.n_actions) == (5, n, d, k)
    obs = vec.reset()
    assert obs is vec.obs
    for name, shape, dtype in [
        ("obs", (5, n, d), np.float32),
        ("final_obs", (5, n, d), np.float32),
        ("rewards", (5, n), np.float32),
        ("terminated", (5,), np.bool_),
        ("truncated", (5,), np.bool_),
    ]:
        arr = getattr(vec, name)
        assert arr.shape == shape and arr.dtype == dtype and arr.flags.c_contiguous, name
    assert np.abs(obs).sum() > 0
    out = vec.step(np.zeros((5, n), dtype=np.int64))
    assert out[0] is vec.obs and out[1] is vec.rewards and out[2] is vec.terminated and out[3] is vec.truncated
    # each row equals a single env started from the same state
    for i, s in enumerate(vec.get_state()):
        e = _core.Env(task, 0)
        e.set_state(s)
        np.testing.assert_array_equal(e.obs(), vec.obs[i])
    vec.reset_env(2)
    assert "VecEnv" in repr(vec)


def _mirror(task: str, state: dict) -> _core.Env:
    e = _core.Env(task, 0)
    e.set_state(state)
    return e


@pytest.mark.parametrize("task", ["mpe-navigation-pen1", "lbf-8x8-2p-2f", "bpush-small-2ag"])
def test_vec_autoreset_keeps_final_obs_and_starts_the_next_episode(task):
    """Each vector row is checked against a single env restored from the row's state just before
    the step: ``final_obs`` must be that env's observation after the step, ``obs`` its first
    observation after a reset (same generator), and rows that did not end keep ``final_obs``."""
    num = 6
    vec = envs.VecEnv(task, num, seed=11)
    vec.reset()
    rng = np.random.default_rng(0)
    limit = vec.episode_limit
    ended = 0
    lengths = np.zeros(num, dtype=int)
    for _t in range(3 * limit):
        acts = rng.integers(0, vec.n_actions, size=(num, vec.n_agents))
        states = vec.get_state()
        mirrors = [_mirror(task, s) for s in states]
        vec.final_obs[:] = -7.0
        vec.step(acts)
        lengths += 1
        for i, m in enumerate(mirrors):
            o, r, term, trunc = m.step(acts[i].astype(np.int64))
            np.testing.assert_array_equal(vec.rewards[i], r.astype(np.float32))
            assert (vec.terminated[i], vec.truncated[i]) == (term, trunc)
            if term or trunc:
                ended += 1
                assert lengths[i] <= limit and (trunc == (lengths[i] == limit) or term)
                np.testing.assert_array_equal(vec.final_obs[i], o)
                first = m.reset()
                np.testing.assert_array_equal(vec.obs[i], first)
                assert not np.array_equal(vec.obs[i], vec.final_obs[i])
                assert vec.get_state()[i]["episode_length"] == 0
                lengths[i] = 0
            else:
                np.testing.assert_array_equal(vec.obs[i], o)
                assert (vec.final_obs[i] == -7.0).all(), "final_obs rows of running envs must be untouched"
            assert m.get_state() == vec.get_state()[i]
    assert ended >= num, "every env should have ended at least one episode"


def test_vec_autoreset_mpe_truncates_every_25_steps():
    vec = envs.VecEnv("mpe-navigation-pen5", 3, seed=2)
    vec.reset()
    for t in range(1, 51):
        vec.step(np.full((3, 3), 2, dtype=np.int64))
        assert vec.truncated.all() == (t % 25 == 0) and not vec.terminated.any()
        if t % 25 == 0:
            assert (vec.obs[:, :, 0:2] == 0).all(), "a new episode starts at rest"
            assert (vec.final_obs[:, :, 0] > 0).all(), "the ended episode was moving right"
    eps = vec.pop_episodes()
    assert len(eps) == 6 and all(e["length"] == 25 and not e["terminated"] for e in eps)


def test_vec_autoreset_disabled():
    vec = envs.VecEnv("mpe-navigation-pen1", 2, seed=0, autoreset=False)
    vec.reset()
    for _ in range(25):
        vec.step(np.zeros((2, 3), dtype=np.int64))
    assert vec.truncated.all()
    before = vec.get_state()
    with pytest.raises(LifecycleError):
        vec.step(np.zeros((2, 3), dtype=np.int64))
    assert vec.get_state() == before
    row = vec.reset_env(0)
    assert row.shape == (3, 14) and (row[:, 0:2] == 0).all()
    with pytest.raises(LifecycleError):
        vec.step(np.zeros((2, 3), dtype=np.int64))  # env 1 still ended
    vec.reset_env(1)
    vec.step(np.zeros((2, 3), dtype=np.int64))


@pytest.mark.parametrize("task", ["lbf-8x8-2p-2f", "mpe-navigation-pen50", "bpush-small-pen-2ag", "rware-corridor-2ag"])
def test_pop_episodes_returns_and_lengths_equal_step_sums(task):
    num = 4
    vec = envs.VecEnv(task, num, seed=5)
    vec.reset()
    rng = np.random.default_rng(1)
    acc = np.zeros((num, vec.n_agents))
    length = np.zeros(num, dtype=int)
    expected = []
    variants = vec.variant_indices()
    steps = 2 * vec.episode_limit if vec.episode_limit <= 50 else 520
    for _ in range(steps):
        vec.step(rng.integers(0, vec.n_actions, size=(num, vec.n_agents)))
        acc += vec.rewards
        length += 1
        for i in np.flatnonzero(vec.terminated | vec.truncated):
            expected.append((int(i), acc[i].copy(), int(length[i]), int(variants[i]), bool(vec.terminated[i])))
            acc[i] = 0
            length[i] = 0
        variants = vec.variant_indices()
    got = vec.pop_episodes()
    assert len(got) == len(expected) > 0
    for e, g in zip(sorted(expected, key=lambda e: e[0]), sorted(got, key=lambda g: g["env"]), strict=True):
        assert g["env"] == e[0] and g["length"] == e[2] and g["variant"] == e[3] and g["terminated"] == e[4]
        np.testing.assert_allclose(g["agent_returns"], e[1], rtol=1e-5, atol=1e-4)
        assert g["return"] == pytest.approx(sum(g["agent_returns"]))
    assert vec.pop_episodes() == []


def test_variant_indices_and_fixed_variant():
    vec = envs.VecEnv("rware-wide-onesided", 32, seed=3)
    vec.reset()
    v = vec.variant_indices()
    assert v.shape == (32,) and v.dtype == np.int64
    assert ((v >= 0) & (v < 16)).all()
    assert len(set(v.tolist())) > 4, "variants are drawn per instance"
    # the variant says which layout the env runs
    layouts = [c["layout"]["text"].split("\n") for c in vec.info.variant_configs]
    for i, s in enumerate(vec.get_state()):
        assert s["env"]["layout"] == layouts[v[i]]
    vec.set_fixed_variant(5)
    vec.reset()
    assert (vec.variant_indices() == 5).all()
    vec.set_fixed_variant(None)
    vec.reset(seed=4)
    assert len(set(vec.variant_indices().tolist())) > 4
    # a new variant is drawn at each autoreset
    vec = envs.VecEnv("rware-tiny-2ag", 2, seed=0)
    vec.reset()
    seen = set()
    for _ in range(20):
        for _ in range(500):
            vec.step(np.zeros((2, 2), dtype=np.int64))
        seen |= set(vec.variant_indices().tolist())
    assert len(seen) > 3
    with pytest.raises(ConfigError):
        vec.set_fixed_variant(8)


def test_parallel_env_variant_pin():
    env = envs.make("rware-corridor-4ag", seed=0, variant=6)
    for s in range(3):
        _, info = env.reset(seed=s)
        assert all(i["variant"] == 6 for i in info.values())
        assert len(env._env.get_env_state()["layout"]) == 7 + 5


def _vec_rollout(vec: envs.VecEnv, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs, rew, done = [], [], []
    for _ in range(steps):
        vec.step(rng.integers(0, vec.n_actions, size=(vec.num_envs, vec.n_agents)))
        obs.append(vec.obs.copy())
        rew.append(vec.rewards.copy())
        done.append(vec.terminated | vec.truncated)
    return np.array(obs), np.array(rew), np.array(done)


@pytest.mark.parametrize("task", ["rware-tiny-4ag", "lbf-15x15-4p-4f-pen", "bpush-medium-2ag", "mpe-navigation-pen1"])
def test_vec_seeding(task):
    a, b, c = (envs.VecEnv(task, 4, seed=s) for s in (7, 7, 8))
    firsts = [v.reset().copy() for v in (a, b, c)]
    np.testing.assert_array_equal(firsts[0], firsts[1])
    assert not np.array_equal(firsts[0], firsts[2])
    ra, rb, rc = (_vec_rollout(v, 120, 0) for v in (a, b, c))
    for x, y in zip(ra, rb, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(ra[0], rc[0])
    # the instances of one vector env are independent streams
    assert not np.array_equal(firsts[0][0], firsts[0][1])
    # reset(seed) re-seeds: same as a fresh VecEnv with that seed
    a.reset(seed=8)
    np.testing.assert_array_equal(a.obs, firsts[2])


@pytest.mark.parametrize("task", ["rware-small-4ag", "lbf-8x8-4p-4f", "bpush-small-2ag", "mpe-navigation-pen5"])
def test_vec_get_set_state_round_trip_is_bit_exact(task):
    vec = envs.VecEnv(task, 3, seed=1)
    vec.reset()
    _vec_rollout(vec, 37, 2)
    saved = json.loads(json.dumps(vec.get_state()))  # survives a JSON round trip
    first = _vec_rollout(vec, 90, 3)
    vec.set_state(saved)
    assert vec.get_state() == saved
    again = _vec_rollout(vec, 90, 3)
    other = envs.VecEnv(task, 3, seed=99)
    other.set_state(saved)
    third = _vec_rollout(other, 90, 3)
    for x, y, z in zip(first, again, third, strict=True):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    # generator-only restore
    blob = vec.rng_state()
    nxt = _vec_rollout(vec, 20, 4)
    vec.set_rng_state(blob)
    with pytest.raises(StateError, match="one generator per env"):
        vec.set_rng_state(json.dumps(json.loads(blob)[:1]).encode())
    assert nxt[0].shape == (20, 3, vec.n_agents, vec.obs_dim)


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_parallel_env_get_set_state_round_trip(task):
    env = _running(task, seed=4, steps=9)
    saved = env.get_state()
    rng = np.random.default_rng(5)
    acts = [{a: int(rng.integers(env.info.n_actions)) for a in env.possible_agents} for _ in range(40)]

    def play(e):
        out = []
        for a in acts:
            if not e.agents:
                e.reset()
            o, r, te, tr, _ = e.step({k: a[k] for k in e.agents})
            out.append((np.stack(list(o.values())), list(r.values()), list(te.values()), list(tr.values())))
        return out

    x = play(env)
    env.set_state(saved)
    assert env.agents == env.possible_agents
    y = play(env)
    other = envs.make(task, seed=1234)
    other.set_state(saved)
    z = play(other)
    for p, q, w in zip(x, y, z, strict=True):
        np.testing.assert_array_equal(p[0], q[0])
        np.testing.assert_array_equal(p[0], w[0])
        assert p[1:] == q[1:] == w[1:]


# ---------------------------------------------------------------------------------------------
# Rendering


def _n_colours(frame: np.ndarray) -> int:
    f = frame.reshape(-1, 3).astype(np.uint32)
    return len(np.unique(f[:, 0] << 16 | f[:, 1] << 8 | f[:, 2]))


@pytest.mark.parametrize("task", sorted(PAPER_TASKS))
def test_rendering_every_task(task):
    env = envs.make(task, seed=0, render_mode="rgb_array")
    env.reset()
    frames = [env.render()]
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step({a: int(rng.integers(env.info.n_actions)) for a in env.agents})
        frames.append(env.render())
    for f in frames:
        assert isinstance(f, np.ndarray) and f.ndim == 3 and f.shape[2] == 3 and f.dtype == np.uint8
        assert f.shape[0] >= 32 and f.shape[1] >= 32
        assert _n_colours(f) >= 3, "a frame needs background, grid and entities"
        assert f.shape == frames[0].shape
    text = envs.make(task, seed=0, render_mode="ansi")
    text.reset()
    t = text.render()
    assert isinstance(t, str) and t.strip() and len(t.splitlines()) >= 3
    assert envs.make(task, seed=0).render() is None
    vec = envs.VecEnv(task, 2, seed=0)
    vec.reset()
    assert vec.render(1).shape[2] == 3 and vec.render_text(1).strip()


def test_rendering_changes_with_the_state():
    env = envs.make("mpe-navigation-pen1", seed=0, render_mode="rgb_array")
    env.reset()
    a = env.render()
    for _ in range(5):
        env.step(dict.fromkeys(env.agents, 2))
    assert not np.array_equal(a, env.render())
    text = envs.make("lbf-8x8-2p-2f", seed=0, render_mode="ansi")
    text.reset()
    before = text.render()
    text.step({"agent_0": 0, "agent_1": 0})
    assert text.render() != before  # the step counter at least changes


def test_save_gif(tmp_path):
    env = envs.make("rware-tiny-2ag", seed=0, render_mode="rgb_array")
    env.reset()
    frames = [env.render()]
    for _ in range(4):
        env.step({"agent_0": 1, "agent_1": 3})
        frames.append(env.render())
    path = tmp_path / "sub" / "x.gif"
    path.parent.mkdir()
    envs.save_gif(path, frames, delay_cs=5)
    data = path.read_bytes()
    assert data[:6] == b"GIF89a" and data[-1:] == b"\x3b"
    w, h = int.from_bytes(data[6:8], "little"), int.from_bytes(data[8:10], "little")
    assert (h, w) == frames[0].shape[:2]
    assert data.count(b"\x21\xf9\x04") >= 1  # graphic control extensions (frame delays)
    with pytest.raises(errors.BufferError):
        envs.save_gif(tmp_path / "bad.gif", [np.zeros((4, 4), dtype=np.uint8)])
    with pytest.raises(MateError):
        envs.save_gif(tmp_path / "none.gif", [])
    with pytest.raises(OSError):
        envs.save_gif(tmp_path / "missing-dir" / "x.gif", frames[:1])


# ---------------------------------------------------------------------------------------------
# The command


def test_cli_tasks(capsys):
    assert mate.cli.main(["tasks"]) == 0
    out = capsys.readouterr().out
    for tid, (n, d, k, limit, nv) in PAPER_TASKS.items():
        line = next(ln for ln in out.splitlines() if ln.split()[:1] == [tid])
        assert line.split()[1:6] == [str(n), str(d), str(k), str(limit), str(nv)], line
    assert mate.cli.main(["tasks", "--json"]) == 0
    rows = {r["id"]: r for r in json.loads(capsys.readouterr().out)}
    assert set(PAPER_TASKS) <= set(rows)
    assert rows["rware-wide-onesided"]["obs_dim"] == 131 and len(rows["rware-wide-onesided"]["variants"]) == 16


def test_cli_render(tmp_path, capsys):
    out = tmp_path / "r" / "lbf.gif"
    assert mate.cli.main(["render", "--task", "lbf-8x8-2p-2f", "--steps", "5", "--out", str(out)]) == 0
    assert out.read_bytes()[:6] == b"GIF89a"
    assert str(out) in capsys.readouterr().out
    out2 = tmp_path / "rw.gif"
    assert mate.cli.main(["render", "--task", "rware-wide-both", "--steps", "5", "--variant", "2", "--out", str(out2)]) == 0
    assert out2.read_bytes()[:6] == b"GIF89a"


def test_cli_demo(tmp_path, capsys):
    gif = tmp_path / "demo.gif"
    assert mate.cli.main(["demo", "--steps", "2000", "--num-envs", "4", "--gif", str(gif)]) == 0
    out = capsys.readouterr().out
    assert gif.read_bytes()[:6] == b"GIF89a"
    assert "rware-tiny-2ag" in out and "steps/s" in out and "2000 env steps" in out
    assert re.search(r"\d+ episodes: mean return", out)


def test_cli_unknown_task_exits_2_with_a_message(tmp_path, capsys):
    for argv in (
        ["render", "--task", "no-such-task", "--out", str(tmp_path / "x.gif")],
        ["demo", "--task", "no-such-task", "--steps", "10", "--gif", str(tmp_path / "y.gif")],
    ):
        assert mate.cli.main(argv) == 2
        err = capsys.readouterr().err
        assert "no-such-task" in err and "rware-tiny-2ag" in err and err.startswith("mate: error:")
    assert not (tmp_path / "x.gif").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text("[[task]\n")
    assert mate.cli.main(["--tasks-file", str(bad), "tasks"]) == 2
    assert "line" in capsys.readouterr().err


def test_vecenv_accepts_nested_integer_lists_and_rejects_float_lists():
    from mate.envs import VecEnv
    from mate.errors import InvalidActionError

    a, b = VecEnv("lbf-8x8-2p-2f", 2, seed=3), VecEnv("lbf-8x8-2p-2f", 2, seed=3)
    a.reset()
    b.reset()
    a.step([[1, 2], [3, 4]])
    b.step(np.array([[1, 2], [3, 4]], dtype=np.int64))
    np.testing.assert_array_equal(a.obs, b.obs)
    with pytest.raises(InvalidActionError, match="integers"):
        a.step([[0.5, 1.0], [2.0, 3.0]])


def test_find_task_is_the_registered_task_or_none():
    assert envs.find_task("rware-tiny-2ag") == envs.task_info("rware-tiny-2ag")
    assert envs.find_task("no-such-task") is None
