"""Resuming and fine-tuning: a run folder opened for a new or resumed run, the checkpoint
payload and its restoration (models, optimisers, envs, random streams, counters), and loading a
source run's weights for fine-tuning.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mate import files
from mate.algo.maa2c import Maa2c
from mate.algo.mate import TaskEmbedding
from mate.algo.rollout import RolloutCollector
from mate.config.train import TrainConfig
from mate.errors import TrainingError
from mate.training import checkpoint as ckpt_io
from mate.training.rundir import CONFIG_NAME, SOURCE_NAME, SUMMARY_NAME, clear_unstarted
from mate.training.state import RunLog, RunState


def check_run_dir_text(run_dir: str | Path, what: str = "run folder") -> None:
    """A run folder's path must be UTF-8 text: it goes into summary.json and the checkpoint (UTF-8
    JSON). A non-UTF-8 path trained to the end, then failed writing its final checkpoint with a
    UnicodeEncodeError traceback. `what`: the folder's name in the message (the output folder of
    a grid or Table-1 row, whose run folders lie inside it)."""
    try:
        str(run_dir).encode("utf-8")
    except UnicodeEncodeError:
        raise TrainingError(
            f"{what} {str(run_dir)!r} is not valid UTF-8 text; mate records the run folder in summary.json and the "
            "checkpoint, so choose a path of UTF-8 characters"
        ) from None


def open_run_dir(
    cfg: TrainConfig | None, run_dir: Path, resume: bool, total_steps: int | None = None, *, repair_config: bool = False
) -> tuple[TrainConfig, dict | None]:
    """The config to run and the checkpoint to continue from (None: a fresh run); see `train`.

    The step budget is `total_steps` where given (a checkpointed run must not be past it), else
    the larger of `cfg`'s and the folder's. A folder whose checkpoint is missing (a run killed
    before its first checkpoint) but that holds only run artefacts is cleared and started
    afresh; a non-empty folder is refused unless resuming. On resume, config.json must say what
    the checkpoint's config says (the step budget aside), like the logs; `repair_config` rewrites
    it from the checkpoint first. Stale temporary files
    of killed writes are removed."""
    ckpt_path = run_dir / ckpt_io.CHECKPOINT_NAME
    if run_dir.exists():
        files.clean_stale_temps(run_dir)
    if ckpt_path.is_symlink():
        raise TrainingError(
            f"{ckpt_path} is a symbolic link; a run's checkpoint must be a regular file of its folder, which mate train replaces "
            "at every save (replace the link with a copy of its target to continue this run)"
        )
    if ckpt_path.exists():
        if not resume:
            raise TrainingError(f"run folder {run_dir} already holds a checkpoint; pass --resume to continue it or choose another folder")
        saved = ckpt_io.load_checkpoint(ckpt_path)
        cfg_saved = _config_from(saved["config"], ckpt_path)
        if repair_config:
            files.atomic_write_text(run_dir / CONFIG_NAME, cfg_saved.to_json() + "\n")
        file_budget = check_config_file(run_dir, saved["config"])
        step, finished = saved["counters"]["global_step"], saved["counters"]["finished"]
        if total_steps is not None:
            if total_steps < step and not finished:
                raise TrainingError(
                    f"cannot resume {run_dir} with a budget of {total_steps} steps: its checkpoint is at step {step}; "
                    f"pass --steps {step} or more"
                )
            budget = total_steps
        else:
            budget = max(cfg.total_steps if cfg is not None else 0, cfg_saved.total_steps, file_budget)
        if budget != cfg_saved.total_steps and budget > step:
            cfg_saved.total_steps = budget
            cfg_saved.validate()
            files.atomic_write_text(run_dir / CONFIG_NAME, cfg_saved.to_json() + "\n")
        return cfg_saved, saved
    if (run_dir / SUMMARY_NAME).exists() and (run_dir / SOURCE_NAME).exists():
        # a finished run's record without its checkpoint (a grid restored it from --on-record):
        # clearing it as a run killed before its first checkpoint would lose its weights
        raise TrainingError(
            f"{run_dir} holds a finished run's {SOURCE_NAME} and {SUMMARY_NAME} but no checkpoint (a record restored from "
            "--on-record, or a copy of one): it can be fine-tuned from, not continued; remove the folder to run it again"
        )
    if resume and (run_dir / CONFIG_NAME).exists():
        try:
            data = json.loads(files.read_text_capped(run_dir / CONFIG_NAME, files.MAX_CONFIG_BYTES, "run config"))
        except (OSError, ValueError) as err:
            raise TrainingError(f"cannot resume {run_dir}: no checkpoint yet and its config.json is unreadable ({err})") from err
        asked = total_steps if total_steps is not None else (cfg.total_steps if cfg is not None else None)
        cfg = _config_from(data, run_dir / CONFIG_NAME)
        if asked is not None:
            cfg.total_steps = asked
    if cfg is None:
        raise TrainingError(f"cannot resume {run_dir}: it holds neither a checkpoint nor a config.json")
    cfg.validate()
    if run_dir.exists() and any(run_dir.iterdir()):
        if not resume and (run_dir / CONFIG_NAME).exists():
            raise TrainingError(f"run folder {run_dir} already holds a run; pass --resume to continue it or choose another folder")
        clear_unstarted(run_dir, fix="it is not empty and holds no checkpoint; choose another folder")  # start again
    run_dir.mkdir(parents=True, exist_ok=True)
    files.atomic_write_text(run_dir / CONFIG_NAME, cfg.to_json() + "\n")
    return cfg, None


def check_config_file(run_dir: Path, saved_config: dict[str, Any]) -> int:
    """config.json of a checkpointed run must hold the checkpoint's config (the step budget may
    differ: a resume that raised it rewrites config.json before its next checkpoint); returns
    config.json's step budget. A missing,
    unreadable or edited config.json is an error naming the first setting that differs; the
    checkpoint's config is the one a resume would use."""
    path = run_dir / CONFIG_NAME
    fix = f"restore it, or rewrite it from the checkpoint with `mate train --resume {run_dir} --repair-config`"
    try:
        data = json.loads(files.read_text_capped(path, files.MAX_CONFIG_BYTES, "run config"))
    except FileNotFoundError:
        raise TrainingError(f"cannot resume {run_dir}: its {CONFIG_NAME} is missing; {fix}") from None
    except (OSError, ValueError) as err:
        raise TrainingError(f"cannot resume {run_dir}: its {CONFIG_NAME} is unreadable ({err}); {fix}") from None
    want = json.loads(json.dumps(saved_config))
    if not isinstance(data, dict):
        raise TrainingError(f"cannot resume {run_dir}: its {CONFIG_NAME} is not a config (a JSON {type(data).__name__}); {fix}")
    for key in sorted(set(want) | set(data)):
        if key != "total_steps" and data.get(key, "<missing>") != want.get(key, "<missing>"):
            raise TrainingError(
                f"cannot resume {run_dir}: its {CONFIG_NAME} differs from its checkpoint's config at {key!r} "
                f"({data.get(key, '<missing>')!r} there, {want.get(key, '<missing>')!r} in the checkpoint); {fix}"
            )
    budget = data.get("total_steps")
    if not isinstance(budget, int) or isinstance(budget, bool) or budget < 0:
        raise TrainingError(f"cannot resume {run_dir}: its {CONFIG_NAME} holds no valid total_steps ({budget!r}); {fix}")
    return budget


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


