"""The training loop: MAA2C with recurrent actors, centralised critics and optional MATE.

`train()` reads top to bottom: set up (run folder, envs, models, restored state), then until the
step budget is spent: collect a rollout → compute returns → update actors and critics → update
MATE → log → evaluate → checkpoint. The pieces it calls sit beside it: `RunState` (counters carried
across updates and checkpoints), `RolloutCollector` (`mate.algo.rollout`), `Evaluator`, `RunLog`.
The maths lives in `mate.algo` (`maa2c.a2c_loss`, `mate.mate_loss`). Behaviour that differs between
the paper and the released code is selected by `cfg.profile_settings` (docs/training.md).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import random
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from mate import checkpoint as ckpt_io
from mate import rundir
from mate.algo.diagnostics import kl_diagnostics, variant_probe
from mate.algo.maa2c import Maa2c, NonFiniteLossError
from mate.algo.mate import TaskEmbedding, make_mate
from mate.algo.rollout import EmbeddingRollout, RolloutCollector
from mate.config import ProfileConfig, TrainConfig, TrainingError

LOG_FILES = ("episodes.csv", "eval.csv", "metrics.csv", "diagnostics.csv")
# what a run folder may hold; a folder with only these and no checkpoint is restarted cleanly
RUN_ARTEFACTS = {*LOG_FILES, "config.json", "summary.json", "tb", rundir.LOCK_NAME}


class TrainingInterrupted(TrainingError):
    """SIGINT or SIGTERM arrived; a checkpoint was written and the run can be resumed."""


def train(
    cfg: TrainConfig | None,
    run_dir: str | Path,
    *,
    resume: bool = False,
    total_steps: int | None = None,
    env_module: Any | None = None,
    progress: bool = False,
    _interrupt_at_step: int | None = None,
) -> TrainResult:
    """Train `cfg` into `run_dir`, or continue the run there with `resume=True`.

    Resuming takes the config from the folder's checkpoint (or, when the run was killed before
    its first checkpoint, from its config.json, starting afresh; `cfg` may then be None), with the
    step budget raised to `total_steps` or `cfg.total_steps` if larger. A finished run is left as
    it is and its result returned (`already_finished`)."""
    if cfg is None and not resume:
        raise TrainingError("train() needs a config unless it resumes a run folder")
    if cfg is not None and not resume:
        cfg.validate()
        source = preflight(cfg, env_module)  # before anything is written
    else:
        source = None
    run_dir = Path(run_dir)
    if resume and not run_dir.is_dir():
        raise TrainingError(f"cannot resume {run_dir}: no such run folder")
    with rundir.RunLock(run_dir):
        cfg, saved = open_run_dir(cfg, run_dir, resume, total_steps)
        if saved is not None and saved["counters"].get("finished") and saved["counters"]["global_step"] >= cfg.total_steps:
            return TrainResult.finished(run_dir)
        return _train(cfg, run_dir, saved, source, env_module, progress, _interrupt_at_step)


def _train(
    cfg: TrainConfig, run_dir: Path, saved: dict | None, source: dict | None, env_module: Any, progress: bool, interrupt_at: int | None
) -> TrainResult:
    # ---- set-up ------------------------------------------------------------------------------
    torch.set_num_threads(cfg.torch_threads)
    envs = _env_module(env_module)
    info = task_info(envs, cfg.task)
    seed_everything(cfg.seed)
    env = envs.VecEnv(cfg.task, cfg.maa2c.num_envs, seed=cfg.seed)
    agent, mate = build_models(cfg, env.n_agents, env.obs_dim, env.n_actions)
    if cfg.init_from and saved is None:
        load_source(agent, mate, cfg, cfg.init_from, source)
    elif mate is not None and cfg.mate.frozen:
        mate.freeze()
    if cfg.compile:
        compile_losses(agent, mate)
    collector = RolloutCollector(env, agent, mate, cfg.profile_settings, cfg.maa2c.n_steps, cfg.seed)
    evaluator = Evaluator(envs, cfg, info.n_variants)
    state = RunState.start(cfg)
    if saved is not None:
        restore(saved, agent, mate, env, collector, state)
    log = RunLog(run_dir, env.n_agents, cfg.tensorboard, record=saved["logs"] if saved else None)

    def save(finished: bool = False) -> None:
        state.finished = finished
        payload = checkpoint_payload(cfg, agent, mate, env, collector, state, log)
        ckpt_io.save_checkpoint(run_dir / ckpt_io.CHECKPOINT_NAME, payload)
        state.last_save_time = time.monotonic()

    steps_per_update = cfg.maa2c.n_steps * cfg.maa2c.num_envs
    bar = _progress_bar(cfg, state) if progress else None
    stop = StopSignals()
    start_time, start_step = time.perf_counter(), state.global_step
    final_eval: dict[str, float] = {}
    trains_mate = mate is not None and not mate.frozen
    try:
        with _denormals_flushed(cfg.flush_denormal), stop:
            # ---- the loop ----------------------------------------------------------------------
            while state.global_step + steps_per_update <= cfg.total_steps:
                batch = collector.collect(on_episode=lambda ep, steps: state.episode_done(ep, steps, log))
                state.global_step += steps_per_update
                returns = agent.returns(batch, collector.embed.bootstrap_embedding())
                rl_metrics = agent.update(batch, returns)
                mate_metrics = mate.update(batch, mate_valid(batch, cfg.profile_settings)) if trains_mate else {}  # type: ignore[union-attr]
                state.updates += 1

                if state.global_step >= state.next_log:
                    state.next_log += max(cfg.log_interval, 1)
                    log.metrics(state, rl_metrics, mate_metrics, start_step, start_time)
                if cfg.eval_interval and state.global_step >= state.next_eval:
                    state.next_eval += cfg.eval_interval
                    evaluator.run(agent, mate, state, log)
                if state.checkpoint_due(cfg):
                    save()
                if stop.signal is not None:
                    save()
                    raise TrainingInterrupted(
                        f"{stop.signal} at step {state.global_step}: checkpoint saved in {run_dir}; "
                        f"continue with `mate train --resume --run-dir {run_dir}`"
                    )
                if bar is not None:
                    bar.update(steps_per_update)
                if interrupt_at is not None and state.global_step >= interrupt_at:
                    raise KeyboardInterrupt("test interruption")  # a kill: no checkpoint
            # the final evaluation (unless the last periodic one was at this very step)
            final_eval = state.last_eval if state.last_eval_step == state.global_step else evaluator.run(agent, mate, state, log)
            save(finished=True)
    except (FloatingPointError, NonFiniteLossError) as err:
        kept = run_dir / ckpt_io.CHECKPOINT_NAME
        raise NonFiniteLossError(
            f"training stopped at step {state.global_step}: {err}. The last good checkpoint ({kept if kept.exists() else 'none yet'}) was kept."
        ) from err
    finally:
        if bar is not None:
            bar.close()
        log.close()
    wall = time.perf_counter() - start_time
    result = TrainResult(
        run_dir=run_dir,
        global_step=state.global_step,
        updates=state.updates,
        episodes=state.episodes,
        wall_time=wall,
        steps_per_second=(state.global_step - start_step) / max(wall, 1e-9),
        recent_return=float(np.mean(state.recent[-20:])) if state.recent else None,
        final_eval=final_eval,
    )
    rundir.atomic_write_text(run_dir / "summary.json", json.dumps(result.to_json(), indent=2) + "\n")
    return result


# ---------------------------------------------------------------------------------------------
# the pieces


def mate_valid(batch: Any, profile: ProfileConfig) -> torch.Tensor:
    """(T, E) bool: the transitions the MATE loss uses (episode ends dropped as released, or kept
    with `final_obs` as the decoder target)."""
    if profile.mate_terminal_transitions == "include":
        return torch.ones_like(batch.terminated)
    return batch.done.logical_not()


@dataclass
class RunState:
    """Counters carried from update to update and through checkpoints."""

    global_step: int = 0
    updates: int = 0
    episodes: int = 0
    eval_count: int = 0
    next_log: int = 0
    next_eval: int = 0
    next_save: int = 0
    recent: list[float] = field(default_factory=list)
    last_eval_step: int = -1
    last_eval: dict[str, float] = field(default_factory=dict)
    finished: bool = False
    last_save_time: float = field(default_factory=time.monotonic, metadata={"saved": False})

    @classmethod
    def start(cls, cfg: TrainConfig) -> RunState:
        return cls(next_log=cfg.log_interval, next_eval=cfg.eval_interval, next_save=cfg.save_interval)

    def episode_done(self, ep: dict, steps_into_rollout: int, log: RunLog) -> None:
        """Count and log an episode that ended `steps_into_rollout` env steps into the rollout
        being collected (`global_step` still counts up to the rollout's start)."""
        self.episodes += 1
        self.recent = (self.recent + [ep["return"]])[-100:]
        step = self.global_step + steps_into_rollout
        log.row("episodes.csv", [step, ep["env"], ep["variant"], ep["length"], ep["return"], *ep["agent_returns"]])

    def checkpoint_due(self, cfg: TrainConfig) -> bool:
        """Every `save_interval` steps and every `save_seconds` of wall time (0 disables either)."""
        due = False
        if cfg.save_interval and self.global_step >= self.next_save:
            self.next_save += cfg.save_interval
            due = True
        if cfg.save_seconds and time.monotonic() - self.last_save_time >= cfg.save_seconds:
            due = True
        return due

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.metadata.get("saved", True)}

    def load(self, counters: dict[str, Any]) -> None:
        for f in dataclasses.fields(self):
            if f.metadata.get("saved", True) and f.name in counters:
                setattr(self, f.name, counters[f.name])
        self.recent = list(self.recent)
        self.last_eval = dict(self.last_eval)


