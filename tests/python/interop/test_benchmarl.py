"""BenchMARL runs our tasks (mate.interop.benchmarl_tasks) and MAPPO + Cen-MATE.

BenchMARL 1.5.2 needs torchrl 0.11 and the venv pins 0.14, so its checks run in a subprocess with
the overlay on PYTHONPATH (requirements/benchmarl.txt; this file run as a script is that
subprocess's code): BenchMARL's own experiment construction accepts every task of the registry
(its checker, after torchrl's ``check_env_specs``), a short MAPPO run has finite losses, and the
MAPPO + Cen-MATE example makes MATE's loss fall. They skip when the overlay is not installed;
without it, importing the module names the overlay's install command.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[3]
OVERLAY = REPO / ".venv" / "benchmarl-overlay"
INSTALL = "pip install --no-deps --target .venv/benchmarl-overlay -r requirements/benchmarl.txt"
RESULT = "RESULT "
EXAMPLE = REPO / "docs" / "examples" / "benchmarl_mappo_cen_mate.py"


def _in_overlay(command: str, folder: Path, timeout: float) -> dict[str, Any]:
    if not (OVERLAY / "benchmarl").is_dir():
        pytest.skip(f"the BenchMARL overlay is not installed ({OVERLAY}; `make setup` or {INSTALL})")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(OVERLAY), env.get("PYTHONPATH", "")) if p)
    proc = subprocess.run(
        [sys.executable, __file__, command, str(folder)], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-6000:]
    lines = [line for line in proc.stdout.splitlines() if line.startswith(RESULT)]
    assert lines, proc.stdout[-2000:]
    return json.loads(lines[-1][len(RESULT) :])


@pytest.fixture(scope="module")
def checked() -> dict[str, Any]:
    """The `check` script's figures (one subprocess for the slow tests below)."""
    with tempfile.TemporaryDirectory() as folder:
        return _in_overlay("check", Path(folder), timeout=300)


def test_without_the_overlay_the_module_names_it():
    if importlib.util.find_spec("benchmarl") is not None:
        pytest.skip("benchmarl is importable here (run with the overlay on PYTHONPATH)")
    from mate.errors import MissingExtraError

    with pytest.raises(MissingExtraError, match="requirements/benchmarl.txt") as err:
        importlib.import_module("mate.interop.benchmarl_tasks")
    assert err.value.module == "benchmarl"
    assert "mate.interop.benchmarl_tasks" not in sys.modules


def test_benchmarl_builds_an_experiment_of_a_task_with_and_without_cen_mate(tmp_path):
    quick = _in_overlay("quick", tmp_path, timeout=120)
    assert quick["versions"]["torchrl"].startswith("0.11.")
    assert quick["tasks"]["rware-tiny-2ag"]["observation"] == [2, 131] and quick["tasks"]["rware-tiny-2ag"]["max_steps"] == 500
    cen = quick["mate"]["cen-mate"]
    assert cen["policy_in_keys"] == [["agents", "observation"], ["agents", "task_embedding"]] and all(cen["shared"].values())


@pytest.mark.slow
def test_benchmarl_accepts_every_task(checked):
    from mate import envs

    assert checked["versions"]["torchrl"].startswith("0.11.") and checked["versions"]["benchmarl"] == "1.5.2"
    # the built-in tasks (other tests register task files into this process's registry; the
    # subprocess that ran BenchMARL saw only the built-ins)
    registry = {t.id: t for t in envs.list_tasks() if t.source == "builtin"}
    assert len(registry) == 24 and set(checked["tasks"]) == set(registry)
    for task_id, seen in checked["tasks"].items():
        info = registry[task_id]
        assert seen["member"] == task_id.upper().replace("-", "_")
        assert seen["group_map"] == {"agents": [f"agent_{i}" for i in range(info.n_agents)]}
        assert seen["observation"] == [info.n_agents, info.obs_dim] and seen["n_actions"] == info.n_actions
        assert seen["max_steps"] == info.episode_limit and seen["continuous"] is False
        assert seen["policy_in_keys"] == [["agents", "observation"]]