def check_env_spec(spec: dict[str, Any], task: str, have: dict[str, int], what: str) -> None:
    """The checkpoint's env spec fits the task as registered now (agents, observation and action sizes)."""
    differ = {k: (spec[k], v) for k, v in have.items() if spec[k] != v}
    if differ:
        details = ", ".join(f"{k} {a} in the checkpoint, {b} now" for k, (a, b) in differ.items())
        raise TrainingError(f"{what} was written for a task {task!r} of other sizes than the registered one ({details})")


def restore(saved: dict, agent: Maa2c, mate: TaskEmbedding | None, env: Any, collector: RolloutCollector, state: RunState) -> None:
    """Continue exactly where the checkpoint left off."""
    check_env_spec(
        saved["env_spec"],
        saved["config"]["task"],
        {"n_agents": agent.n_agents, "obs_dim": agent.obs_dim, "n_actions": agent.n_actions},
        "the checkpoint",
    )
    _load_state(agent, saved["agent"], "the agent")
    load_optimiser(agent.optimiser, saved["optimiser"], "the checkpoint's optimiser")
    if mate is not None:
        _load_state(mate, saved["mate"], "MATE")
        if saved["mate_frozen"]:
            mate.freeze()
        elif saved["mate_optimiser"] is not None:
            assert mate.optimiser is not None
            load_optimiser(mate.optimiser, saved["mate_optimiser"], "the checkpoint's MATE optimiser")
    env.set_state(saved["env"]["train"])
    env.set_rng_state(saved["env"]["rng"])
    live_emb, saved_emb = collector.state_dict()["embedding"], saved["rollout"]["embedding"]
    if {k: (v.shape, v.dtype) for k, v in live_emb.items()} != {k: (v.shape, v.dtype) for k, v in saved_emb.items()}:
        raise TrainingError(
            "the checkpoint's rollout.embedding does not fit its config: "
            f"{ {k: tuple(v.shape) for k, v in saved_emb.items()} }, expected { {k: tuple(v.shape) for k, v in live_emb.items()} }"
        )
    collector.load_state_dict(saved["rollout"])
    state.load(saved["counters"])
    set_rng_states(saved["rng"])