class Evaluator:
    """Evaluation on env instances of its own (stochastic and greedy policies), plus the linear
    variant probe of the task embeddings on tasks with several variants."""

    def __init__(self, envs: Any, cfg: TrainConfig, n_variants: int):
        self.cfg = cfg
        self.env = envs.VecEnv(cfg.task, cfg.eval_episodes, seed=cfg.seed + 1_000_003) if cfg.eval_episodes > 0 else None
        probe = cfg.uses_mate and n_variants > 1 and cfg.probe_episodes > 1
        self.probe_env = envs.VecEnv(cfg.task, cfg.probe_episodes, seed=cfg.seed + 2_000_003) if probe else None
        self.n_variants = n_variants

    def run(self, agent: Maa2c, mate: TaskEmbedding | None, state: RunState, log: RunLog) -> dict[str, float]:
        """Evaluate now; rows go to eval.csv (and diagnostics.csv); returns the mean returns."""
        out: dict[str, float] = {}
        seed = self.cfg.seed * 7919 + state.eval_count
        if self.env is not None:
            for mode, greedy in (("stochastic", False), ("greedy", True)):
                eps = evaluate(agent, mate, self.env, self.cfg.profile_settings, greedy=greedy, seed=seed)
                rets = np.array([ep["return"] for ep in eps], dtype=np.float64)
                lens = np.array([ep["length"] for ep in eps], dtype=np.float64)
                mean = float(rets.mean()) if len(rets) else float("nan")
                std, mean_len = (float(rets.std()), float(lens.mean())) if len(rets) else (float("nan"), float("nan"))
                log.row("eval.csv", [state.global_step, mode, len(eps), mean, std, mean_len, ";".join(f"{r:.6g}" for r in rets)])
                log.scalar(f"eval/{mode}_return", mean, state.global_step)
                out[mode] = mean
        if self.probe_env is not None and mate is not None:
            recorded: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
            evaluate(agent, mate, self.probe_env, self.cfg.profile_settings, greedy=False, seed=seed, record=recorded)
            emb = np.concatenate([r[0] for r in recorded])  # (S, N, 2d)
            variants, episode = np.concatenate([r[1] for r in recorded]), np.concatenate([r[2] for r in recorded])
            accs = []
            for i in range(emb.shape[1]):
                res = variant_probe(emb[:, i], variants, episode, self.n_variants)
                if res:
                    accs.append(res["accuracy"])
                    log.diagnostic(state.global_step, f"probe/accuracy_agent_{i}", res["accuracy"])
                    chance = res["chance"]
            if accs:
                log.diagnostic(state.global_step, "probe/accuracy", float(np.mean(accs)))
                log.diagnostic(state.global_step, "probe/chance", chance)
        state.eval_count += 1
        state.last_eval_step, state.last_eval = state.global_step, out
        return out


