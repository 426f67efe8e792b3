"""Differential tests against the PyPI reference environments, by state injection.

rware 2.0.0 and lbforaging 1.1.1 differ from the paper's versions only in their random streams
and API wrapping (``docs/environments.md``, "Differential tests"): their movement, loading, delivery, reward and
observation code is the paper's. So each test resets *our* env, writes its exact state into the
reference, steps both with the same random actions and compares observations, rewards, dones and
the post-step state. The one random choice made inside an RWARE step (the new request after a
delivery) is taken by the reference and forced on ours through ``step_scripted``.

The tests skip, saying why, when a reference package is not importable.
"""

from __future__ import annotations

import importlib.metadata
import zlib

import numpy as np
import pytest
from conftest import import_lbforaging_env

from mate import envs


def _require(dist: str, version: str) -> None:
    try:
        got = importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip(f"reference package {dist}=={version} is not installed (pip install -r requirements/reference.txt)")
    if got != version:
        pytest.skip(f"reference package {dist} is {got}; these tests are written against {version}")


# ---------------------------------------------------------------------------------------------
# RWARE vs rware 2.0.0


@pytest.fixture(scope="module")
def rw():
    _require("rware", "2.0.0")
    try:
        import rware.warehouse as rw
    except Exception as e:  # noqa: BLE001 - any import failure means: no reference
        pytest.skip(f"rware 2.0.0 cannot be imported: {e!r}")
    return rw


class RecordingRandom:
    """Wraps the reference's generator; records the Shelf each ``choice`` returns (the new request)."""

    def __init__(self, gen, shelf_type):
        self._gen = gen
        self._shelf = shelf_type
        self.picks: list[int] = []

    def choice(self, *args, **kwargs):
        out = self._gen.choice(*args, **kwargs)
        if isinstance(out, self._shelf):
            self.picks.append(out.id - 1)
        return out

    def __getattr__(self, name):
        return getattr(self._gen, name)


def rware_reference(rw, task: str, our: envs.MateParallelEnv):
    """A reference Warehouse with the layout of our env's current variant."""
    info = our.info
    cfg = info.variant_configs[our._env.variant]
    kwargs = dict(
        n_agents=info.n_agents,
        msg_bits=0,
        sensor_range=2,
        request_queue_size=info.n_agents,
        max_inactivity_steps=None,
        max_steps=500,
        reward_type=rw.RewardType.INDIVIDUAL,
        observation_type=rw.ObservationType.IMAGE_DICT,
        image_observation_directional=True,
    )
    layout = cfg["layout"]
    if "generated" in layout:
        g = layout["generated"]
        ref = rw.Warehouse(shelf_columns=g["shelf_columns"], column_height=g["column_height"], shelf_rows=g["shelf_rows"], **kwargs)
    else:
        ref = rw.Warehouse(shelf_columns=3, column_height=8, shelf_rows=1, layout=layout["text"], **kwargs)
    ref.reset(seed=0)  # builds the Shelf and Agent objects; their state is overwritten below
    ref._np_random = RecordingRandom(ref.np_random, rw.Shelf)
    return ref


def rware_inject(rw, ref, s: dict) -> None:
    assert len(ref.shelfs) == len(s["shelves"]) and len(ref.agents) == len(s["agents"])
    for shelf, (x, y) in zip(ref.shelfs, s["shelves"], strict=True):
        shelf.x, shelf.y = x, y
    for agent, a in zip(ref.agents, s["agents"], strict=True):
        agent.x, agent.y = a["pos"]
        agent.dir = rw.Direction(a["dir"])
        agent.carrying_shelf = None if a["carrying"] is None else ref.shelfs[a["carrying"]]
        agent.req_action = None
    ref.request_queue = [ref.shelfs[i] for i in s["requests"]]
    ref._cur_steps = s["step"]
    ref._recalc_grid()


def rware_ref_state(ref) -> dict:
    index = {id(sh): i for i, sh in enumerate(ref.shelfs)}
    return {
        "agents": [
            {"pos": [a.x, a.y], "dir": a.dir.value, "carrying": None if a.carrying_shelf is None else index[id(a.carrying_shelf)]}
            for a in ref.agents
        ],
        "shelves": [[sh.x, sh.y] for sh in ref.shelfs],
        "requests": [index[id(sh)] for sh in ref.request_queue],
        "step": ref._cur_steps,
    }


