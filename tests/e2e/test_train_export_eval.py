"""End to end: train briefly → `mate export` → `mate-rt eval --greedy` in Rust (with either
inference backend, ONNX Runtime or native) gives the same per-episode returns and the same
actions as evaluating the torch team in Python on the same env seeds (the environments are the
same Rust code; only logit near-ties could differ).

Run with `pytest tests/e2e` (needs the compiled `mate._core`, torch, onnx/onnxruntime and cargo).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnxruntime")
envs = pytest.importorskip("mate.envs")

from mate.config.train import make_config  # noqa: E402
from mate.export.onnx import export_run, load_team  # noqa: E402
from mate.training.evaluation import evaluate  # noqa: E402
from mate.training.loop import train  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))
from parity import TorchTeam  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from e2e_fixtures import build_mate_rt  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
EPISODES, SEED = 8, 5


@pytest.fixture(scope="module")
def mate_rt() -> Path:
    return build_mate_rt()


def torch_greedy_actions(agent, mate, cfg, task: str) -> dict[tuple[int, int], list[int]]:
    """(env, step) → the torch team's greedy actions during each env's first episode."""
    env = envs.VecEnv(task, EPISODES, seed=SEED)
    team = TorchTeam(agent, mate, cfg, EPISODES)
    obs = np.array(env.reset(seed=SEED), dtype=np.float32)
    step = np.zeros(EPISODES, dtype=np.int64)
    counting = np.ones(EPISODES, dtype=bool)
    out: dict[tuple[int, int], list[int]] = {}
    while counting.any():
        actions = team.logits(obs).argmax(-1)
        for e in np.flatnonzero(counting):
            out[(int(e), int(step[e]))] = actions[e].tolist()
        next_obs, rewards, term, trunc = env.step(actions.astype(np.int64))
        done = np.logical_or(term, trunc)
        team.observe(obs, actions, np.array(rewards, dtype=np.float32), done)
        obs = np.array(next_obs, dtype=np.float32)
        counting &= ~done
        step = np.where(done, 0, step + 1)
    return out


@pytest.mark.parametrize(
    "task,algorithm,profile",
    [
        ("mpe-navigation-pen1", "mix-mate", "paper"),
        ("lbf-8x8-2p-2f", "cen-mate", "reference"),
        ("mpe-navigation-pen1", "ind-mate", "reference"),
    ],
)
def test_rust_greedy_eval_equals_python(tmp_path, mate_rt, task, algorithm, profile):
    torch.set_num_threads(1)
    run = tmp_path / "run"
    cfg = make_config(task, algorithm, profile=profile, total_steps=2000, seed=1, eval_episodes=0, tensorboard=False)
    train(cfg, run)
    bundle = tmp_path / "bundle"
    export_run(run, bundle)
    agent, mate, cfg, _ = load_team(run)

    # Python: the training code's own greedy evaluation
    eps = evaluate(agent, mate, envs.VecEnv(task, EPISODES, seed=SEED), cfg.profile_settings, greedy=True, seed=SEED)
    py_returns = np.array([ep["return"] for ep in eps])

    py_actions = torch_greedy_actions(agent, mate, cfg, task)
    for backend in ("ort", "native"):
        # Rust: mate-rt eval
        common = ["--episodes", str(EPISODES), "--seed", str(SEED), "--greedy", "--backend", backend]
        res = subprocess.run([str(mate_rt), "eval", str(bundle), *common, "--json"], capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        rust_returns = np.array(json.loads(res.stdout)["returns"])
        np.testing.assert_allclose(rust_returns, py_returns, atol=1e-5, err_msg=backend)

        # Actions, step by step (from `mate-rt embed`, which logs every agent's action)
        csv_path = tmp_path / f"emb-{backend}.csv"
        res = subprocess.run(
            [str(mate_rt), "embed", str(bundle), *common, "--out", str(csv_path)], capture_output=True, text=True, timeout=300
        )
        assert res.returncode == 0, res.stderr
        rust_actions: dict[tuple[int, int], dict[int, int]] = {}
        with open(csv_path) as f:
            for row in csv.DictReader(f):
                rust_actions.setdefault((int(row["episode"]), int(row["step"])), {})[int(row["agent"])] = int(row["action"])
        assert set(rust_actions) == set(py_actions)
        total = same = 0
        for key, acts in py_actions.items():
            for i, a in enumerate(acts):
                total += 1
                same += int(rust_actions[key][i] == a)
        assert same / total >= 0.99, f"{backend}: {same}/{total} identical actions"


def test_every_opset_end_runs_in_rust_and_models_describe_the_bundle(tmp_path, mate_rt):
    """Bundles at both ends of `mate export --opset` load and evaluate in Rust with either backend,
    with the same returns; `mate-rt inspect` shows each model's description, whose manifest hash
    (the SHA-256 of manifest.json's bytes, format 2) equals the one Rust computes (it checks it on load)."""
    from mate.export.bundle import EXPORT_OPSETS, MANIFEST_NAME, sha256_bytes

    torch.set_num_threads(1)
    run = tmp_path / "run"
    train(make_config("mpe-navigation-pen1", "mix-mate", total_steps=1000, seed=2, eval_episodes=0, tensorboard=False), run)
    returns = {}
    for opset in (EXPORT_OPSETS.start, EXPORT_OPSETS.stop - 1):
        bundle = export_run(run, tmp_path / f"b{opset}", opset=opset)
        res = subprocess.run([str(mate_rt), "inspect", str(bundle.path), "--json"], capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        info = json.loads(res.stdout)
        assert info["manifest_sha256"] == sha256_bytes((bundle.path / MANIFEST_NAME).read_bytes())
        assert info["checks"]["native"] == "ok"
        for described, entry in zip(info["files"], bundle.manifest["models"], strict=True):
            assert described["opset"] == opset and described["metadata"]["mate.role"] == entry["role"]
            assert described["metadata"]["mate.manifest_sha256"] == info["manifest_sha256"]
            assert described["graph_doc"] and all(t["doc"] for t in described["inputs"] + described["outputs"])
        for backend in ("ort", "native"):
            common = ["--episodes", "4", "--seed", "3", "--greedy", "--backend", backend, "--json"]
            res = subprocess.run([str(mate_rt), "eval", str(bundle.path), *common], capture_output=True, text=True, timeout=300)
            assert res.returncode == 0, res.stderr
            returns[(opset, backend)] = json.loads(res.stdout)["returns"]
    first = next(iter(returns.values()))
    for key, r in returns.items():
        np.testing.assert_allclose(r, first, atol=1e-5, err_msg=str(key))


@pytest.mark.parametrize("task,algorithm", [("mpe-navigation-pen1", "mix-mate"), ("lbf-8x8-2p-2f", "maa2c")])
def test_mate_eval_of_bundle_and_run_equals_mate_rt_eval(tmp_path, mate_rt, task, algorithm, capsys):
    """`mate eval` (Python: ONNX Runtime on the bundle, torch on the run folder) and `mate-rt
    eval` give the same greedy episodes and statistics on the same seeds."""
    from mate.cli import main

    torch.set_num_threads(1)
    run = tmp_path / "run"
    cfg = make_config(task, algorithm, total_steps=2000, seed=1, eval_episodes=0, tensorboard=False)
    train(cfg, run)
    bundle = tmp_path / "team"
    export_run(run, bundle)
    results = {}
    for name, target in (("bundle", bundle), ("run", run)):
        assert main(["eval", str(target), "--episodes", str(EPISODES), "--seed", str(SEED), "--greedy", "--json"]) == 0
        results[name] = json.loads(capsys.readouterr().out)
    env = dict(os.environ)
    rust = subprocess.run(
        [str(mate_rt), "eval", str(bundle), "--episodes", str(EPISODES), "--seed", str(SEED), "--greedy", "--json", "--backend", "native"],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    results["mate-rt"] = json.loads(rust.stdout)
    # `mate rt ...` is mate-rt: found through MATE_RT, its ONNX Runtime the wheel's with no
    # ORT_DYLIB_PATH or virtualenv set, from a folder with no .venv above it
    for key in ("ORT_DYLIB_PATH", "VIRTUAL_ENV"):
        env.pop(key, None)
    env["MATE_RT"] = str(mate_rt)
    via_mate = subprocess.run(
        [sys.executable, "-m", "mate", "rt", "eval", str(bundle), "--episodes", str(EPISODES), "--seed", str(SEED), "--greedy", "--json"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    assert via_mate.returncode == 0, via_mate.stderr
    results["mate rt"] = json.loads(via_mate.stdout)
    np.testing.assert_allclose(results["mate rt"]["returns"], results["mate-rt"]["returns"], atol=1e-5)
    for name in ("bundle", "run"):
        r = results[name]
        np.testing.assert_allclose(r["returns"], results["mate-rt"]["returns"], rtol=1e-5, atol=1e-5, err_msg=name)
        assert r["lengths"] == results["mate-rt"]["lengths"], name
        assert r["variants"] == results["mate-rt"]["variants"], name
        assert r["iqm"] == pytest.approx(results["mate-rt"]["iqm"], abs=1e-4) and r["mean"] == pytest.approx(
            results["mate-rt"]["mean"], abs=1e-4
        )
    assert results["bundle"]["source"] == "bundle" and results["run"]["source"] == "run"


def test_mate_eval_text_output_and_bad_targets(tmp_path, capsys):
    from mate.cli import main

    assert main(["eval", str(tmp_path / "nothing")]) == 2
    assert "neither a team bundle" in capsys.readouterr().err
