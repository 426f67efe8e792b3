"""Golden replay through the Python binding.

The Rust golden tests (``rust/mate-envs/tests/golden_*.rs``) are the main proof that the
environments reproduce the paper's reference code; this file proves the *binding path* is the
same: every file in the golden folder is replayed through ``mate._core.Env`` (a task registered
from the file's own parameters, ``set_env_state`` with the recorded initial state, then
``step_scripted`` with the recorded RWARE new requests / BPUSH move orders), comparing
observations bit for bit (RWARE: our 131 values, the recorded 132nd must be 0), rewards bit for bit,
dones and the state after every step. A missing golden folder is a failure, never a skip.
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from conftest import golden_dir, golden_files, load_golden, unique_task_id

from mate import _core, envs

GOLDEN = golden_dir()
FILES = golden_files(GOLDEN)
PER_STEP_EVERY = 5  # also replay every 5th step on its own, from the recorded pre-step state


def test_golden_folder_is_present_and_covers_every_domain():
    assert GOLDEN.is_dir(), f"golden folder {GOLDEN} is missing; set MATE_GOLDEN_DIR to the folder holding the fixtures"
    assert FILES, f"no golden *.json files in {GOLDEN}"
    families = {load(f)["env"] for f in FILES}
    assert families == {"rware", "lbf", "bpush", "mpe"}, families


@cache
def load(name: str) -> dict:
    return load_golden(GOLDEN, name)


def register_from_file(g: dict) -> str:
    """Register a task built from the file's own parameters; return its id."""
    tid = unique_task_id(f"golden-{g['task']}")
    st = g["static"]
    if g["env"] == "rware":
        entry = {
            "env": "rware",
            "id": tid,
            "n_agents": g["n_agents"],
            "layouts": ["\n".join(st["layout"])],
            "sensor_range": st["sensor_range"],
        }
        assert st["request_queue_size"] == g["n_agents"]
    elif g["env"] == "lbf":
        assert st["width"] == st["height"] and st["normalize_reward"] and st["sight"] == 2
        entry = {
            "env": "lbf",
            "id": tid,
            "size": st["width"],
            "players": g["n_agents"],
            "foods": st["max_food"],
            "coop": st["force_coop"],
            "penalty": st["penalty"],
            "max_steps": st["max_episode_steps"],
        }
    elif g["env"] == "bpush":
        assert st["width"] == st["height"] and st["incentive"] == 0.1
        entry = {
            "env": "bpush",
            "id": tid,
            "size": st["width"],
            "n_agents": g["n_agents"],
            "penalty": st["penalty"],
            "max_steps": g["episode_limit"],
        }
    else:
        assert st["local_ratio"] == 0.5
        entry = {
            "env": "mpe",
            "id": tid,
            "collision_pen": float(st["collision_pen"]),
            "n_agents": g["n_agents"],
            "max_steps": g["episode_limit"],
        }
    assert envs.register_tasks(json.dumps({"task": [entry]}), format="json") == [tid]
    info = envs.task_info(tid)
    assert info.n_agents == g["n_agents"] and info.n_actions == g["n_actions"] and info.episode_limit == g["episode_limit"]
    assert info.obs_dim == (131 if g["env"] == "rware" else g["obs_dim"])
    return tid


def _same_number(a, b) -> bool:
    a, b = float(a), float(b)
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


def json_mismatch(ours, rec, path: str = "state") -> str | None:
    """First difference between our JSON value and the recorded one (recorded keys only;
    numbers by value as float64, -0.0 differs from 0.0)."""
    if isinstance(rec, bool) or rec is None or isinstance(rec, str):
        return None if ours == rec else f"{path}: ours {ours!r}, recorded {rec!r}"
    if isinstance(rec, int | float):
        if isinstance(ours, bool) or not isinstance(ours, int | float) or not _same_number(ours, rec):
            return f"{path}: ours {ours!r}, recorded {rec!r}"
        return None
    if isinstance(rec, list):
        if not isinstance(ours, list) or len(ours) != len(rec):
            return f"{path}: ours {ours!r}, recorded {rec!r}"
        for i, (x, y) in enumerate(zip(ours, rec, strict=True)):
            m = json_mismatch(x, y, f"{path}[{i}]")
            if m:
                return m
        return None
    assert isinstance(rec, dict)
    if not isinstance(ours, dict):
        return f"{path}: ours {ours!r}, recorded an object"
    for k, y in rec.items():
        if k not in ours:
            return f"{path}.{k}: missing in ours"
        m = json_mismatch(ours[k], y, f"{path}.{k}")
        if m:
            return m
    return None


def obs_mismatch(ours: np.ndarray, recorded: list) -> str | None:
    rec = np.asarray(recorded, dtype=np.float64).astype(np.float32)
    n, d = ours.shape
    if rec.shape[0] != n or rec.shape[1] < d:
        return f"recorded obs shape {rec.shape}, ours {ours.shape}"
    if (rec[:, d:] != 0).any():
        return f"recorded obs beyond our {d} values are not the constant 0: {rec[:, d:]}"
    # also catches -0.0 vs 0.0
    diff = np.argwhere(ours.view(np.uint32) != rec[:, :d].view(np.uint32))
    if len(diff):
        i, j = diff[0]
        return f"obs[{i}][{j}]: ours {ours[i, j]!r}, recorded {rec[i, j]!r} ({len(diff)} values differ)"
    return None