def rware_ref_obs(ref_obs) -> np.ndarray:
    """The reference imgdict observation as our 131 values: image (5, 5, 5) flattened, then 6 features."""
    return np.stack(
        [
            np.concatenate([np.asarray(o["image"], dtype=np.float32).reshape(-1), np.asarray(o["features"], dtype=np.float32)])
            for o in ref_obs
        ]
    )


def _delivery_setup(s: dict, rng: np.random.Generator) -> dict | None:
    """Move one agent next to a goal, facing it, with a requested shelf (so deliveries happen)."""
    occupied = {tuple(a["pos"]) for a in s["agents"]}
    goal = s["goals"][rng.integers(len(s["goals"]))]
    cell = (goal[0], goal[1] - 1)
    if cell[1] < 0 or cell in occupied or s["layout"][cell[1]][cell[0]] not in ".g":
        return None
    carried = {a["carrying"] for a in s["agents"]}
    order = rng.permutation(len(s["agents"]))
    for i in order:
        a = s["agents"][i]
        if a["carrying"] is None:
            free = [r for r in s["requests"] if r not in carried]
            if not free:
                continue
            shelf = int(rng.choice(free))
        elif a["carrying"] in s["requests"]:
            shelf = a["carrying"]
        else:
            continue
        a.update(pos=list(cell), dir=1, carrying=shelf)
        s["shelves"][shelf] = list(cell)
        return s
    return None


def _rware_run(rw, task: str, seed: int, steps: int) -> dict[str, int]:
    rng = np.random.default_rng(seed)
    env = envs.make(task, seed=seed)
    env.reset()
    core = env._env
    ref = rware_reference(rw, task, env)
    s = core.get_env_state()
    # the reference builds the same warehouse
    assert [list(g) for g in ref.goals] == s["goals"]
    for y, row in enumerate(s["layout"]):
        assert "".join("." if ref.highways[y, x] else "x" for x in range(len(row))) == row.replace("g", ".")
    rware_inject(rw, ref, s)
    ref_obs = tuple(ref._make_obs(a) for a in ref.agents)
    np.testing.assert_array_equal(core.obs(), rware_ref_obs(ref_obs))
    stats = {"deliveries": 0, "pickups": 0, "moves": 0}
    p = np.array([0.1, 0.45, 0.15, 0.15, 0.15])
    n = env.info.n_agents
    for t in range(steps):
        if t % 25 == 10:
            staged = _delivery_setup(core.get_env_state(), rng)
            if staged is not None:
                core.set_env_state(staged)
                rware_inject(rw, ref, staged)
                ref_obs = tuple(ref._make_obs(a) for a in ref.agents)
                np.testing.assert_array_equal(core.obs(), rware_ref_obs(ref_obs))
        acts = rng.choice(5, size=n, p=p)
        if t % 25 == 11:
            acts[:] = 1
        before = core.get_env_state()
        ref.np_random.picks.clear()
        r_obs, r_rew, r_term, r_trunc, _ = ref.step([int(a) for a in acts])
        picks = list(ref.np_random.picks)
        obs, rew, term, trunc = core.step_scripted(acts.astype(np.int64), picks=picks)
        where = f"{task} seed {seed} step {t + 1}, actions {acts.tolist()}, picks {picks}, state before {before}"
        np.testing.assert_array_equal(obs, rware_ref_obs(r_obs), err_msg=where)
        np.testing.assert_array_equal(rew, np.asarray(r_rew, dtype=np.float64), err_msg=where)
        assert (term or trunc) == r_term and not r_trunc, where
        after = core.get_env_state()
        ref_after = rware_ref_state(ref)
        assert {k: after[k] for k in ref_after} == ref_after, where
        stats["deliveries"] += len(picks)
        stats["pickups"] += sum(
            a["carrying"] is not None and b["carrying"] is None for a, b in zip(after["agents"], before["agents"], strict=True)
        )
        stats["moves"] += sum(a["pos"] != b["pos"] for a, b in zip(after["agents"], before["agents"], strict=True))
        if term or trunc:
            break
    return stats