@torch.inference_mode()
def evaluate(
    agent: Maa2c,
    mate: TaskEmbedding | None,
    env: Any,
    profile: ProfileConfig,
    *,
    greedy: bool,
    seed: int,
    record: list | None = None,
) -> list[dict]:
    """Exactly `env.num_envs` episodes, the first one of each env instance.

    The env is reset with `seed` and actions are sampled from a generator seeded with `seed`, so
    evaluation neither reads nor advances the training RNG streams. `record`: a list that receives,
    per step, the embeddings  # (E', N, 2d) acted on by the envs still in their first episode,
    with those episodes' variants and env indices.
    """
    gen = torch.Generator().manual_seed(seed)
    e = env.num_envs
    obs = torch.from_numpy(np.array(env.reset(seed=seed), dtype=np.float32))
    env.pop_episodes()
    hidden = agent.initial_hidden(e)
    embed = EmbeddingRollout(mate, e, agent.n_agents, agent.obs_dim, profile, evaluation=True)
    finished: dict[int, dict] = {}
    running = np.ones(e, dtype=bool)
    for step in range(10 * env.episode_limit + 10):
        emb, _ = embed.before_act(obs, step)
        if record is not None:
            record.append((emb[running].numpy().copy(), np.asarray(env.variant_indices())[running], np.nonzero(running)[0]))
        actions, hidden = agent.act(obs, emb, hidden, greedy=greedy, generator=gen)
        next_obs, rewards, term, trunc = env.step(actions.numpy())
        done = torch.from_numpy(np.logical_or(term, trunc))
        embed.after_step(obs, actions, torch.from_numpy(np.array(rewards, dtype=np.float32)), done)
        obs = torch.from_numpy(np.array(next_obs, dtype=np.float32))
        hidden = hidden.masked_fill(done[None, :, None], 0.0)
        for ep in env.pop_episodes():
            finished.setdefault(ep["env"], ep)
            running[ep["env"]] = False
        if len(finished) == e:
            break
    return [finished[i] for i in sorted(finished)]


