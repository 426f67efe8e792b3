"""The training loop: MAA2C with recurrent actors, centralised critics and optional MATE.

`train()` reads top to bottom: set up (run folder, envs, models, restored state), then until the
step budget is spent: collect a rollout → compute returns → update actors and critics → update
MATE → log → evaluate → checkpoint. The pieces it calls sit beside it: `RunState` (counters carried
across updates and checkpoints), `RolloutCollector` (`mate.algo.rollout`), `Evaluator`, `RunLog`.
The maths lives in `mate.algo` (`maa2c.a2c_loss`, `mate.mate_loss`). Behaviour that differs between
the paper and the released code is selected by `cfg.profile_settings` (docs/training.md).
"""

from __future__ import annotations

import json
import os
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mate import files
from mate.algo.maa2c import Maa2c
from mate.algo.mate import TaskEmbedding, make_mate, mate_valid
from mate.algo.rollout import RolloutCollector
from mate.config.train import TrainConfig
from mate.errors import NonFiniteLossError, TrainingError, TrainingInterrupted
from mate.training import checkpoint as ckpt_io
from mate.training.evaluation import Evaluator
from mate.training.resume import check_run_dir_text, checkpoint_payload, load_source, open_run_dir, read_source, restore
from mate.training.rundir import CONFIG_NAME, SOURCE_NAME, SUMMARY_NAME
from mate.training.signals import StopSignals
from mate.training.state import RunLog, RunState, TrainResult


def train(
    cfg: TrainConfig | None,
    run_dir: str | Path,
    *,
    resume: bool = False,
    total_steps: int | None = None,
    env_module: Any | None = None,
    progress: bool = False,
    repair_config: bool = False,
) -> TrainResult:
    """Train `cfg` into `run_dir`, or continue the run there with `resume=True`.

    Resuming takes the config from the folder's checkpoint (or, when the run was killed before
    its first checkpoint, from its config.json, starting afresh; `cfg` may then be None), with the
    step budget `total_steps` where given, else the larger of `cfg.total_steps` and the run's
    (`open_run_dir`). A finished run is left as
    it is and its result returned (`already_finished`)."""
    if cfg is None and not resume:
        raise TrainingError("train() needs a config unless it resumes a run folder")
    if cfg is not None and not resume:
        cfg.validate()
        source = preflight(cfg, env_module)  # before anything is written
    else:
        source = None
    run_dir = Path(run_dir)
    check_run_dir_text(run_dir)  # before the lock creates the folder
    if resume and not run_dir.is_dir():
        raise TrainingError(f"cannot resume {run_dir}: no such run folder")
    if resume and cfg is None and not any((run_dir / name).exists() for name in (ckpt_io.CHECKPOINT_NAME, CONFIG_NAME)):
        # checked before the lock, which would write into a folder that is no run of ours
        raise TrainingError(f"cannot resume {run_dir}: it holds neither a checkpoint nor a {CONFIG_NAME}, so it is no run folder")
    with files.RunLock(run_dir):
        cfg, saved = open_run_dir(cfg, run_dir, resume, total_steps, repair_config=repair_config)
        if saved is not None and saved["counters"]["finished"] and saved["counters"]["global_step"] >= cfg.total_steps:
            return TrainResult.finished(run_dir, saved)
        return _train(cfg, run_dir, saved, source, env_module, progress)