def script_of(step: dict) -> dict:
    picks = [d["new_request"] for d in step.get("deliveries", [])]
    order = step.get("move_order")
    return {"picks": picks, "orders": [order] if order is not None else []}


def check_step(env: _core.Env, g: dict, step: dict, initial: dict) -> str | None:
    obs, rewards, term, trunc = env.step_scripted(np.asarray(step["actions"], dtype=np.int64), **script_of(step))
    m = obs_mismatch(obs, step["obs"])
    if m:
        return m
    rec_r = np.asarray(step["rewards"], dtype=np.float64)
    if rewards.dtype != np.float64 or rewards.view(np.uint64).tolist() != rec_r.view(np.uint64).tolist():
        return f"rewards: ours {rewards.tolist()}, recorded {rec_r.tolist()}"
    done = term or trunc
    if any(d != done for d in step["dones"]):
        return f"dones: ours terminated={term} truncated={trunc}, recorded {step['dones']}"
    if "truncated" in step and bool(step["truncated"]) != trunc:
        return f"truncated: ours {trunc}, recorded {step['truncated']}"
    if g["env"] == "rware" and term:
        return "RWARE episodes end by the time limit only"
    if g["env"] == "lbf" and term != (done and not step["state"]["foods"]):
        return f"LBF terminated={term} but {len(step['state']['foods'])} foods remain"
    m = json_mismatch(env.get_env_state(), step["state"])
    if m:
        return m
    return None


def replay_file(name: str, task_id: str, per_step_every: int | None) -> tuple[int, list[str]]:
    g = load(name)
    env = _core.Env(task_id, 0)
    failures: list[str] = []
    steps_done = 0
    for ep in g["episodes"]:
        where = f"{name} episode {ep['id']}"
        initial = ep["initial"]["state"]
        env.set_env_state(initial)
        m = json_mismatch(env.get_env_state(), initial, "initial.state") or obs_mismatch(env.obs(), ep["initial"]["obs"])
        if m:
            failures.append(f"{where} initial: {m}")
            continue
        for step in ep["steps"]:
            try:
                m = check_step(env, g, step, initial)
            except Exception as e:  # noqa: BLE001 - report the step, not a traceback
                m = f"{type(e).__name__}: {e}"
            if m:
                failures.append(f"{where} (chained) t={step['t']}: {m}")
                break
            steps_done += 1
        else:
            assert env.get_state()["phase"] == "done", f"{where}: the last recorded step must end the episode"
        if per_step_every:
            for k in range(0, len(ep["steps"]), per_step_every):
                pre = initial if k == 0 else {**initial, **ep["steps"][k - 1]["state"]}
                try:
                    env.set_env_state(pre)
                    m = check_step(env, g, ep["steps"][k], initial)
                except Exception as e:  # noqa: BLE001
                    m = f"{type(e).__name__}: {e}"
                if m:
                    failures.append(f"{where} (per step) t={ep['steps'][k]['t']}: {m}")
                    break
    return steps_done, failures


@pytest.mark.parametrize("name", FILES or ["<no golden files>"])
def test_golden_replay_through_the_binding(name):
    if not FILES:
        pytest.fail(f"golden folder {GOLDEN} is missing or empty; set MATE_GOLDEN_DIR")
    g = load(name)
    tid = register_from_file(g)
    steps, failures = replay_file(name, tid, PER_STEP_EVERY)
    total = sum(len(ep["steps"]) for ep in g["episodes"])
    assert not failures, f"{len(failures)} episodes mismatch; first: {failures[0]}"
    assert steps == total > 0


def _builtin_for(g: dict) -> tuple[str, int]:
    """The built-in task (and variant) that the golden file records."""
    if g["env"] == "rware":
        for t in envs.list_tasks():
            if t.source != "builtin" or t.family != "rware" or t.n_agents != g["n_agents"]:
                continue
            for v in range(t.n_variants):
                e = envs.make(t.id, seed=0, variant=v)
                e.reset()
                if e._env.get_env_state()["layout"] == g["static"]["layout"]:
                    return t.id, v
        raise AssertionError(f"no built-in RWARE task has the layout of {g['task']}")
    if g["env"] == "lbf":
        return g["task"], 0
    if g["env"] == "bpush":
        return g["task"], 0
    return f"mpe-navigation-pen{g['static']['collision_pen']}", 0