class RunLog:
    """CSV logs of a run folder plus TensorBoard. Files are appended; on resume they are checked
    against the checkpoint's record of them (sizes and hashes) and cut back to the recorded sizes,
    so that a resumed run's logs equal an uninterrupted one's."""

    HEADERS = {
        "eval.csv": ["step", "mode", "episodes", "mean_return", "std_return", "mean_length", "returns"],
        "metrics.csv": ["step", "update", "key", "value"],
        "diagnostics.csv": ["step", "key", "value"],
    }

    def __init__(self, run_dir: Path, n_agents: int, tensorboard: bool, record: dict | None = None):
        self.run_dir = run_dir
        headers = {"episodes.csv": ["step", "env", "variant", "length", "return"] + [f"return_agent_{i}" for i in range(n_agents)]}
        headers.update(self.HEADERS)
        if record is not None:  # a mismatch is an error naming the file; rows after the checkpoint are cut
            rundir.check_logs(run_dir, record, LOG_FILES)
            rundir.truncate_logs(run_dir, record, LOG_FILES)
        self.files = {}
        for name in LOG_FILES:
            path = run_dir / name
            fresh = not path.exists() or path.stat().st_size == 0
            self.files[name] = open(path, "a", newline="")
            if fresh:
                csv.writer(self.files[name]).writerow(headers[name])
        self.writer = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.writer = SummaryWriter(str(run_dir / "tb"))
            except Exception:  # tensorboard not installed: the CSV logs are still written
                self.writer = None

    def row(self, name: str, values: list[Any]) -> None:
        csv.writer(self.files[name]).writerow(values)

    def scalar(self, key: str, value: float, step: int) -> None:
        if self.writer is not None:
            self.writer.add_scalar(key, value, step)

    def diagnostic(self, step: int, key: str, value: float) -> None:
        self.row("diagnostics.csv", [step, key, repr(value)])
        self.scalar(key, value, step)

    def metrics(
        self, state: RunState, rl: dict[str, torch.Tensor], mate: dict[str, torch.Tensor], start_step: int, start_time: float
    ) -> None:
        """The losses of the last update (per agent for MAA2C), the MATE losses and the
        embedding diagnostics."""
        step = state.global_step
        values: dict[str, float] = {"loss": rl["loss"].item()}
        for key in ("actor_loss", "value_loss", "entropy"):
            for i, v in enumerate(rl[key].tolist()):
                values[f"agent_{i}/{key}"] = v
        values.update({k: v.item() for k, v in mate.items() if v.dim() == 0})
        for key, value in values.items():
            self.row("metrics.csv", [step, state.updates, key, repr(value)])
            self.scalar(f"train/{key}", value, step)
        for key, value in kl_diagnostics(mate).items():
            self.diagnostic(step, key, value)
        if state.recent:
            self.scalar("train/episode_return", float(np.mean(state.recent[-10:])), step)
        self.scalar("perf/steps_per_second", (step - start_step) / max(time.perf_counter() - start_time, 1e-9), step)

    def record(self) -> dict[str, Any]:
        for f in self.files.values():
            f.flush()
        return rundir.log_record(self.run_dir, LOG_FILES)

    def close(self) -> None:
        for f in self.files.values():
            f.close()
        if self.writer is not None:
            self.writer.close()