@pytest.mark.parametrize(
    "task,seeds,steps",
    [
        ("rware-tiny-2ag", (0, 1), 300),
        ("rware-tiny-4ag", (2, 3), 300),
        ("rware-corridor-2ag", (4, 5), 300),
        ("rware-corridor-4ag", (6,), 300),
        ("rware-small-4ag", (7,), 250),
        ("rware-wide-both", (8,), 200),
    ],
)
def test_rware_matches_rware_2_0_0(rw, task, seeds, steps):
    total = {"deliveries": 0, "pickups": 0, "moves": 0}
    for seed in seeds:
        for k, v in _rware_run(rw, task, seed, steps).items():
            total[k] += v
    # the comparison must have exercised the interesting rules, not just idling agents
    assert total["moves"] > 50 and total["pickups"] > 0 and total["deliveries"] > 0, total


def test_rware_full_episode_ends_together(rw):
    """500 steps from a reset: both envs end on the same step."""
    env = envs.make("rware-tiny-2ag", seed=21, variant=0)
    env.reset()
    ref = rware_reference(rw, "rware-tiny-2ag", env)
    rware_inject(rw, ref, env._env.get_env_state())
    rng = np.random.default_rng(21)
    for t in range(500):
        acts = rng.integers(0, 5, size=2)
        ref.np_random.picks.clear()
        _, r_rew, r_done, _, _ = ref.step([int(a) for a in acts])
        _, rew, term, trunc = env._env.step_scripted(acts, picks=list(ref.np_random.picks))
        assert (term or trunc) == r_done and rew.tolist() == [float(r) for r in r_rew]
        assert r_done == (t == 499)
    assert trunc and not term


# ---------------------------------------------------------------------------------------------
# LBF vs lbforaging 1.1.1


@pytest.fixture(scope="module")
def lbf_module():
    _require("lbforaging", "1.1.1")
    try:
        return import_lbforaging_env()
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"lbforaging 1.1.1 cannot be imported: {e!r}")


def lbf_reference(mod, cfg: dict):
    return mod.ForagingEnv(
        players=cfg["players"],
        max_player_level=3,
        field_size=(cfg["size"], cfg["size"]),
        max_food=cfg["max_food"],
        sight=cfg["sight"],
        max_episode_steps=cfg["max_episode_steps"],
        force_coop=cfg["force_coop"],
        normalize_reward=True,
        grid_observation=True,
        penalty=cfg["penalty"],
    )


def lbf_inject(ref, s: dict) -> None:
    """Write our state (positions as [x, y]) into the reference (positions as (row, col))."""
    for player, p in zip(ref.players, s["players"], strict=True):
        x, y = p["pos"]
        player.setup((y, x), p["level"], ref.field_size)
        player.reward = 0
    ref.field = np.zeros((s["height"], s["width"]), np.int32)
    for f in s["foods"]:
        x, y = f["pos"]
        ref.field[y, x] = f["level"]
    ref._food_spawned = s["food_spawned"]
    ref.current_step = s["step"]
    ref._game_over = False
    ref._gen_valid_moves()


def lbf_ref_state(ref) -> dict:
    rows, cols = np.nonzero(ref.field)
    foods = sorted(
        ({"pos": [int(c), int(r)], "level": int(ref.field[r, c])} for r, c in zip(rows, cols, strict=True)),
        key=lambda f: (f["pos"][1], f["pos"][0]),
    )
    return {
        "players": [{"pos": [int(p.position[1]), int(p.position[0])], "level": int(p.level)} for p in ref.players],
        "foods": foods,
        "step": int(ref.current_step),
    }


def _lbf_load_setup(s: dict, rng: np.random.Generator) -> dict | None:
    """Put a random group of players around one food (its free 4-neighbours), so loads happen."""
    if not s["foods"]:
        return None
    food = s["foods"][rng.integers(len(s["foods"]))]["pos"]
    food_cells = {tuple(f["pos"]) for f in s["foods"]}
    sides = [(food[0] + dx, food[1] + dy) for dx, dy in ((0, -1), (0, 1), (-1, 0), (1, 0))]
    sides = [c for c in sides if 0 <= c[0] < s["width"] and 0 <= c[1] < s["height"] and c not in food_cells]
    k = int(rng.integers(1, min(len(sides), len(s["players"])) + 1))
    for i, c in zip(rng.permutation(len(s["players"]))[:k], rng.permutation(len(sides))[:k], strict=True):
        s["players"][i]["pos"] = list(sides[c])
    return s


def lbf_ref_obs(nobs) -> np.ndarray:
    return np.stack([np.asarray(o, dtype=np.float32).reshape(-1) for o in nobs])