def load_optimiser(optimiser: torch.optim.Optimizer, saved: dict[str, Any], what: str) -> None:
    """`optimiser.load_state_dict(saved)` once `check_optimiser_state` passed."""
    check_optimiser_state(optimiser, saved, what)
    try:
        optimiser.load_state_dict(saved)
    except (ValueError, TypeError, KeyError, RuntimeError) as err:
        raise TrainingError(
            f"{what} does not fit the optimiser of its config: {str(err).splitlines()[0] if str(err) else type(err).__name__}"
        ) from None


def check_optimiser_state(optimiser: torch.optim.Optimizer, saved: Any, what: str, error: type[TrainingError] = TrainingError) -> None:
    """`saved` fits `optimiser`: the same parameter groups of the same sizes, every state entry a
    tensor, its moments of its parameter's shape and dtype, its step one number. torch checks
    the group sizes only; a moment of another shape reaches the fused Adam kernel, which reads
    out of bounds (SIGSEGV)."""

    def bad(why: str) -> TrainingError:
        return error(f"{what} does not fit the optimiser of its config: {why}")

    groups = saved.get("param_groups") if isinstance(saved, dict) else None
    state = saved.get("state") if isinstance(saved, dict) else None
    if not isinstance(groups, list) or not isinstance(state, dict):
        raise bad("it is not an optimiser state (state, param_groups)")
    if len(groups) != len(optimiser.param_groups):
        raise bad(f"{len(groups)} parameter groups, the optimiser has {len(optimiser.param_groups)}")
    params: dict[Any, torch.Tensor] = {}
    for i, (group, live) in enumerate(zip(groups, optimiser.param_groups, strict=True)):
        ids = group.get("params") if isinstance(group, dict) else None
        if not isinstance(ids, list) or len(ids) != len(live["params"]):
            got = len(ids) if isinstance(ids, list) else type(ids).__name__
            raise bad(f"parameter group {i} holds {got} parameters, the optimiser's {len(live['params'])}")
        params.update(zip(ids, live["params"], strict=True))
    for key, entry in state.items():
        if key not in params:
            raise bad(f"state for parameter {key!r}, which no parameter group holds")
        p = params[key]
        if not isinstance(entry, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in entry.items()):
            raise bad(f"the state of parameter {key!r} is not a mapping of names to tensors")
        for name, value in entry.items():
            if name == "step":
                if value.numel() != 1 or not value.is_floating_point():
                    raise bad(f"the step of parameter {key!r} is a tensor of shape {tuple(value.shape)}, expected one number")
            elif value.shape != p.shape or value.dtype != p.dtype:
                raise bad(f"{name} of parameter {key!r} is {value.dtype} {tuple(value.shape)}, the parameter {p.dtype} {tuple(p.shape)}")


def load_weights(module: torch.nn.Module, state: dict[str, torch.Tensor], what: str, error: type[TrainingError] = TrainingError) -> None:
    """`module.load_state_dict(state)` with a checkpoint's mismatches as `error` naming `what`:
    missing, unexpected or reshaped parameters, and parameters of another dtype (which
    load_state_dict would cast silently)."""
    live = module.state_dict()
    for key, value in state.items():
        if key in live and isinstance(value, torch.Tensor) and value.dtype != live[key].dtype:
            raise error(f"the checkpoint's parameter {key} of {what} is {value.dtype}, the network's {live[key].dtype}")
    try:
        module.load_state_dict(state)
    except RuntimeError as err:
        details = " ".join(line.strip() for line in str(err).splitlines())[:400]
        raise error(f"the checkpoint's parameters of {what} do not fit the networks of its config: {details}") from None


_load_state = load_weights


def rng_states() -> dict[str, Any]:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def set_rng_states(states: dict[str, Any]) -> None:
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])
    random.setstate(states["python"])


def read_source(cfg: TrainConfig, source: str, mine: dict[str, int]) -> dict[str, Any]:
    """The checkpoint of a fine-tune source, checked against this run's sizes and algorithm."""
    saved = ckpt_io.load_trained(source)
    src_cfg, spec = saved["config"], saved["env_spec"]
    if cfg.profile_settings.finetune_load_optimiser and saved.get("optimiser") is None:
        raise TrainingError(
            f"fine-tune source {source} is a trained-weights file without the optimiser state, which this run restores "
            "(finetune_load_optimiser, the reference profile); fine-tune from the source run's checkpoint.pt, or pass "
            "--no-finetune-load-optimiser"
        )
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
        _load_state(agent.target_critics, _prefixed(state, "target_critics."), "the target critics")
    if cfg.profile_settings.finetune_load_optimiser:
        load_optimiser(agent.optimiser, saved["optimiser"], f"the optimiser of fine-tune source {source}")
        for group in agent.optimiser.param_groups:  # keep the configured lr and eps
            group["lr"], group["eps"] = cfg.maa2c.lr, cfg.profile_settings.adam_eps
    if mate is not None:
        _load_state(mate, saved["mate"], "MATE")
        if cfg.mate.frozen:
            mate.freeze()


def _prefixed(state: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