@pytest.mark.parametrize("name", FILES or ["<no golden files>"])
def test_golden_first_episode_on_the_builtin_task(name):
    """The built-in task the file stands for replays it too (same layout / parameters)."""
    if not FILES:
        pytest.fail(f"golden folder {GOLDEN} is missing or empty; set MATE_GOLDEN_DIR")
    g = load(name)
    tid, variant = _builtin_for(g)
    env = _core.Env(tid, 0, variant)
    env.reset()
    assert env.variant == variant
    g1 = dict(g, episodes=g["episodes"][:1])
    ep = g1["episodes"][0]
    env.set_env_state(ep["initial"]["state"])
    assert obs_mismatch(env.obs(), ep["initial"]["obs"]) is None
    for step in ep["steps"]:
        m = check_step(env, g1, step, ep["initial"]["state"])
        assert m is None, f"{name} on {tid} t={step['t']}: {m}"


def test_golden_replay_detects_a_wrong_script():
    """Negative control: a different (legal) RWARE new request or a swapped BPUSH order is caught."""
    if not FILES:
        pytest.fail(f"golden folder {GOLDEN} is missing or empty; set MATE_GOLDEN_DIR")
    name = next(f for f in FILES if f.startswith("rware-tiny-2ag-ch3"))
    g = load(name)
    tid = register_from_file(g)
    env = _core.Env(tid, 0)
    for ep in g["episodes"]:
        env.set_env_state(ep["initial"]["state"])
        for step in ep["steps"]:
            if step["deliveries"]:
                d = step["deliveries"][0]
                n_shelves = len(ep["initial"]["state"]["shelves"])
                queue = set(env.get_env_state()["requests"])
                other = next(s for s in range(n_shelves) if s not in queue and s != d["new_request"])
                env.step_scripted(np.asarray(step["actions"]), picks=[other] + [x["new_request"] for x in step["deliveries"][1:]])
                assert json_mismatch(env.get_env_state(), step["state"]) is not None
                break
            assert check_step(env, g, step, ep["initial"]["state"]) is None
        else:
            continue
        break
    else:
        raise AssertionError("no delivery found in the file")
    bp = next(f for f in FILES if f.startswith("bpush-"))
    gb = load(bp)
    tid = register_from_file(gb)
    env = _core.Env(tid, 0)
    found = False
    for ep in gb["episodes"]:
        env.set_env_state(ep["initial"]["state"])
        for step in ep["steps"]:
            if step.get("order_matters"):
                env.step_scripted(np.asarray(step["actions"]), orders=[step["move_order"][::-1]])
                assert json_mismatch(env.get_env_state(), step["state"]) is not None
                found = True
                break
            assert check_step(env, gb, step, ep["initial"]["state"]) is None
        if found:
            break
    assert found, "no order_matters step in the BPUSH file"


def test_json_mismatch_helper_is_strict():
    assert json_mismatch({"a": [1, 2.5], "b": 0.0}, {"a": [1.0, 2.5]}) is None
    assert json_mismatch({"a": -0.0}, {"a": 0.0}) is not None
    assert json_mismatch({"a": [1]}, {"a": [1, 2]}) is not None
    assert json_mismatch({"a": None}, {"a": 0}) is not None
    assert json_mismatch({"a": True}, {"a": 1}) is not None
    assert obs_mismatch(np.array([[0.0, 1.0]], dtype=np.float32), [[0.0, 1.0, 0.0]]) is None
    assert obs_mismatch(np.array([[-0.0, 1.0]], dtype=np.float32), [[0.0, 1.0, 0.0]]) is not None
    assert obs_mismatch(np.array([[0.0, 1.0]], dtype=np.float32), [[0.0, 1.0, 1.0]]) is not None


def test_golden_dir_env_var(monkeypatch, tmp_path):
    import conftest

    monkeypatch.setenv("MATE_GOLDEN_DIR", str(tmp_path))
    assert conftest.golden_dir() == Path(tmp_path)
    monkeypatch.delenv("MATE_GOLDEN_DIR")
    assert conftest.golden_dir() == conftest.REPO_ROOT / "tests" / "golden"


def test_golden_fixtures_are_in_the_repository():
    """The repository is self-contained: every fixture is vendored (gzip) under tests/golden,
    one per recorded task, whatever MATE_GOLDEN_DIR says."""
    import conftest

    names = conftest.golden_files(conftest.GOLDEN_IN_REPO)
    assert len(names) == 16, names
    assert all((conftest.GOLDEN_IN_REPO / f"{n}.gz").is_file() for n in names)
    assert (conftest.GOLDEN_IN_REPO / "README.md").is_file()
    g = conftest.load_golden(conftest.GOLDEN_IN_REPO, "lbf-8x8-2p-2f.json")
    assert g["format"] == "mate-golden-v1" and g["env"] == "lbf"


def test_golden_loader_reads_plain_and_compressed(tmp_path):
    import gzip

    import conftest

    (tmp_path / "a.json").write_text('{"x": 1}')
    with gzip.open(tmp_path / "b.json.gz", "wt") as f:
        f.write('{"x": 2}')
    (tmp_path / "notes.txt").write_text("")
    assert conftest.golden_files(tmp_path) == ["a.json", "b.json"]
    assert conftest.load_golden(tmp_path, "a.json") == {"x": 1}
    assert conftest.load_golden(tmp_path, "b.json") == {"x": 2}
