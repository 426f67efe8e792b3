"""A team trained on a custom task (one from a task file) carries the task's definition in its
bundle (`task_definition` of manifest.json, covered by the manifest hash): `mate-rt eval` and
`mate eval` play it in a fresh process with no task file, with the same episodes; the same task
given again is fine, another task under its id is refused, and an edited definition fails the
bundle's hash checks."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from e2e_fixtures import build_mate_rt  # noqa: E402

pytest.importorskip("torch")
pytest.importorskip("onnxruntime")

TASK_ID = "e2e-custom-lbf"
TASK_TOML = f'[[task]]\nid = "{TASK_ID}"\nenv = "lbf"\nsize = 6\nplayers = 2\nfoods = 1\nmax_steps = 30\n'
OTHER_TOML = TASK_TOML.replace("foods = 1", "foods = 2")

TRAIN_AND_EXPORT = """
import sys
from mate import envs
from mate.config.train import make_config
from mate.export.onnx import export_run
from mate.training.loop import train

envs.register_task_file(sys.argv[1])
cfg = make_config(sys.argv[2], "ind-mate", total_steps=600, seed=0, eval_episodes=0, tensorboard=False)
train(cfg, sys.argv[3])
export_run(sys.argv[3], sys.argv[4])
"""


@pytest.fixture(scope="module")
def mate_rt() -> Path:
    return build_mate_rt()


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    return env


@pytest.fixture(scope="module")
def custom_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("custom")
    (tmp / "tasks.toml").write_text(TASK_TOML)
    bundle = tmp / "team"
    done = subprocess.run(
        [sys.executable, "-c", TRAIN_AND_EXPORT, str(tmp / "tasks.toml"), TASK_ID, str(tmp / "run"), str(bundle)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return bundle


def _rt(mate_rt: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(mate_rt), *args], capture_output=True, text=True, env=_env(), timeout=300)


def test_the_bundle_carries_the_definition(custom_bundle: Path) -> None:
    manifest = json.loads((custom_bundle / "manifest.json").read_text())
    assert manifest["task"] == TASK_ID
    (entry,) = manifest["task_definition"]["task"]
    assert entry["id"] == TASK_ID and entry["env"] == "lbf" and entry["size"] == 6 and entry["foods"] == 1
    assert "tasks.toml" in entry["description"], "the defaulted description names the original file"


def test_both_runtimes_play_it_without_the_task_file(custom_bundle: Path, mate_rt: Path, tmp_path: Path) -> None:
    common = ["--episodes", "6", "--seed", "3", "--greedy", "--json"]
    rust = _rt(mate_rt, "eval", str(custom_bundle), *common, "--backend", "native")
    assert rust.returncode == 0, rust.stderr
    python = subprocess.run(
        [sys.executable, "-m", "mate", "eval", str(custom_bundle), *common],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=tmp_path,
        timeout=300,
    )
    assert python.returncode == 0, python.stderr
    r, p = json.loads(rust.stdout), json.loads(python.stdout)
    assert r["task"] == p["task"] == TASK_ID
    assert p["lengths"] == r["lengths"] and all(n <= 30 for n in r["lengths"])
    assert p["returns"] == pytest.approx(r["returns"], abs=1e-5)


def test_the_same_task_again_is_fine_another_under_its_id_is_refused(custom_bundle: Path, mate_rt: Path, tmp_path: Path) -> None:
    (tmp_path / "same.toml").write_text(TASK_TOML)
    (tmp_path / "other.toml").write_text(OTHER_TOML)
    assert _rt(mate_rt, "--tasks-file", str(tmp_path / "same.toml"), "eval", str(custom_bundle), "--episodes", "2").returncode == 0
    other = _rt(mate_rt, "--tasks-file", str(tmp_path / "other.toml"), "eval", str(custom_bundle), "--episodes", "2")
    assert other.returncode == 2 and TASK_ID in other.stderr and "other.toml" in other.stderr, other.stderr
    python = subprocess.run(
        [sys.executable, "-m", "mate", "--tasks-file", str(tmp_path / "other.toml"), "eval", str(custom_bundle), "--episodes", "2"],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert python.returncode == 2 and python.stderr.startswith("mate: error:") and TASK_ID in python.stderr, python.stderr


def test_an_edited_definition_fails_the_bundle_checks(custom_bundle: Path, mate_rt: Path, tmp_path: Path) -> None:
    edited = tmp_path / "edited"
    shutil.copytree(custom_bundle, edited)
    manifest = json.loads((edited / "manifest.json").read_text())
    manifest["task_definition"]["task"][0]["foods"] = 2
    (edited / "manifest.json").write_text(json.dumps(manifest, indent=2))
    res = _rt(mate_rt, "eval", str(edited), "--episodes", "2")
    assert res.returncode == 2 and "manifest" in res.stderr and "panicked" not in res.stderr, res.stderr