def _train(cfg: TrainConfig, run_dir: Path, saved: dict | None, source: dict | None, env_module: Any, progress: bool) -> TrainResult:
    # ---- set-up ------------------------------------------------------------------------------
    torch.set_num_threads(cfg.torch_threads)
    envs = _env_module(env_module)
    info = task_info(envs, cfg.task)
    check_memory(cfg, info)  # a resumed config too, before anything is allocated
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

    def save(finished: bool = False, summary: dict[str, Any] | None = None) -> None:
        state.finished = finished
        payload = checkpoint_payload(cfg, agent, mate, env, collector, state, log)
        if summary is not None:
            payload["summary"] = summary
        ckpt_io.save_checkpoint(run_dir / ckpt_io.CHECKPOINT_NAME, payload)
        if finished:  # the trained weights alone, before summary.json marks the run finished
            ckpt_io.save_checkpoint(run_dir / SOURCE_NAME, ckpt_io.source_payload(payload))
        state.last_save_time = time.monotonic()

    steps_per_update = cfg.maa2c.n_steps * cfg.maa2c.num_envs
    bar = _progress_bar(cfg, state) if progress else None
    stop = StopSignals()
    start_time, start_step = time.perf_counter(), state.global_step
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
                        f"{stop.signal} at step {state.global_step}: checkpoint saved in {run_dir}",
                        signum=stop.signum or 2,
                        run_dir=run_dir,
                    )
                if bar is not None:
                    bar.update(steps_per_update)
            # the final evaluation (unless the last periodic one was at this very step)
            final_eval = state.last_eval if state.last_eval_step == state.global_step else evaluator.run(agent, mate, state, log)
            result = TrainResult(
                run_dir=run_dir,
                global_step=state.global_step,
                updates=state.updates,
                episodes=state.episodes,
                wall_time=time.perf_counter() - start_time,
                steps_per_second=(state.global_step - start_step) / max(time.perf_counter() - start_time, 1e-9),
                recent_return=state.recent_return,
                final_eval=final_eval,
            )
            save(finished=True, summary=result.to_json())
            files.atomic_write_text(run_dir / SUMMARY_NAME, json.dumps(result.to_json(), indent=2) + "\n")
    except (FloatingPointError, NonFiniteLossError) as err:
        kept = run_dir / ckpt_io.CHECKPOINT_NAME
        raise NonFiniteLossError(
            f"training stopped at step {state.global_step}: {err}. The last good checkpoint ({kept if kept.exists() else 'none yet'}) was kept."
        ) from err
    finally:
        if bar is not None:
            bar.close()
        log.close()
    if stop.signal is not None:  # it came during the final evaluation, which finished the run anyway
        raise TrainingInterrupted(
            f"{stop.signal} during the final evaluation: the run had finished, its finished checkpoint and "
            f"{SUMMARY_NAME} are written in {run_dir}; nothing to resume",
            signum=stop.signum or 2,
            run_dir=run_dir,
            completed=True,
        )
    return result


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


def build_models(cfg: TrainConfig, n_agents: int, obs_dim: int, n_actions: int) -> tuple[Maa2c, TaskEmbedding | None]:
    if cfg.compile:  # before the optimisers: creating one makes torch fix its cache folder
        os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(compile_cache_dir()))
    mate = make_mate(cfg.algorithm, n_agents, obs_dim, n_actions, cfg.mate, cfg.profile_settings) if cfg.uses_mate else None
    agent = Maa2c(n_agents, obs_dim, n_actions, mate.emb_dim if mate is not None else 0, cfg.maa2c, cfg.profile_settings)
    return agent, mate


def compile_losses(agent: Maa2c, mate: TaskEmbedding | None) -> None:
    """Replace the agents' and MATE's loss methods by their `torch.compile`d versions (the same
    definitions; `update` calls whatever `loss` is; AOTAutograd compiles each loss's forward and
    backward). TorchInductor's cache goes to `compile_cache_dir()` unless TORCHINDUCTOR_CACHE_DIR
    names one (set by `build_models`, or here if torch has not fixed its folder yet), so a machine
    pays the C++ compilation once, not after every reboot."""
    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(compile_cache_dir()))
    agent.loss = torch.compile(agent.loss)  # type: ignore[method-assign]
    if mate is not None:
        mate.loss = torch.compile(mate.loss)  # type: ignore[method-assign]