@pytest.mark.parametrize(
    "task",
    ["lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop", "lbf-15x15-2p-2f-pen", "lbf-8x8-4p-4f", "lbf-10x10-4p-2f-coop", "lbf-15x15-4p-4f-pen"],
)
def test_lbf_matches_lbforaging_1_1_1(lbf_module, task):
    info = envs.task_info(task)
    (cfg,) = info.variant_configs
    if task == "lbf-15x15-2p-2f-pen":
        assert cfg["penalty"] == 0.1
    ref = lbf_reference(lbf_module, cfg)
    env = envs.make(task, seed=0)
    core = env._env
    rng = np.random.default_rng(zlib.crc32(task.encode()))
    # LOAD and moves more often than NONE, so that loads (and failed loads) happen
    p = np.array([0.05, 0.17, 0.17, 0.17, 0.17, 0.27])
    stats = {"steps": 0, "loads": 0, "failed": 0, "terminated": 0, "truncated": 0}
    for episode in range(24):
        env.reset(seed=1000 + episode)
        s = core.get_env_state()
        lbf_inject(ref, s)
        nobs, _, _, _ = ref._make_gym_obs()
        np.testing.assert_array_equal(core.obs(), lbf_ref_obs(nobs), err_msg=f"{task} episode {episode} initial obs")
        while True:
            acts = rng.choice(6, size=info.n_agents, p=p)
            if core.get_env_state()["step"] % 8 == 4:
                staged = _lbf_load_setup(core.get_env_state(), rng)
                if staged is not None:
                    core.set_env_state(staged)
                    lbf_inject(ref, staged)
                    acts[:] = 5
            before = core.get_env_state()
            nobs, nrew, ndone, _ = ref.step([int(a) for a in acts])
            obs, rew, term, trunc = core.step(acts.astype(np.int64))
            where = f"{task} episode {episode} step {before['step'] + 1}, actions {acts.tolist()}, state before {before}"
            np.testing.assert_array_equal(obs, lbf_ref_obs(nobs), err_msg=where)
            np.testing.assert_array_equal(rew, np.asarray(nrew, dtype=np.float64), err_msg=where)
            assert all(d == (term or trunc) for d in ndone), where
            after = core.get_env_state()
            ref_after = lbf_ref_state(ref)
            assert {k: after[k] for k in ref_after} == ref_after, where
            stats["steps"] += 1
            stats["loads"] += int((rew > 0).any())
            stats["failed"] += int((rew < 0).any())
            if term or trunc:
                stats["terminated" if term else "truncated"] += 1
                assert term == (len(after["foods"]) == 0)
                break
    assert stats["steps"] > 250 and stats["loads"] > 5 and stats["terminated"] > 0, stats
    if cfg["penalty"] > 0:
        assert stats["failed"] > 0, stats


def test_lbf_overlapping_and_swapping_players(lbf_module):
    """Hand-made states for the movement rules the reference has (swaps pass, collisions stay)."""
    task = "lbf-8x8-4p-4f"
    (cfg,) = envs.task_info(task).variant_configs
    ref = lbf_reference(lbf_module, cfg)
    env = envs.make(task, seed=0)
    env.reset()
    core = env._env
    base = core.get_env_state()
    cases = [
        # two players swap cells; two others contest the same cell
        ([[2, 2], [3, 2], [5, 5], [5, 3]], [4, 3, 2, 1]),
        # chain: 0 moves into 1's cell while 1 moves on, 2 moves into 3 who stays
        ([[1, 1], [2, 1], [6, 6], [6, 5]], [4, 4, 1, 0]),
        # two players already on the same cell
        ([[4, 4], [4, 4], [0, 0], [7, 7]], [0, 2, 2, 3]),
    ]
    for positions, acts in cases:
        s = dict(base)
        s["players"] = [{"pos": pos, "level": lv} for pos, lv in zip(positions, [1, 2, 1, 2], strict=True)]
        s["foods"] = [{"pos": [6, 2], "level": 1}]
        s["food_spawned"] = 1
        s["step"] = 3
        core.set_env_state(s)
        lbf_inject(ref, s)
        nobs, nrew, _, _ = ref.step(acts)
        obs, rew, _, _ = core.step(np.array(acts))
        np.testing.assert_array_equal(obs, lbf_ref_obs(nobs), err_msg=str(positions))
        np.testing.assert_array_equal(rew, np.asarray(nrew, dtype=np.float64))
        assert core.get_env_state()["players"] == lbf_ref_state(ref)["players"], positions