@pytest.mark.slow
def test_the_task_embedding_is_a_model_input_shared_with_the_callback(checked):
    for variant, seen in checked["mate"].items():
        n = 3  # mpe-navigation-pen1
        assert seen["embedding"] == [n, 6], variant  # 2d, d = 3
        assert seen["policy_in_keys"] == [["agents", "observation"], ["agents", "task_embedding"]]
        assert seen["shared"] == {"collector": True, "test_env": True, "callback": True}
        assert seen["no_grad"] is True


@pytest.mark.slow
def test_a_short_mappo_run_has_finite_losses(checked):
    run = checked["mappo"]
    assert run["iterations"] == 3 and len(run["losses"]) == 3
    for losses in run["losses"]:
        assert set(losses) >= {"loss_objective", "loss_critic", "loss_entropy"}
        assert all(math.isfinite(v) for v in losses.values()), losses
    assert run["evaluations"] >= 1  # BenchMARL's evaluation rollouts (max_steps) ran


@pytest.mark.slow
def test_mate_is_saved_in_benchmarls_checkpoints(checked):
    assert checked["checkpoint"] == {"trained": True, "restored": True, "optimiser_state": True}


@pytest.mark.slow
def test_mappo_cen_mate_makes_the_embedding_loss_fall(tmp_path):
    run = _in_overlay("cen-mate", tmp_path, timeout=300)
    losses = [h["mate/loss"] for h in run["mate"]]
    assert len(losses) == 20 and all(math.isfinite(v) for v in losses)
    first, last = sum(losses[:3]) / 3, sum(losses[-3:]) / 3
    assert last < 0.6 * first, (first, last, losses)
    assert all(math.isfinite(v) for h in run["mappo"] for v in h.values())


# ---------------------------------------------------------------------------------------------
# The subprocess's side (BenchMARL and torchrl 0.11 from the overlay)


def _config(folder: str, iters: int, envs: int = 4, frames: int = 200) -> Any:
    from benchmarl.experiment import ExperimentConfig

    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_iters, cfg.max_n_frames = iters, None
    cfg.on_policy_n_envs_per_worker = envs
    cfg.on_policy_collected_frames_per_batch = frames
    cfg.on_policy_minibatch_size = frames // 2
    cfg.on_policy_n_minibatch_iters = 2
    cfg.evaluation, cfg.render, cfg.loggers, cfg.create_json = False, False, [], False
    cfg.evaluation_episodes = 2  # instances of BenchMARL's test env
    cfg.save_folder, cfg.checkpoint_at_end = folder, False
    return cfg


