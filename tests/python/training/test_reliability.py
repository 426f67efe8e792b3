"""Regressions of the second reliability probe: resume equals the uninterrupted run on every
family (evaluation included), a run killed between its finished checkpoint and its summary
finishes, stop messages name a command that works and exit 130 / 143, `--steps` counts on a
resume that starts afresh, a refused resume writes nothing, config.json is checked against the
checkpoint, crafted payloads are refused, the largest seed trains, and budgets that cannot fit
in memory or damaged files of any size fail before they cost memory."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))
import fake_env  # noqa: E402

fake_env.ensure_mate_importable()

import pytest  # noqa: E402
import torch  # noqa: E402

from mate.config.train import MAX_SEED, make_config  # noqa: E402
from mate.errors import TrainingError, TrainingInterrupted  # noqa: E402
from mate.files import LOCK_NAME  # noqa: E402
from mate.training import checkpoint as ckpt_io  # noqa: E402
from mate.training.loop import MAX_TRAINING_MEMORY, memory_estimate, train  # noqa: E402
from mate.training.rundir import CONFIG_NAME, LOG_FILES, SUMMARY_NAME  # noqa: E402

torch.set_num_threads(1)
ENVS = fake_env.FakeEnvs
REPO = Path(__file__).resolve().parents[3]


def _cfg(algorithm: str = "mix-mate", steps: int = 600, task: str = "fake-grid-2ag", **kw):
    kw.setdefault("eval_episodes", 3)
    kw.setdefault("log_interval", 50)
    kw.setdefault("tensorboard", False)
    return make_config(task, algorithm, total_steps=steps, seed=3, **kw)


def _logs(run: Path) -> dict[str, str]:
    return {name: (run / name).read_text() for name in LOG_FILES}


def _checkpointed(tmp_path: Path, name: str = "cut", **kw) -> Path:
    """A run folder interrupted after a checkpoint at step 300 of 600."""
    kw.setdefault("save_interval", 300)
    with pytest.raises(KeyboardInterrupt):
        train(_cfg(**kw), tmp_path / name, env_module=fake_env.interrupted_at(ENVS, 450))
    assert ckpt_io.load_checkpoint(tmp_path / name)["counters"]["global_step"] == 300
    return tmp_path / name


# ---------------------------------------------------------------------------------------------
# 1. resume equals the uninterrupted run on the real envs of every family, evaluation included


def _signal_once_at(env_module, env_steps: int):
    """An env module like `env_module` whose first VecEnv (the training envs) sends this process
    one SIGINT after `env_steps` env steps: the run stops at its next safe point, checkpointed."""

    class Module:
        list_tasks = staticmethod(env_module.list_tasks)
        made = 0

        @classmethod
        def VecEnv(cls, *args, **kwargs):  # noqa: N802 - the env module's class name
            env = env_module.VecEnv(*args, **kwargs)
            cls.made += 1
            if cls.made > 1:
                return env
            inner, counted = env.step, [0]

            def step(actions):
                out = inner(actions)
                counted[0] += env.num_envs
                if counted[0] == env_steps:
                    os.kill(os.getpid(), signal.SIGINT)
                return out

            return _Stepping(env, step)

    return Module


class _Stepping:
    """`env` with its `step` replaced (the compiled VecEnv's attributes are read-only)."""

    def __init__(self, env, step):
        self._env, self.step = env, step

    def __getattr__(self, name):
        return getattr(self._env, name)


FAMILY_TASKS = ("lbf-8x8-2p-2f", "rware-tiny-2ag", "bpush-small-2ag", "mpe-navigation-pen1")


@pytest.mark.parametrize("task", FAMILY_TASKS)
def test_resume_after_an_evaluation_equals_the_uninterrupted_run_on_every_family(tmp_path, task):
    """The evaluator's envs are used instances when the uninterrupted run evaluates again, fresh
    ones after a resume: their seeded resets must give the same episodes (LBF did not)."""
    import mate.envs as envs

    cfg = dict(task=task, steps=1500, eval_interval=500, eval_episodes=4, save_interval=10**6, log_interval=250)
    full = train(_cfg("mix-mate", **cfg), tmp_path / "full", env_module=envs)
    with pytest.raises(TrainingInterrupted):  # one SIGINT at 660: the run checkpoints at 700 and stops
        train(_cfg("mix-mate", **cfg), tmp_path / "cut", env_module=_signal_once_at(envs, 660))
    assert ckpt_io.load_checkpoint(tmp_path / "cut")["counters"]["global_step"] == 700
    resumed = train(None, tmp_path / "cut", resume=True, env_module=envs)
    assert resumed.global_step == full.global_step == 1500
    assert (tmp_path / "cut" / "eval.csv").read_text().count("\n") == 1 + 2 * 3
    assert _logs(tmp_path / "cut") == _logs(full.run_dir)
    assert resumed.final_eval == full.final_eval


# ---------------------------------------------------------------------------------------------
# 2. killed between the finished checkpoint and summary.json


@pytest.mark.parametrize("damage", ["deleted", "garbage", "truncated"])
def test_a_finished_checkpoint_without_a_readable_summary_finishes_the_run(tmp_path, damage):
    full = train(_cfg("maa2c", steps=300), tmp_path / "r", env_module=ENVS)
    summary = tmp_path / "r" / SUMMARY_NAME
    want = json.loads(summary.read_text())
    if damage == "deleted":
        summary.unlink()
    elif damage == "garbage":
        summary.write_bytes(b"\x00\xff not json")
    else:
        summary.write_text(summary.read_text()[:20])
    again = train(None, tmp_path / "r", resume=True, env_module=ENVS)
    assert again.already_finished and again.global_step == full.global_step == 300
    assert again.final_eval == full.final_eval and again.recent_return == full.recent_return
    assert json.loads(summary.read_text()) == want


def test_a_grid_phase_whose_summary_is_missing_is_reused(tmp_path):
    from mate.experiments.protocol import _run_phase

    cfg = _cfg("maa2c", steps=300)
    train(cfg, tmp_path / "p", env_module=ENVS)
    (tmp_path / "p" / SUMMARY_NAME).unlink()
    result = _run_phase(cfg, tmp_path / "p", ENVS, progress=False)
    assert result.result is not None and result.result.already_finished
    assert (tmp_path / "p" / SUMMARY_NAME).is_file()


# ---------------------------------------------------------------------------------------------
# 3. stop messages and exit codes


def _module_whose_nth_vecenv_signals(n: int, signum: int):
    """An env module whose n-th VecEnv sends `signum` to this process at its first step."""

    class Module:
        list_tasks = staticmethod(ENVS.list_tasks)
        made = 0

        @classmethod
        def VecEnv(cls, *args, **kwargs):  # noqa: N802 - the env module's class name
            cls.made += 1
            env = ENVS.VecEnv(*args, **kwargs)
            if cls.made == n:
                inner_step = env.step

                def step(actions):
                    env.step = inner_step
                    os.kill(os.getpid(), signum)
                    return inner_step(actions)

                env.step = step
            return env

    return Module


def test_a_signal_during_the_final_evaluation_is_reported_and_the_run_is_complete(tmp_path):
    cfg = _cfg("mix-mate", steps=300, eval_interval=0)
    module = _module_whose_nth_vecenv_signals(2, signal.SIGTERM)  # the 2nd VecEnv is the evaluator's
    with pytest.raises(TrainingInterrupted, match="during the final evaluation") as info:
        train(cfg, tmp_path / "r", env_module=module)
    assert info.value.completed and info.value.signum == signal.SIGTERM
    assert (tmp_path / "r" / SUMMARY_NAME).is_file()
    assert ckpt_io.load_checkpoint(tmp_path / "r")["counters"]["finished"]
    again = train(None, tmp_path / "r", resume=True, env_module=ENVS)
    assert again.already_finished


def test_stop_messages_name_a_command_that_parses():
    from mate.cli import build_parser
    from mate.cli.app import interrupted_message

    err = TrainingInterrupted("SIGINT at step 50: checkpoint saved in runs/a b", signum=2, run_dir=Path("runs/a b"))
    line = interrupted_message(err, "train", ["train", "--task", "x"])
    command = line.split("`")[1]
    assert command == "mate train --resume 'runs/a b'"
    import shlex

    args = build_parser().parse_args(shlex.split(command)[1:])
    assert args.resume == "runs/a b"
    grid_line = interrupted_message(err, "table1-row", ["table1-row", "--row", "lbf-1", "--out", "o"])
    assert "the same command" in grid_line and "`mate table1-row --row lbf-1 --out o`" in grid_line
    done = TrainingInterrupted("SIGINT during the final evaluation: ...", signum=2, run_dir=Path("r"), completed=True)
    assert "--resume" not in interrupted_message(done, "train", ["train"])


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_mate_train_stopped_by_a_signal_exits_128_plus_it_and_its_command_resumes(tmp_path, signum):
    run = tmp_path / "run"
    argv = [sys.executable, "-m", "mate.cli.app", "train", "--task", "mpe-navigation-pen1", "--algorithm", "maa2c"]
    argv += ["--steps", "40k", "--run-dir", str(run), "--no-progress", "--eval-episodes", "2"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(600):  # until the loop runs (episodes logged)
            if (run / "episodes.csv").is_file() and (run / "episodes.csv").read_text().count("\n") > 2:
                break
            if proc.poll() is not None:
                break
            import time

            time.sleep(0.1)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signum, err
    assert "mate: error" not in err
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"mate: {signal.Signals(signum).name} at step ")
    command = line.split("`")[1]
    assert command == f"mate train --resume {run}"
    done = subprocess.run([sys.executable, "-m", "mate.cli.app", *command.split()[1:], "--no-progress"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert json.loads((run / SUMMARY_NAME).read_text())["global_step"] == 40_000


# ---------------------------------------------------------------------------------------------
# 4. --steps on a resume that starts afresh; 5. a refused resume writes nothing


@pytest.mark.parametrize("steps", [400, 800])
def test_resuming_a_run_killed_before_its_first_checkpoint_takes_steps(tmp_path, steps):
    cfg = _cfg("cen-mate", steps=600, save_interval=10**6, save_seconds=0)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "cut", env_module=fake_env.interrupted_at(ENVS, 300))
    assert not (tmp_path / "cut" / "checkpoint.pt").exists()
    resumed = train(None, tmp_path / "cut", resume=True, total_steps=steps, env_module=ENVS)
    assert resumed.global_step == steps
    assert json.loads((tmp_path / "cut" / CONFIG_NAME).read_text())["total_steps"] == steps


def test_steps_set_the_budget_of_a_checkpointed_run_and_may_not_undercut_it(tmp_path):
    cut = _checkpointed(tmp_path)
    with pytest.raises(TrainingError, match="at step 300; pass --steps 300 or more"):
        train(None, cut, resume=True, total_steps=250, env_module=ENVS)
    result = train(None, cut, resume=True, total_steps=450, env_module=ENVS)
    assert result.global_step == 450
    assert json.loads((cut / CONFIG_NAME).read_text())["total_steps"] == 450


def test_a_refused_resume_leaves_no_lock_file(tmp_path):
    foreign = tmp_path / "etc"
    foreign.mkdir()
    (foreign / "passwd").write_text("root")
    with pytest.raises(TrainingError, match="no run folder"):
        train(None, foreign, resume=True, env_module=ENVS)
    assert sorted(p.name for p in foreign.iterdir()) == ["passwd"]
    # a fresh run refused inside its lock leaves no lock file either
    with pytest.raises(TrainingError, match="not empty"):
        train(_cfg(), foreign, env_module=ENVS)
    assert sorted(p.name for p in foreign.iterdir()) == ["passwd"]
    # and a finished run keeps none
    done = train(_cfg("maa2c", steps=100), tmp_path / "done", env_module=ENVS)
    assert not (done.run_dir / LOCK_NAME).exists()


# ---------------------------------------------------------------------------------------------
# 8. config.json is checked against the checkpoint


@pytest.mark.parametrize(
    "damage,match",
    [
        ("edited", r"differs from its checkpoint's config at 'maa2c'"),
        ("garbage", "unreadable"),
        ("deleted", "missing"),
        ("a list", "not a config"),
    ],
)
def test_a_damaged_config_json_is_detected_on_resume_and_can_be_repaired(tmp_path, damage, match):
    cut = _checkpointed(tmp_path)
    path = cut / CONFIG_NAME
    original = path.read_text()
    if damage == "edited":
        data = json.loads(original)
        data["maa2c"]["lr"] = 0.5
        path.write_text(json.dumps(data))
    elif damage == "garbage":
        path.write_bytes(b"{\x00")
    elif damage == "deleted":
        path.unlink()
    else:
        path.write_text("[]")
    with pytest.raises(TrainingError, match=match):
        train(None, cut, resume=True, env_module=ENVS)
    result = train(None, cut, resume=True, env_module=ENVS, repair_config=True)
    assert result.global_step == 600
    assert json.loads(path.read_text()) == json.loads(original)


def test_repair_config_is_a_cli_option_of_resume_only(tmp_path):
    from mate.cli import main

    assert main(["train", "--task", "fake", "--repair-config"]) == 2


# ---------------------------------------------------------------------------------------------
# 9. crafted payloads with a recomputed hash


def _crafted(tmp_path: Path, change) -> Path:
    src = tmp_path / "src"
    if not src.exists():
        train(_cfg("mix-mate", steps=300), src, env_module=ENVS)
    payload = ckpt_io.load_checkpoint(src)
    change(payload)
    out = tmp_path / "crafted" / f"{len(list(tmp_path.glob('crafted/*')))}.pt"
    out.parent.mkdir(exist_ok=True)
    out.write_bytes(ckpt_io.encode_checkpoint(payload))
    return out


def _swap(p: dict, a: str, b: str) -> None:
    p[a], p[b] = p[b], p[a]


@pytest.mark.parametrize(
    "change,match",
    [
        (lambda p: p.__setitem__("counters", []), "counters is a list"),
        (lambda p: p["counters"].__setitem__("global_step", "x"), "counters.global_step is 'x'"),
        (lambda p: p["counters"].__setitem__("global_step", -5), "counters.global_step is -5"),
        (lambda p: p["counters"].__setitem__("global_step", 350), "not updates x 50"),
        (lambda p: p["counters"].__setitem__("finished", 1), "counters.finished is a int"),
        (lambda p: p["counters"].pop("recent"), "counters lack 'recent'"),
        (lambda p: _swap(p, "agent", "optimiser"), "agent is not a mapping of parameter names to tensors"),
        (lambda p: _swap(p, "rollout", "rng"), "rng lacks"),
        (lambda p: p["config"].__setitem__("task", "fake-grid-3ag"), "env_spec names task 'fake-grid-2ag'"),
        (lambda p: p.__setitem__("mate", None), "lacks MATE weights"),
        (lambda p: p["env_spec"].__setitem__("n_agents", True), "env_spec.n_agents is True"),
        (lambda p: p["rollout"].__setitem__("obs", torch.zeros(3)), r"rollout.obs is \(3,\)"),
        (lambda p: p["config"]["maa2c"].__setitem__("lr", -1.0), "lr"),
        # found by the probes of round 2's closing rerun (tests/probes)
        (lambda p: p.__setitem__("surprise", {"a": 1}), "sections mate train does not write: surprise"),
        (lambda p: p["env"].__setitem__("train", p["env"]["train"][:1]), "env.train is 1 entries"),
        (lambda p: p["env"].__setitem__("train", "x"), "env.train is a str"),
        (lambda p: p["rng"].__setitem__("torch", torch.zeros(3, dtype=torch.uint8)), "rng.torch is not a torch random state"),
        (lambda p: p["rng"].__setitem__("torch", [1, 2]), "rng.torch is not a torch random state"),
        (lambda p: p["rng"].__setitem__("numpy", ("MT19937", [1, 2, 3], 0, 0, 0.0)), "rng.numpy is not a numpy random state"),
        (lambda p: p["rng"].__setitem__("python", (3, (1, 2), None)), "rng.python is not a python random state"),
        (lambda p: p["rollout"].__setitem__("embedding", {"emb": 5}), "rollout.embedding is not a mapping of names to tensors"),
        (lambda p: p["agent"][sorted(p["agent"])[0]].view(-1).__setitem__(0, float("nan")), "holds non-finite values"),
        (lambda p: p["mate"][sorted(p["mate"])[0]].view(-1).__setitem__(0, float("-inf")), "holds non-finite values"),
    ],
)
def test_crafted_checkpoints_with_a_valid_hash_are_refused(tmp_path, change, match):
    path = _crafted(tmp_path, change)
    with pytest.raises(TrainingError, match=match):
        ckpt_io.load_checkpoint(path)


def _float64_weight(p: dict) -> None:
    key = sorted(p["agent"])[0]
    p["agent"][key] = p["agent"][key].double()


def _embedding_reshaped(p: dict) -> None:
    emb = p["rollout"]["embedding"]
    key = sorted(emb)[0]
    emb[key] = torch.zeros(1)


def _wrong_moment_shapes(p: dict) -> None:
    for state in p["optimiser"]["state"].values():
        for k, v in list(state.items()):
            if v.dim() > 0:
                state[k] = torch.zeros(3)


@pytest.mark.parametrize(
    "change,match",
    [
        # moments of another shape reached the fused Adam kernel: SIGSEGV
        (_wrong_moment_shapes, r"exp_avg of parameter 0 is torch.float32 \(3,\)"),
        (lambda p: p["optimiser"].__setitem__("state", {0: {"step": "x", "exp_avg": 5}}), "not a mapping of names to tensors"),
        (lambda p: p["optimiser"].__setitem__("state", {10**6: {}}), "which no parameter group holds"),
        (lambda p: p["optimiser"]["param_groups"][0].__setitem__("params", [0, 1]), "parameter group 0 holds 2 parameters"),
        (lambda p: p["optimiser"].__setitem__("param_groups", []), "0 parameter groups"),
        (lambda p: p["mate_optimiser"].__setitem__("state", {0: {"step": torch.zeros(2), "exp_avg": torch.zeros(1)}}), "one number"),
        # load_state_dict casts silently: a float64 weight trained on as float32
        (_float64_weight, "is torch.float64, the network's torch.float32"),
        (_embedding_reshaped, "rollout.embedding does not fit its config"),
    ],
)
def test_a_crafted_state_is_refused_on_resume_and_the_run_is_untouched(tmp_path, change, match):
    cut = _checkpointed(tmp_path)
    payload = ckpt_io.load_checkpoint(cut)
    change(payload)
    (cut / "checkpoint.pt").write_bytes(ckpt_io.encode_checkpoint(payload))
    before = {p.name: p.read_bytes() for p in cut.iterdir() if p.is_file()}
    with pytest.raises(TrainingError, match=match):
        train(None, cut, resume=True, env_module=ENVS)
    assert {p.name: p.read_bytes() for p in cut.iterdir() if p.is_file()} == before


@pytest.mark.parametrize(
    "change,match",
    [
        (lambda p: p["agent"].__setitem__("surprise.weight", torch.zeros(2)), "do not fit the networks of its config: .*Unexpected key"),
        (lambda p: p["agent"].pop(sorted(p["agent"])[0]), "do not fit the networks of its config: .*Missing key"),
        (
            lambda p: p["mate"].__setitem__(sorted(p["mate"])[0], torch.zeros(7, 1)),
            "do not fit the networks of its config: .*size mismatch",
        ),
        (_float64_weight, "is torch.float64"),
        (_wrong_moment_shapes, "optimiser of its config: exp_avg of parameter 0"),
    ],
)
def test_export_refuses_weights_that_do_not_fit_the_networks(tmp_path, change, match):
    """mate export loaded them with a bare load_state_dict: a traceback."""
    from mate.errors import ExportError
    from mate.export.onnx import load_team

    path = _crafted(tmp_path, change)
    with pytest.raises(ExportError, match=match):
        load_team(path)


def test_a_checkpoint_that_is_a_link_is_refused_on_resume_before_any_training(tmp_path):
    """It was read through the link, trained on (the logs appended to) and then refused at the
    first save."""
    cut = _checkpointed(tmp_path)
    sound = tmp_path / "sound.pt"
    (cut / "checkpoint.pt").rename(sound)
    (cut / "checkpoint.pt").symlink_to(sound)
    before = _logs(cut)
    with pytest.raises(TrainingError, match="checkpoint.pt is a symbolic link"):
        train(None, cut, resume=True, env_module=ENVS)
    assert _logs(cut) == before
    assert (cut / "checkpoint.pt").is_symlink()


def test_a_checkpoint_of_other_task_sizes_is_refused_on_resume(tmp_path):
    """env_spec and config both renamed to a task of other sizes: the shapes give it away."""
    cut = _checkpointed(tmp_path, algorithm="maa2c")
    payload = ckpt_io.load_checkpoint(cut)
    payload["config"]["task"] = payload["env_spec"]["task"] = "fake-grid-3ag"
    (cut / "checkpoint.pt").write_bytes(ckpt_io.encode_checkpoint(payload))
    data = json.loads((cut / CONFIG_NAME).read_text())
    data["task"] = "fake-grid-3ag"
    (cut / CONFIG_NAME).write_text(json.dumps(data))
    with pytest.raises(TrainingError, match="other sizes than the registered one"):
        train(None, cut, resume=True, env_module=ENVS)


# ---------------------------------------------------------------------------------------------
# 10. the largest seed; 13. memory


def test_the_largest_seed_trains_and_evaluates(tmp_path):
    from mate.training.evaluation import eval_seed

    cfg = make_config("fake-grid-2ag", "maa2c", total_steps=100, seed=MAX_SEED, eval_episodes=2, tensorboard=False)
    result = train(cfg, tmp_path / "r", env_module=ENVS)
    assert result.final_eval and ckpt_io.load_checkpoint(tmp_path / "r")["counters"]["finished"]
    assert 0 <= eval_seed(MAX_SEED, 10**6) < 2**63 and eval_seed(12, 3) == 12 * 7919 + 3


def test_the_largest_seed_on_the_real_envs(tmp_path):
    import mate.envs as envs

    cfg = make_config("lbf-8x8-2p-2f", "maa2c", total_steps=100, seed=MAX_SEED, eval_episodes=2, probe_episodes=0, tensorboard=False)
    assert train(cfg, tmp_path / "r", env_module=envs).final_eval


def test_budgets_that_cannot_fit_in_memory_are_refused_before_anything_is_written(tmp_path):
    import mate.envs as envs

    cfg = make_config("lbf-8x8-2p-2f", "maa2c", total_steps=10**9, num_envs=65536, n_steps=10000, tensorboard=False)
    assert memory_estimate(cfg, 2, 75, 6) > MAX_TRAINING_MEMORY
    with pytest.raises(TrainingError, match=r"GiB .*lower --num-envs, --n-steps"):
        train(cfg, tmp_path / "r", env_module=envs)
    assert not (tmp_path / "r").exists()
    paper = make_config("rware-tiny-4ag", "mix-mate", total_steps=10**6)
    assert memory_estimate(paper, 4, 131, 5) < 64 << 20  # the paper's settings: tens of MB at most


def test_the_cli_refuses_an_oversized_budget_cleanly(tmp_path, capsys):
    from mate.cli import main

    code = main(
        ["train", "--task", "lbf-8x8-2p-2f", "--algorithm", "maa2c", "--num-envs", "65536", "--n-steps", "10000"]
        + ["--steps", "1000000000", "--run-dir", str(tmp_path / "r"), "--no-progress"]
    )
    assert code == 2
    assert "mate: error: this run would need about" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_a_large_damaged_checkpoint_is_refused_without_reading_it_into_memory(tmp_path):
    path = tmp_path / "big.pt"
    header = ckpt_io._MAGIC + str(ckpt_io.FORMAT_VERSION).encode() + b"\n" + b"sha256:" + b"0" * 64 + b"\n"
    with open(path, "wb") as f:
        f.write(header)
        f.truncate(len(header) + (256 << 20))  # sparse: 256 MiB of zeros
    tracemalloc.start()
    try:
        with pytest.raises(TrainingError, match="does not match its SHA-256"):
            ckpt_io.load_checkpoint(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20, peak


def test_reading_a_checkpoint_allocates_about_its_size(tmp_path):
    """read_checkpoint read with f.read(MAX_CHECKPOINT_BYTES + 1), which allocates 4 GiB up
    front: every resume failed under `ulimit -v 4G` (MemoryError traceback)."""
    train(_cfg("maa2c", steps=100), tmp_path / "r", env_module=ENVS)
    size = (tmp_path / "r" / "checkpoint.pt").stat().st_size
    tracemalloc.start()
    try:
        ckpt_io.read_checkpoint(tmp_path / "r")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 * size + (16 << 20), (peak, size)


def _sparse(path: Path, size: int) -> None:
    with open(path, "r+b") as f:
        f.truncate(size)


def test_a_config_json_over_the_cap_is_refused_on_resume_without_reading_it(tmp_path):
    from mate.files import MAX_CONFIG_BYTES

    cut = _checkpointed(tmp_path, algorithm="maa2c")
    _sparse(cut / CONFIG_NAME, MAX_CONFIG_BYTES + 1)
    tracemalloc.start()
    try:
        with pytest.raises(TrainingError, match="more than any run config of mate"):
            train(None, cut, resume=True, env_module=ENVS)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < MAX_CONFIG_BYTES, peak


@pytest.mark.parametrize("command", ["report", "curves"])
def test_report_and_curves_refuse_a_run_log_over_the_cap_before_reading_it(tmp_path, capsys, command):
    """A 2 GB sparse episodes.csv was read whole: 2 GB of memory, then a MemoryError traceback."""
    from mate.cli import main
    from mate.files import MAX_LOG_BYTES

    train(_cfg("maa2c", steps=100), tmp_path / "r", env_module=ENVS)
    _sparse(tmp_path / "r" / "episodes.csv", MAX_LOG_BYTES + 1)
    out = tmp_path / ("rep" if command == "report" else "c.csv")
    extra = ["--bootstrap-samples", "10"] if command == "report" else []
    assert main([command, str(tmp_path / "r"), "--out", str(out), *extra]) == 2
    assert "more than any run log of mate" in capsys.readouterr().err


def test_open_capped_refuses_what_is_not_a_small_regular_file(tmp_path):
    from mate.errors import MateIOError
    from mate.files import open_capped, read_text_capped

    (tmp_path / "ok").write_text("a,b\n")
    assert read_text_capped(tmp_path / "ok", 4, "log") == "a,b\n"
    with pytest.raises(MateIOError, match="is 4 bytes, more than any log"):
        read_text_capped(tmp_path / "ok", 3, "log")
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(MateIOError, match="not a regular file"):
        open_capped(tmp_path / "fifo", 10, "log")  # at once: opened without blocking
    with pytest.raises(FileNotFoundError):
        open_capped(tmp_path / "nope", 10, "log")


def test_a_sound_checkpoint_still_round_trips(tmp_path):
    train(_cfg("ind-mate", steps=300), tmp_path / "r", env_module=ENVS)
    payload = ckpt_io.load_checkpoint(tmp_path / "r")
    assert ckpt_io.check_payload(payload).algorithm == "ind-mate"
    shutil.copy(tmp_path / "r" / "checkpoint.pt", tmp_path / "copy.pt")
    assert ckpt_io.load_checkpoint(tmp_path / "copy.pt")["counters"] == payload["counters"]


def test_a_log_that_is_a_symlink_is_refused_and_its_target_untouched(tmp_path):
    cut = _checkpointed(tmp_path)
    target = tmp_path / "precious.csv"
    (cut / "episodes.csv").rename(target)
    (cut / "episodes.csv").symlink_to(target)
    before = target.read_bytes()
    with pytest.raises(TrainingError, match="episodes.csv.*regular file, not a link"):
        train(None, cut, resume=True, env_module=ENVS)
    assert target.read_bytes() == before
    # a folder that never checkpointed is cleared: the link is removed, its target left alone
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "episodes.csv").symlink_to(target)
    (fresh / CONFIG_NAME).write_text(_cfg("maa2c", steps=100).to_json())
    assert train(None, fresh, resume=True, env_module=ENVS).global_step == 100
    assert target.read_bytes() == before and not (fresh / "episodes.csv").is_symlink()


def test_a_run_folder_whose_path_is_not_utf8_is_refused_before_anything_is_written(tmp_path):
    """`--run-dir $'\\xff\\xfe'` trained to the end, then failed writing its final checkpoint
    (UnicodeEncodeError: the path goes into summary.json and the checkpoint)."""
    run = tmp_path / os.fsdecode(b"\xff\xfe")
    with pytest.raises(TrainingError, match="is not valid UTF-8 text"):
        train(_cfg("maa2c", steps=100), run, env_module=ENVS)
    assert not os.path.lexists(run)


def test_grid_and_table1_row_refuse_an_output_folder_that_is_not_utf8(tmp_path, capsys):
    """Every phase failed on its run folder and the grid exited 1 with no error line. (From the
    command line mate.cli.main refuses the argument before any command; the commands' own
    check is tested through mate.cli.app.main.)"""
    from mate.cli.app import main

    out = str(tmp_path / os.fsdecode(b"\xff"))
    row = "lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop"
    for cmd in (["grid", "--rows", row, "--methods", "scratch"], ["table1-row", "--row", row, "--method", "scratch"]):
        assert main([*cmd, "--out", out, "--train-steps", "1000", "--test-steps", "1000"]) == 2
        assert "output folder" in (err := capsys.readouterr().err) and "is not valid UTF-8 text" in err
    assert not os.path.lexists(out)


@pytest.mark.parametrize(
    "change,match",
    [
        (_float64_weight, "is torch.float64, the network's torch.float32"),
        (lambda p: p["agent"].__setitem__(sorted(p["agent"])[0], torch.zeros(7, 1)), "size mismatch"),
    ],
)
def test_a_fine_tune_source_whose_weights_do_not_fit_is_refused_before_the_run_folder_is_made(tmp_path, change, match):
    """Its weights were loaded after the run folder was made, which a refusal left behind."""
    source = _crafted(tmp_path, change)
    cfg = _cfg("mix-mate", steps=100, init_from=str(source))
    with pytest.raises(TrainingError, match=match):
        train(cfg, tmp_path / "ft", env_module=ENVS)
    assert not (tmp_path / "ft").exists()
