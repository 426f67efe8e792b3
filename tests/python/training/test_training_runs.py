"""Whole training runs on the fake env: determinism, resume, fine-tuning, bad input."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402
import torch  # noqa: E402

from mate.config.train import make_config  # noqa: E402
from mate.errors import TrainingError  # noqa: E402
from mate.experiments.protocol import fine_tune_config  # noqa: E402
from mate.training.checkpoint import load_checkpoint  # noqa: E402
from mate.training.loop import train  # noqa: E402

torch.set_num_threads(1)
ENVS = fake_env.FakeEnvs
LOGS = ("episodes.csv", "eval.csv", "metrics.csv")


def _cfg(algorithm="mix-mate", steps=1000, **kw):
    kw.setdefault("eval_episodes", 3)
    kw.setdefault("log_interval", 50)
    kw.setdefault("tensorboard", False)
    return make_config("fake-grid-2ag", algorithm, total_steps=steps, seed=3, **kw)


def _logs(run):
    return {name: (run / name).read_text() for name in LOGS}


@pytest.mark.parametrize("algorithm,profile", [("maa2c", "paper"), ("mix-mate", "paper"), ("cen-mate", "reference")])
def test_same_seed_same_results(tmp_path, algorithm, profile):
    a = train(_cfg(algorithm, profile=profile), tmp_path / "a", env_module=ENVS)
    b = train(_cfg(algorithm, profile=profile), tmp_path / "b", env_module=ENVS)
    la, lb = _logs(a.run_dir), _logs(b.run_dir)
    assert la["metrics.csv"].count("\n") > 10 and la["episodes.csv"].count("\n") > 5
    assert la == lb
    c = train(
        make_config(
            "fake-grid-2ag", algorithm, profile=profile, total_steps=1000, seed=4, eval_episodes=3, log_interval=50, tensorboard=False
        ),
        tmp_path / "c",
        env_module=ENVS,
    )
    assert _logs(c.run_dir)["metrics.csv"] != la["metrics.csv"]


@pytest.mark.parametrize("algorithm", ["maa2c", "ind-mate", "cen-mate", "mix-mate"])
def test_resume_equals_uninterrupted(tmp_path, algorithm):
    kw = dict(save_interval=300, eval_interval=400)
    full = train(_cfg(algorithm, steps=1200, **kw), tmp_path / "full", env_module=ENVS)
    with pytest.raises(KeyboardInterrupt):
        train(_cfg(algorithm, steps=1200, **kw), tmp_path / "cut", env_module=fake_env.interrupted_at(ENVS, 850))
    assert load_checkpoint(tmp_path / "cut")["counters"]["global_step"] == 600
    resumed = train(_cfg(algorithm, steps=1200, **kw), tmp_path / "cut", resume=True, env_module=ENVS)
    assert resumed.global_step == full.global_step == 1200
    assert _logs(tmp_path / "cut") == _logs(full.run_dir)
    a, b = load_checkpoint(tmp_path / "cut"), load_checkpoint(full.run_dir)
    for key in a["agent"]:
        assert torch.equal(a["agent"][key], b["agent"][key]), key


def test_finetune_freezes_mate_and_trains_agents(tmp_path):
    src = train(_cfg("mix-mate", steps=500), tmp_path / "src", env_module=ENVS)
    source = load_checkpoint(src.run_dir)
    ft_cfg = fine_tune_config(src.run_dir, "fake-grid-2ag", total_steps=500, seed=5, eval_episodes=2, tensorboard=False)
    assert ft_cfg.mate.frozen and ft_cfg.init_from
    ft = train(ft_cfg, tmp_path / "ft", env_module=ENVS)
    after = load_checkpoint(ft.run_dir)
    for key, value in source["mate"].items():  # encoders, decoder, mixer unchanged
        assert torch.equal(value, after["mate"][key]), key
    assert any(k.startswith("mixer.") for k in source["mate"])
    for prefix in ("actors.", "critics.", "target_critics."):
        keys = [k for k in source["agent"] if k.startswith(prefix)]
        assert any(not torch.equal(source["agent"][k], after["agent"][k]) for k in keys), prefix


def test_finetune_loads_targets_per_profile(tmp_path):
    from mate.training.loop import build_models
    from mate.training.resume import load_source

    src = train(_cfg("maa2c", steps=300), tmp_path / "src", env_module=ENVS)
    state = load_checkpoint(src.run_dir)["agent"]
    for profile, loaded in (("paper", True), ("reference", False)):
        cfg = fine_tune_config(src.run_dir, "fake-grid-2ag", total_steps=100, profile=profile)
        agent, mate = build_models(cfg, 2, 6, 5)
        load_source(agent, mate, cfg, src.run_dir)
        assert torch.equal(agent.actors.input_fc.weight, state["actors.input_fc.weight"])
        same = torch.equal(agent.target_critics.fc1.weight, state["target_critics.fc1.weight"])
        assert same is loaded


def test_bad_input_errors(tmp_path):
    with pytest.raises(TrainingError, match="unknown task 'nope'.*fake-grid-2ag"):
        train(make_config("nope", tensorboard=False), tmp_path / "x", env_module=ENVS)
    with pytest.raises(TrainingError, match="valid algorithms"):
        make_config("fake-grid-2ag", "qmix")
    # existing run folder without resume: error, nothing damaged
    run = train(_cfg("maa2c", steps=100), tmp_path / "run", env_module=ENVS).run_dir
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    with pytest.raises(TrainingError, match="already holds"):
        train(_cfg("maa2c", steps=100), run, env_module=ENVS)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    # missing and corrupt checkpoints
    with pytest.raises(TrainingError, match="cannot resume .*no such run folder"):
        train(_cfg("maa2c"), tmp_path / "missing", resume=True, env_module=ENVS)
    (tmp_path / "empty").mkdir()
    with pytest.raises(TrainingError, match="neither a checkpoint nor a config.json"):
        train(None, tmp_path / "empty", resume=True, env_module=ENVS)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(TrainingError, match="corrupt checkpoint"):
        train(_cfg("maa2c"), tmp_path / "bad", resume=True, env_module=ENVS)
    # fine-tune source whose sizes do not fit
    cfg = make_config("fake-grid-3ag", "maa2c", total_steps=100, init_from=str(run), tensorboard=False)
    with pytest.raises(TrainingError, match="does not fit"):
        train(cfg, tmp_path / "ft3", env_module=ENVS)
    # fine-tune source with another algorithm
    cfg = make_config("fake-grid-2ag", "ind-mate", total_steps=100, init_from=str(run), tensorboard=False)
    with pytest.raises(TrainingError, match="keep the algorithm"):
        train(cfg, tmp_path / "ft4", env_module=ENVS)


def test_nan_loss_stops_with_message_and_keeps_checkpoint(tmp_path):
    cfg = _cfg("maa2c", steps=600, save_interval=200)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "r", env_module=fake_env.interrupted_at(ENVS, 250))
    ckpt = load_checkpoint(tmp_path / "r")
    # make the next update diverge: a NaN learning rate turns every weight into NaN
    ckpt["optimiser"]["param_groups"][0]["lr"] = float("nan")
    import mate.training.checkpoint as mc

    mc.save_checkpoint(tmp_path / "r" / "checkpoint.pt", ckpt)
    good = (tmp_path / "r" / "checkpoint.pt").read_bytes()
    from mate.errors import NonFiniteLossError

    with pytest.raises(NonFiniteLossError, match="last good checkpoint"):
        train(cfg, tmp_path / "r", resume=True, env_module=ENVS)
    assert (tmp_path / "r" / "checkpoint.pt").read_bytes() == good


def test_final_evaluation_not_repeated_at_a_periodic_evaluation_step(tmp_path):
    run = train(_cfg("ind-mate", steps=400, eval_interval=200), tmp_path / "r", env_module=ENVS).run_dir
    rows = (run / "eval.csv").read_text().splitlines()[1:]
    steps = [r.split(",")[0] for r in rows]
    assert steps == ["200", "200", "400", "400"]  # stochastic + greedy at each evaluation, none twice


def test_resuming_a_finished_run_does_nothing(tmp_path):
    first = train(_cfg("mix-mate", steps=300), tmp_path / "r", env_module=ENVS)
    before = {p.name: p.read_bytes() for p in first.run_dir.iterdir() if p.is_file()}
    again = train(None, tmp_path / "r", resume=True, env_module=ENVS)
    assert again.already_finished and not first.already_finished
    assert again.final_eval == first.final_eval and again.global_step == 300
    assert {p.name: p.read_bytes() for p in first.run_dir.iterdir() if p.is_file()} == before


def test_run_killed_before_its_first_checkpoint_restarts_cleanly(tmp_path):
    cfg = _cfg("cen-mate", steps=600, save_interval=10**6, save_seconds=0)
    full = train(cfg, tmp_path / "full", env_module=ENVS)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "cut", env_module=fake_env.interrupted_at(ENVS, 300))
    assert not (tmp_path / "cut" / "checkpoint.pt").exists() and (tmp_path / "cut" / "config.json").exists()
    # without --resume the folder is refused (it holds a run); with it, the run starts afresh
    with pytest.raises(TrainingError, match="pass --resume"):
        train(cfg, tmp_path / "cut", env_module=ENVS)
    resumed = train(None, tmp_path / "cut", resume=True, env_module=ENVS)
    assert resumed.global_step == 600
    assert _logs(tmp_path / "cut") == _logs(full.run_dir)
    # a folder with anything else in it is never cleared
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    (tmp_path / "other" / "config.json").write_text(cfg.to_json())
    with pytest.raises(TrainingError, match="notes.txt"):
        train(None, tmp_path / "other", resume=True, env_module=ENVS)
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_sigint_saves_a_checkpoint_and_the_run_resumes_exactly(tmp_path):
    import os
    import signal

    from mate.errors import TrainingInterrupted

    cfg = _cfg("mix-mate", steps=800, save_interval=10**6, save_seconds=0, eval_interval=400)
    full = train(cfg, tmp_path / "full", env_module=ENVS)

    class Interrupting(ENVS.VecEnv):
        calls = 0

        def step(self, actions):
            Interrupting.calls += 1
            if Interrupting.calls == 45:  # the signal arrives in the middle of a rollout
                os.kill(os.getpid(), signal.SIGINT)
            return super().step(actions)

    class Module:
        VecEnv = Interrupting
        list_tasks = staticmethod(ENVS.list_tasks)

    with pytest.raises(TrainingInterrupted, match="SIGINT at step .*: checkpoint saved in") as info:
        train(cfg, tmp_path / "cut", env_module=Module)
    assert info.value.run_dir == tmp_path / "cut" and info.value.signum == signal.SIGINT and not info.value.completed
    saved = load_checkpoint(tmp_path / "cut")
    assert 0 < saved["counters"]["global_step"] < 800
    resumed = train(None, tmp_path / "cut", resume=True, env_module=ENVS)
    assert resumed.global_step == 800
    assert _logs(tmp_path / "cut") == _logs(full.run_dir)


@pytest.mark.skipif(shutil.which("c++") is None and shutil.which("g++") is None, reason="torch.compile needs a C++ compiler")
def test_compiled_losses_train_like_the_eager_ones(tmp_path):
    """`compile=True` runs the same definitions through torch.compile: deterministic, and (MAA2C,
    whose loss draws no random numbers) close to the eager run; TorchInductor reorders float
    operations, so not bit-identical."""
    for name, algorithm, compiled in (
        ("eager", "maa2c", False),
        ("compiled", "maa2c", True),
        ("mate-a", "ind-mate", True),
        ("mate-b", "ind-mate", True),
    ):
        train(_cfg(algorithm, steps=300, compile=compiled), tmp_path / name, env_module=ENVS)
    e, c = load_checkpoint(tmp_path / "eager"), load_checkpoint(tmp_path / "compiled")
    assert c["config"]["compile"] is True
    for key in e["agent"]:
        assert torch.allclose(c["agent"][key], e["agent"][key], rtol=1e-4, atol=1e-5), key
    a, b = load_checkpoint(tmp_path / "mate-a"), load_checkpoint(tmp_path / "mate-b")
    for part in ("agent", "mate"):
        for key in a[part]:
            assert torch.equal(a[part][key], b[part][key]), key