def _check(folder: str, full: bool = True) -> dict[str, Any]:
    """`full`: every task, the three variants and a short MAPPO run; otherwise one task and
    Cen-MATE."""
    import benchmarl
    import torch
    import torchrl
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment
    from benchmarl.models import MlpConfig
    from torchrl.envs import Compose, TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from mate.interop.benchmarl_tasks import MateLossCallback, MateTask
    from mate.interop.torchrl_mate import MateTransform

    torch.set_num_threads(1)
    mlp = MlpConfig(num_cells=[32], layer_class=torch.nn.Linear, activation_class=torch.nn.Tanh)

    def experiment(task: Any, cfg: Any, callbacks: list[Any] | None = None) -> Any:
        return Experiment(
            task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=mlp, seed=0, config=cfg, callbacks=callbacks
        )

    def in_keys(exp: Any) -> list[list[str]]:
        return [list(k) for k in exp.policy.in_keys]

    out: dict[str, Any] = {"versions": {"torchrl": torchrl.__version__, "benchmarl": benchmarl.__version__}, "tasks": {}, "mate": {}}
    for member in list(MateTask) if full else [MateTask.RWARE_TINY_2AG]:
        task = member.get_task()
        check_env_specs(task.get_env_fun(2, False, 0, "cpu")(), seed=0)
        exp = experiment(task, _config(folder, iters=1))
        out["tasks"][task.task_id] = {
            "member": member.name,
            "group_map": exp.group_map,
            "observation": list(exp.observation_spec["agents", "observation"].shape),
            "n_actions": int(exp.action_spec["agents", "action"].space.n),
            "max_steps": exp.max_steps,
            "continuous": exp.continuous_actions,
            "policy_in_keys": in_keys(exp),
        }
        exp.close()

    for variant in ("ind-mate", "cen-mate", "mix-mate") if full else ("cen-mate",):
        task = MateTask.MPE_NAVIGATION_PEN1.get_task(config={"task_embedding": variant})
        env = task.get_env_fun(2, False, 0, "cpu")()
        env = TransformedEnv(env, Compose(*task.get_env_transforms(env)))
        check_env_specs(env, seed=0)
        grads = env.rollout(3)["agents", "task_embedding"].requires_grad
        callback = MateLossCallback()
        exp = experiment(task, _config(folder, iters=1), [callback])

        def mate_of(e: Any) -> Any:
            return next(t.mate for t in e.transform if isinstance(t, MateTransform))

        out["mate"][variant] = {
            "embedding": list(exp.observation_spec["agents", "task_embedding"].shape),
            "policy_in_keys": in_keys(exp),
            "shared": {
                "collector": mate_of(exp.collector.env) is task.task_embedding,
                "test_env": mate_of(exp.test_env) is task.task_embedding,
                "callback": callback.task_embedding is task.task_embedding,
            },
            "no_grad": not grads,
        }
        exp.close()
    if not full:
        return out

    cfg = _config(folder, iters=3)
    cfg.evaluation, cfg.create_json, cfg.evaluation_interval = True, True, 3 * cfg.on_policy_collected_frames_per_batch
    losses = _example().TrainingLosses()  # a callback class BenchMARL can pickle
    exp = experiment(MateTask.LBF_8X8_2P_2F.get_task(), cfg, [losses])
    exp.run()
    out["mappo"] = {"iterations": exp.n_iters_performed, "losses": losses.history, "evaluations": losses.evaluations}

    # MATE's weights and optimiser in BenchMARL's checkpoint, and back
    def cen_mate_experiment(cfg: Any) -> tuple[Any, Any]:
        task = MateTask.MPE_NAVIGATION_PEN1.get_task(config={"task_embedding": "cen-mate"})
        return experiment(task, cfg, [MateLossCallback()]), task

    cfg = _config(folder, iters=2)
    cfg.checkpoint_at_end = True
    exp, task = cen_mate_experiment(cfg)
    initial = {k: v.clone() for k, v in task.task_embedding.state_dict().items()}
    exp.run()
    trained = task.task_embedding.state_dict()
    cfg = _config(folder, iters=2)
    cfg.restore_file = str(next((exp.folder_name / "checkpoints").glob("*.pt")))
    restored_exp, restored_task = cen_mate_experiment(cfg)
    restored = restored_task.task_embedding
    out["checkpoint"] = {
        "trained": any(not torch.equal(initial[k], v) for k, v in trained.items()),
        "restored": all(torch.equal(restored.state_dict()[k], v) for k, v in trained.items()),
        "optimiser_state": len(restored.optimiser.state) > 0,
    }
    restored_exp.close()
    return out


def _example() -> Any:
    """docs/examples/benchmarl_mappo_cen_mate.py as a module that pickle finds (BenchMARL
    pickles an experiment's callbacks)."""
    if "benchmarl_mappo_cen_mate" in sys.modules:
        return sys.modules["benchmarl_mappo_cen_mate"]
    spec = importlib.util.spec_from_file_location("benchmarl_mappo_cen_mate", EXAMPLE)
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = example
    spec.loader.exec_module(example)
    return example


def _cen_mate(folder: str) -> dict[str, Any]:
    example = _example()
    args = ["--iters", "20", "--envs", "8", "--frames-per-batch", "400", "--minibatch", "200", "--epochs", "2"]
    return example.main([*args, "--mate-lr", "3e-3", "--loggers", "--save-folder", folder])


if __name__ == "__main__":
    command, target = sys.argv[1], sys.argv[2]
    scripts: dict[str, Callable[[str], dict[str, Any]]] = {
        "check": _check,
        "quick": lambda folder: _check(folder, full=False),
        "cen-mate": _cen_mate,
    }
    result = scripts[command](target)
    print(RESULT + json.dumps(result), flush=True)