@dataclass
class TrainResult:
    """What `train()` returns: the run folder and summary figures."""

    run_dir: Path
    global_step: int
    updates: int
    episodes: int
    wall_time: float
    steps_per_second: float
    recent_return: float | None
    final_eval: dict[str, float] = field(default_factory=dict)
    already_finished: bool = False

    def to_json(self) -> dict[str, Any]:
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(self).items() if k != "already_finished"}

    @classmethod
    def finished(cls, run_dir: Path) -> TrainResult:
        """The result of a run that had already finished (read from its summary.json)."""
        path = run_dir / "summary.json"
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise TrainingError(
                f"{run_dir} holds a finished checkpoint but no readable summary.json ({err}); remove the folder to rerun"
            ) from err
        fields = {f.name for f in dataclasses.fields(cls)}
        data = {k: v for k, v in data.items() if k in fields}
        data["run_dir"] = run_dir
        return cls(**data, already_finished=True)


# ---------------------------------------------------------------------------------------------
# run folders, checkpoints, set-up helpers


def open_run_dir(cfg: TrainConfig | None, run_dir: Path, resume: bool, total_steps: int | None = None) -> tuple[TrainConfig, dict | None]:
    """The config to run and the checkpoint to continue from (None: a fresh run); see `train`.

    A folder whose checkpoint is missing (a run killed before its first checkpoint) but that
    holds only run artefacts is cleared and started afresh; a non-empty folder is refused unless
    resuming. Stale temporary files of killed writes are removed."""
    ckpt_path = run_dir / ckpt_io.CHECKPOINT_NAME
    if run_dir.exists():
        rundir.clean_stale_temps(run_dir)
    budget = max(total_steps or 0, cfg.total_steps if cfg is not None else 0)
    if ckpt_path.exists():
        if not resume:
            raise TrainingError(f"run folder {run_dir} already holds a checkpoint; pass --resume to continue it or choose another folder")
        saved = ckpt_io.load_checkpoint(ckpt_path)
        cfg = _config_from(saved["config"], ckpt_path)
        cfg.total_steps = max(budget, cfg.total_steps)
        cfg.validate()
        return cfg, saved
    if resume and (run_dir / "config.json").exists():
        try:
            data = json.loads((run_dir / "config.json").read_text())
        except (OSError, ValueError) as err:
            raise TrainingError(f"cannot resume {run_dir}: no checkpoint yet and its config.json is unreadable ({err})") from err
        cfg = _config_from(data, run_dir / "config.json")
        cfg.total_steps = max(budget, cfg.total_steps)
    if cfg is None:
        raise TrainingError(f"cannot resume {run_dir}: it holds neither a checkpoint nor a config.json")
    cfg.validate()
    if run_dir.exists() and any(run_dir.iterdir()):
        if not resume and (run_dir / "config.json").exists():
            raise TrainingError(f"run folder {run_dir} already holds a run; pass --resume to continue it or choose another folder")
        foreign = sorted(p.name for p in run_dir.iterdir() if p.name not in RUN_ARTEFACTS)
        if foreign:
            raise TrainingError(
                f"run folder {run_dir} is not empty and holds no checkpoint ({', '.join(foreign[:5])}); choose another folder"
            )
        for p in run_dir.iterdir():  # an interrupted run that never checkpointed: start again
            if p.name != rundir.LOCK_NAME:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    rundir.atomic_write_text(run_dir / "config.json", cfg.to_json() + "\n")
    return cfg, None