def compile_cache_dir() -> Path:
    """`$XDG_CACHE_HOME/mate/torchinductor` (default `~/.cache/mate/torchinductor`): TorchInductor's
    on-disk cache of compiled kernels and graphs for `compile=True`, kept across reboots (torch's
    own default lives under /tmp)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mate" / "torchinductor"


MAX_TRAINING_MEMORY = 8 << 30
"""Largest estimated memory of a run's buffers and networks (8 GiB; `memory_estimate`): a larger
budget of envs × steps × widths is refused before anything is allocated. The paper's settings
need a few MB."""


def memory_estimate(cfg: TrainConfig, n_agents: int, obs_dim: int, n_actions: int) -> int:
    """Bytes a run of `cfg` allocates for its rollout buffer, the update's activations and
    gradients (counted as the forward of every network over the whole rollout, four floats per
    hidden unit for the GRU gates and their backward), the env buffers and the parameters with
    their Adam moments. An estimate, within a small factor: it exists to refuse budgets that
    cannot fit, not to plan a machine."""
    m, e, t, n, d, k = cfg.maa2c, cfg.maa2c.num_envs, cfg.maa2c.n_steps, n_agents, obs_dim, n_actions
    emb = 2 * cfg.mate.latent_dim if cfg.uses_mate else 0
    he = cfg.mate.encoder_hidden if cfg.uses_mate else 0
    rows = t * e * n
    floats = (2 * t + 1) * e * n * d + 2 * rows * emb + 2 * rows + rows * (m.actor_hidden + he)  # the buffer
    floats += rows * (8 * m.actor_hidden + 4 * m.critic_hidden + k) * 3  # activations, gradients
    if cfg.uses_mate:
        floats += rows * (8 * he + 2 * cfg.mate.decoder_hidden + n * (d + 1) + cfg.mate.mixer_hidden) * 3
    floats += 4 * (e + cfg.eval_episodes + cfg.probe_episodes) * n * d  # env buffers
    params = n * ((d + emb) * m.actor_hidden + 3 * 2 * m.actor_hidden**2 + m.actor_hidden * k)
    params += 2 * n * (n * (d + emb) * m.critic_hidden + m.critic_hidden**2 + m.critic_hidden)
    if cfg.uses_mate:
        params += n * ((d + k + 1) * he + 6 * he**2 + he * emb)
        params += (emb + d + k) * cfg.mate.decoder_hidden + cfg.mate.decoder_hidden**2 + cfg.mate.decoder_hidden * n * (d + 1)
    return 4 * (floats + 4 * params)


def check_memory(cfg: TrainConfig, info: Any) -> None:
    """Refuse a run whose `memory_estimate` exceeds `MAX_TRAINING_MEMORY`, naming what to lower."""
    need = memory_estimate(cfg, info.n_agents, info.obs_dim, info.n_actions)
    if need > MAX_TRAINING_MEMORY:
        m = cfg.maa2c
        raise TrainingError(
            f"this run would need about {need / 2**30:.1f} GiB for its buffers and networks "
            f"({m.num_envs} envs x {m.n_steps} steps x {info.n_agents} agents on {cfg.task}, actor width {m.actor_hidden}), "
            f"more than the {MAX_TRAINING_MEMORY >> 30} GiB a run may use; lower --num-envs, --n-steps or the layer widths"
        )


def preflight(cfg: TrainConfig, env_module: Any | None = None) -> dict[str, Any] | None:
    """The checks a fresh run can make before it writes anything: the task exists, its buffers
    fit in memory and a fine-tune source fits it. Returns the source's checkpoint (None without
    `init_from`)."""
    info = task_info(_env_module(env_module), cfg.task)
    check_memory(cfg, info)
    if not cfg.init_from:
        return None
    saved = read_source(cfg, cfg.init_from, {"n_agents": info.n_agents, "obs_dim": info.obs_dim, "n_actions": info.n_actions})
    # the source's weights (and optimiser state, per profile) loaded into throwaway networks: a
    # source they do not fit is refused here, not after the run folder was made (_train seeds
    # every generator before it builds the real ones, so this draws from nothing it uses)
    agent, mate = build_models(cfg, info.n_agents, info.obs_dim, info.n_actions)
    load_source(agent, mate, cfg, cfg.init_from, saved)
    return saved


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