def _config_from(data: Any, source: Path) -> TrainConfig:
    try:
        return TrainConfig.from_dict(data)
    except (TypeError, ValueError, KeyError, AttributeError) as err:
        raise TrainingError(f"{source} holds a config this version cannot read ({err})") from err


def checkpoint_payload(cfg, agent: Maa2c, mate, env, collector: RolloutCollector, state: RunState, log: RunLog) -> dict[str, Any]:
    return {
        "config": cfg.to_dict(),
        "env_spec": {"task": cfg.task, "n_agents": agent.n_agents, "obs_dim": agent.obs_dim, "n_actions": agent.n_actions},
        "agent": agent.state_dict(),
        "optimiser": agent.optimiser.state_dict(),
        "mate": mate.state_dict() if mate is not None else None,
        "mate_optimiser": mate.optimiser.state_dict() if mate is not None and mate.optimiser is not None and not mate.frozen else None,
        "mate_frozen": bool(mate is not None and mate.frozen),
        "rng": rng_states(),
        "env": {"train": env.get_state(), "rng": env.rng_state()},
        "rollout": collector.state_dict(),
        "counters": state.to_dict(),
        "logs": log.record(),
    }


def restore(saved: dict, agent: Maa2c, mate: TaskEmbedding | None, env: Any, collector: RolloutCollector, state: RunState) -> None:
    """Continue exactly where the checkpoint left off."""
    _load_state(agent, saved["agent"], "the agent")
    agent.optimiser.load_state_dict(saved["optimiser"])
    if mate is not None:
        _load_state(mate, saved["mate"], "MATE")
        if saved["mate_frozen"]:
            mate.freeze()
        elif saved["mate_optimiser"] is not None:
            assert mate.optimiser is not None
            mate.optimiser.load_state_dict(saved["mate_optimiser"])
    env.set_state(saved["env"]["train"])
    env.set_rng_state(saved["env"]["rng"])
    collector.load_state_dict(saved["rollout"])
    state.load(saved["counters"])
    set_rng_states(saved["rng"])


def _load_state(module: torch.nn.Module, state: dict[str, torch.Tensor], what: str) -> None:
    try:
        module.load_state_dict(state)
    except RuntimeError as err:
        raise TrainingError(
            f"the checkpoint's parameters of {what} do not fit this version's networks (they changed in checkpoint format "
            f"{ckpt_io.FORMAT_VERSION}): {str(err).splitlines()[0]}"
        ) from err


def _env_module(env_module: Any | None) -> Any:
    if env_module is not None:
        return env_module
    import mate.envs as me

    return me


def task_info(env_module: Any, task: str) -> Any:
    tasks = {t.id: t for t in env_module.list_tasks()}
    if task not in tasks:
        raise TrainingError(f"unknown task {task!r}; valid tasks: {', '.join(sorted(tasks))}")
    return tasks[task]


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_states() -> dict[str, Any]:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def set_rng_states(states: dict[str, Any]) -> None:
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])
    random.setstate(states["python"])


def build_models(cfg: TrainConfig, n_agents: int, obs_dim: int, n_actions: int) -> tuple[Maa2c, TaskEmbedding | None]:
    mate = make_mate(cfg.algorithm, n_agents, obs_dim, n_actions, cfg.mate, cfg.profile_settings) if cfg.uses_mate else None
    agent = Maa2c(n_agents, obs_dim, n_actions, mate.emb_dim if mate is not None else 0, cfg.maa2c, cfg.profile_settings)
    return agent, mate


def compile_losses(agent: Maa2c, mate: TaskEmbedding | None) -> None:
    """Replace the agents' and MATE's loss methods by their `torch.compile`d versions (the same
    definitions; `update` calls whatever `loss` is)."""
    agent.loss = torch.compile(agent.loss)  # type: ignore[method-assign]
    if mate is not None:
        mate.loss = torch.compile(mate.loss)  # type: ignore[method-assign]


def preflight(cfg: TrainConfig, env_module: Any | None = None) -> dict[str, Any] | None:
    """The checks a fresh run can make before it writes anything: the task exists and a
    fine-tune source fits it. Returns the source's checkpoint (None without `init_from`)."""
    info = task_info(_env_module(env_module), cfg.task)
    if not cfg.init_from:
        return None
    return read_source(cfg, cfg.init_from, {"n_agents": info.n_agents, "obs_dim": info.obs_dim, "n_actions": info.n_actions})


def read_source(cfg: TrainConfig, source: str, mine: dict[str, int]) -> dict[str, Any]:
    """The checkpoint of a fine-tune source, checked against this run's sizes and algorithm."""
    saved = ckpt_io.load_checkpoint(source)
    src_cfg, spec = saved["config"], saved["env_spec"]
    if any(spec[k] != v for k, v in mine.items()):
        raise TrainingError(
            f"fine-tune source {source} was trained on {src_cfg['task']} with {spec}, which does not fit {cfg.task} with {mine}"
        )
    if src_cfg["algorithm"] != cfg.algorithm:
        raise TrainingError(
            f"fine-tune source {source} used algorithm {src_cfg['algorithm']!r}, this run uses {cfg.algorithm!r}; "
            "a fine-tune must keep the algorithm (MATE variant) of its source"
        )
    if cfg.uses_mate and src_cfg["mate"]["latent_dim"] != cfg.mate.latent_dim:
        raise TrainingError(f"fine-tune source latent_dim {src_cfg['mate']['latent_dim']} != {cfg.mate.latent_dim}")
    return saved


def load_source(agent: Maa2c, mate: TaskEmbedding | None, cfg: TrainConfig, source: str, saved: dict[str, Any] | None = None) -> None:
    """Fine-tuning: load actors and critics (targets, optimiser per profile) and, for MATE, the
    encoders, decoder and mixer, which are then frozen when `cfg.mate.frozen`. `saved`: the
    source's checkpoint as `preflight` already read and checked it (else it is read here)."""
    if saved is None:
        saved = read_source(cfg, source, {"n_agents": agent.n_agents, "obs_dim": agent.obs_dim, "n_actions": agent.n_actions})
    state = saved["agent"]
    _load_state(agent.actors, _prefixed(state, "actors."), "the actors")
    _load_state(agent.critics, _prefixed(state, "critics."), "the critics")
    if cfg.profile_settings.finetune_load_targets:
        agent.target_critics.load_state_dict(_prefixed(state, "target_critics."))
    if cfg.profile_settings.finetune_load_optimiser:
        agent.optimiser.load_state_dict(saved["optimiser"])
        for group in agent.optimiser.param_groups:  # keep the configured lr and eps
            group["lr"], group["eps"] = cfg.maa2c.lr, cfg.profile_settings.adam_eps
    if mate is not None:
        _load_state(mate, saved["mate"], "MATE")
        if cfg.mate.frozen:
            mate.freeze()


def _prefixed(state: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}


_Signals = TypeVar("_Signals", bound="StopSignals")


class StopSignals:
    """While active (main thread only), SIGINT and SIGTERM are recorded instead of raising, so
    the loop can finish its update, checkpoint and stop cleanly; a second signal stops at once
    (KeyboardInterrupt, unless `second_signal_stops` is off). `first` is called on the first one
    (the grid forwards it to its workers)."""

    second_signal_stops = True
    """A second signal raises KeyboardInterrupt (an impatient user); `mate grid` workers turn this
    off, where a second signal never comes from a user and must not cut a checkpoint short."""

    def __init__(self) -> None:
        self.signal: str | None = None
        """Name of the first signal (SIGINT, SIGTERM), None while none came."""
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signal is not None:
            if self.second_signal_stops:
                raise KeyboardInterrupt
            return
        self.signum, self.signal = signum, signal.Signals(signum).name
        self.first(signum)

    def first(self, signum: int) -> None:
        """Hook run on the first signal, inside the handler."""

    def __enter__(self: _Signals) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


class _denormals_flushed:
    """Flush denormal floats to zero while training: Adam moments of rarely-active inputs decay
    into the denormal range, where every op on them is many times slower."""

    def __init__(self, on: bool):
        self.on = on

    def __enter__(self) -> None:
        if self.on:
            torch.set_flush_denormal(True)

    def __exit__(self, *exc: Any) -> None:
        if self.on:
            torch.set_flush_denormal(False)


def _progress_bar(cfg: TrainConfig, state: RunState) -> Any:
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=cfg.total_steps, initial=state.global_step, unit="step", dynamic_ncols=True)
