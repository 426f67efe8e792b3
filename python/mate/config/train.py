"""The configuration of one training run: `TrainConfig` with nested `Maa2cConfig`, `MateConfig`
and `ProfileConfig`, the task families' published settings, and `make_config`.

Everything a run depends on lives in one `TrainConfig`, so a run folder's `config.json` fully
describes the run. Every field declares its help, range and flag once (:func:`~mate.config.fields.option`):
the `mate` command's options are generated from them (:mod:`mate.cli.options`) and `validate()`
reads the same ranges.

Sources of the numbers (docs/training.md): "Hyperparameters" (MAA2C and MATE hyperparameters of
the published runs), "Protocol and Table 1" (run lengths, learning rates and entropy coefficients
per task family, phase and method), "Profiles" (where the released code differs from the paper).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any

from mate.config.fields import FieldSpec, check_all, field_specs, option
from mate.config.profile import PROFILE_PRESETS, PROFILES, ProfileConfig, make_profile
from mate.config.registry import ALGORITHMS
from mate.config.steps import parse_steps
from mate.errors import TrainingError

__all__ = [
    "FAMILY_PRESETS",
    "FAMILY_PROFILE_PRESETS",
    "MAX_ENVS",
    "MAX_SEED",
    "MAX_STEPS",
    "Maa2cConfig",
    "MateConfig",
    "TrainConfig",
    "family_profile_settings",
    "make_config",
    "override_fields",
    "task_family",
]

MAX_ENVS = 65_536
"""Cap on parallel training, evaluation and probe envs (checked before anything is allocated)."""
MAX_SEED = 2**63 - 1
"""Largest seed (the seeds of torch, numpy and the envs are 64-bit; one bit is kept free)."""
MAX_STEPS = 10**12
"""Largest step count an option accepts (a trillion env steps: far beyond any run here)."""
MAX_WIDTH = 65_536
"""Largest layer width."""
_FAMILY = "the task family's published value (`mate presets`)"


@dataclass
class Maa2cConfig:
    """MAA2C hyperparameters (docs/training.md "Hyperparameters"; the published runs' values are the defaults)."""

    lr: float = option(5e-4, low=0.0, high=1.0, positive=True, preset=_FAMILY, help="Adam learning rate of actors and critics")
    gamma: float = option(0.99, low=0.0, high=1.0, help="discount factor")
    n_steps: int = option(5, low=1, high=10_000, help="rollout length per update (n of the n-step returns)")
    num_envs: int = option(10, low=1, high=MAX_ENVS, help="parallel training environments")
    entropy_coef: float = option(0.01, low=0.0, high=100.0, preset=_FAMILY, help="entropy bonus coefficient")
    value_coef: float = option(0.5, low=0.0, high=1e6, help="value-loss coefficient")
    tau: float = option(0.01, low=0.0, high=1.0, help="soft-update rate of the target critics, applied after every optimiser step")
    max_grad_norm: float = option(
        0.0, low=0.0, high=1e6, help="gradient-norm clip of the MAA2C update; 0 disables it (as in every published run)"
    )
    standardise_rewards: bool = option(
        True, help="per-batch, per-agent z-score of the rewards used by the RL loss (on in all published runs)"
    )
    actor_hidden: int = option(128, low=1, high=MAX_WIDTH, help="width of the actor's FC layers and GRU")
    critic_hidden: int = option(128, low=1, high=MAX_WIDTH, help="width of the critic's two hidden layers")


@dataclass
class MateConfig:
    """MATE hyperparameters (docs/training.md "Hyperparameters", paper-run values)."""

    latent_dim: int = option(3, low=1, high=1024, help="size d of μ and of log σ²; policies and critics receive 2d numbers")
    encoder_hidden: int = option(64, low=1, high=MAX_WIDTH, help="width of the MATE encoder's FC layers and GRU")
    decoder_hidden: int = option(64, low=1, high=MAX_WIDTH, help="width of the MATE decoder's two hidden layers")
    mixer_hidden: int = option(64, low=1, high=MAX_WIDTH, help="width of the Mix-MATE mixing network's hidden layer (mlp mixer)")
    lr: float = option(1e-4, low=0.0, high=1.0, positive=True, flag="mate-lr", help="learning rate of the MATE Adam optimiser")
    max_grad_norm: float = option(0.5, low=0.0, high=1e6, flag="mate-max-grad-norm", help="gradient-norm clip of the MATE update")
    obs_loss_coef: float = option(1.0, low=0.0, high=1e6, help="weight of the next-observation reconstruction loss")
    rew_loss_coef: float = option(1.0, low=0.0, high=1e6, help="weight of the reward reconstruction loss")
    kl_coef: float = option(0.1, low=0.0, high=1e6, help="β, the weight of the KL term")
    frozen: bool = option(False, help="do not update encoders, decoder or mixer (set for MATE fine-tuning)")


@dataclass
class TrainConfig:
    """One training run."""

    task: str = option("lbf-8x8-2p-2f", cli=False, help="task id from the registry (`mate tasks`); a task holds its set of variants")
    algorithm: str = option("maa2c", choices=ALGORITHMS, cli=False, help="maa2c (no task embedding) or a MATE variant")
    total_steps: int = option(
        100_000, low=1, high=MAX_STEPS, kind="steps", flag="steps", cli=False, help="environment steps summed over the parallel envs"
    )
    seed: int = option(0, low=0, high=MAX_SEED, kind="seed", cli=False, help="seed of torch, numpy, Python's random and the envs")
    profile: str = option(
        "paper",
        choices=PROFILES,
        cli=False,
        help="behaviour profile: paper (the method as described) or reference (the released code); each profile setting overrides it",
    )
    profile_settings: ProfileConfig = dataclasses.field(default_factory=ProfileConfig)
    """Resolved behaviour switches (their options are ProfileConfig's)."""
    maa2c: Maa2cConfig = dataclasses.field(default_factory=Maa2cConfig)
    """MAA2C hyperparameters."""
    mate: MateConfig = dataclasses.field(default_factory=MateConfig)
    """MATE hyperparameters (unused for `maa2c`)."""
    eval_interval: int = option(0, low=0, high=MAX_STEPS, kind="steps", help="evaluate every this many env steps (0: only at the end)")
    eval_episodes: int = option(8, low=0, high=MAX_ENVS, help="episodes per evaluation, for each of the stochastic and greedy policies")
    save_interval: int = option(
        1_000_000, low=0, high=MAX_STEPS, kind="steps", help="checkpoint every this many env steps (0: only by wall time and at the end)"
    )
    save_seconds: float = option(
        300.0, low=0.0, high=1e9, help="also checkpoint when this many seconds of wall time passed since the last one (0: never)"
    )
    log_interval: int = option(10_000, low=0, high=MAX_STEPS, kind="steps", help="write training metrics every this many env steps")
    init_from: str | None = option(
        None,
        cli=False,
        help="fine-tuning: a run folder (or checkpoint file) whose actors, critics, targets and MATE modules are loaded before "
        "training; the step counter starts at 0 (`mate fine-tune --from`)",
    )
    probe_episodes: int = option(
        32,
        low=0,
        high=MAX_ENVS,
        help="MATE on tasks with several variants: episodes (one per env instance) from which each evaluation fits and scores "
        "the linear variant probe of the embeddings (0: no probe)",
    )
    tensorboard: bool = option(True, help="write TensorBoard event files into the run folder")
    torch_threads: int = option(1, low=1, high=1024, help="torch.set_num_threads; 1 is fastest for these small networks and deterministic")
    flush_denormal: bool = option(
        True,
        help="flush denormal floats to zero while training (torch.set_flush_denormal): Adam moments decaying below 1.2e-38 "
        "otherwise slow every op on them down many times",
    )
    compile: bool = option(
        False,
        help="compile the MAA2C and MATE losses, forward and backward, with torch.compile (the same definitions, fused by "
        "TorchInductor; needs a C++ compiler; cache in ~/.cache/mate/torchinductor): 20-90 s at start-up, then the MAA2C "
        "update about 1.1x and the MATE update about 1.4x faster (docs/training.md, 'Performance'): for runs of several "
        "million steps. Deterministic, but numerically close to, not bit-identical with, the eager run",
    )

    @property
    def uses_mate(self) -> bool:
        return self.algorithm != "maa2c"

    def validate(self) -> None:
        """Check every field against its declared range and choices, then the cross-field rules."""
        if self.algorithm not in ALGORITHMS:
            raise TrainingError(f"unknown algorithm {self.algorithm!r}; valid algorithms: {', '.join(ALGORITHMS)}")
        if self.profile not in PROFILES:
            raise TrainingError(f"unknown profile {self.profile!r}; valid profiles: {', '.join(PROFILES)}")
        for part in (self, self.maa2c, self.mate, self.profile_settings):
            check_all(part)
        m = self.maa2c
        if self.total_steps < m.n_steps * m.num_envs:
            raise TrainingError(
                f"total_steps {self.total_steps} is less than one update ({m.n_steps} steps x {m.num_envs} envs = "
                f"{m.n_steps * m.num_envs}); ask for at least that many"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        nested = {"profile_settings": ProfileConfig, "maa2c": Maa2cConfig, "mate": MateConfig}
        for key, kind in nested.items():
            if key in data and isinstance(data[key], dict):
                data[key] = kind(**data[key])
        return cls(**data)


_OWN_PARAMETERS = ("task", "algorithm", "total_steps", "seed", "profile")
"""TrainConfig fields that `make_config` takes as its own parameters, not as overrides."""


def override_fields() -> dict[str, tuple[str | None, FieldSpec]]:
    """Every setting `make_config(**overrides)` takes: its key (the field's `dest`) -> (the
    nested config it lives in, `None` for TrainConfig itself; its field)."""
    out: dict[str, tuple[str | None, FieldSpec]] = {}
    for part, cls in ((None, TrainConfig), ("maa2c", Maa2cConfig), ("mate", MateConfig)):
        for spec in field_specs(cls):
            if part is None and spec.name in _OWN_PARAMETERS:
                continue
            if spec.dest in out:
                raise AssertionError(f"two config fields share the option {spec.dest!r}")  # a programming error
            out[spec.dest] = (part, spec)
    return out


# ---------------------------------------------------------------------------------------------
# presets per task family (docs/training.md "Hyperparameters")


FAMILY_PRESETS: dict[str, dict[str, Any]] = {
    "rware": {"lr": 5e-4, "entropy_coef": 0.01},
    "lbf": {"lr": 3e-4, "entropy_coef": 0.01},
    "bpush": {"lr": 3e-4, "entropy_coef": 0.01},
    "mpe": {"lr": 3e-4, "entropy_coef": 0.01},
}
"""MAA2C settings that differ between task families in the published runs."""

FAMILY_PROFILE_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {"mpe": {"bootstrap_truncation": False}},
}
"""Profile settings that a profile sets differently for one task family, before any explicit
override. `paper` on MPE: every episode ends by truncation at step 25 and nothing in the
observation marks time; bootstrapping those truncations together with the per-batch reward
standardisation makes MAA2C worse than the no-op policy in 3 of 3 seeds (−245 against −175 at
350–400k steps), while treating the time limit as terminal, as the released code does, beats it
in 3 of 3 (−156). On BPUSH the bootstrap makes no difference (docs/results/mpe-truncation)."""


def family_profile_settings(task: str, profile: str) -> dict[str, Any]:
    """The settings `profile` uses on `task`'s family in place of its own (see FAMILY_PROFILE_PRESETS)."""
    return dict(FAMILY_PROFILE_PRESETS.get(profile, {}).get(task.split("-", 1)[0], {}))


def task_family(task: str) -> str:
    family = task.split("-", 1)[0]
    if family not in FAMILY_PRESETS:
        raise TrainingError(f"no preset for task family {family!r} of task {task!r}; known families: {', '.join(FAMILY_PRESETS)}")
    return family


def make_config(
    task: str,
    algorithm: str = "maa2c",
    *,
    profile: str = "paper",
    profile_overrides: dict[str, Any] | None = None,
    total_steps: int | str = 100_000,
    seed: int = 0,
    **overrides: Any,
) -> TrainConfig:
    """A TrainConfig for `task` with the family's published hyperparameters.

    `overrides` may name any field's option key (:func:`override_fields`: a `TrainConfig`,
    `Maa2cConfig` or `MateConfig` field, `mate_lr` and `mate_max_grad_norm` for the MATE fields
    whose names clash; any MATE field also as `mate_<name>`). None means "not given".
    """
    if algorithm not in ALGORITHMS:
        raise TrainingError(f"unknown algorithm {algorithm!r}; valid algorithms: {', '.join(ALGORITHMS)}")
    family_values = FAMILY_PRESETS.get(task.split("-", 1)[0], {})
    cfg = TrainConfig(
        task=task,
        algorithm=algorithm,
        total_steps=parse_steps(total_steps),
        seed=seed,
        profile=profile,
        profile_settings=_task_profile(task, profile, profile_overrides or {}),
        maa2c=Maa2cConfig(**family_values),
        mate=MateConfig(),
    )
    known = override_fields()
    mate_names = {spec.name for spec in field_specs(MateConfig)}
    for key, value in overrides.items():
        if value is None:
            continue
        if key not in known and key.startswith("mate_") and key[5:] in mate_names:
            setattr(cfg.mate, key[5:], value)
            continue
        if key not in known:
            raise TrainingError(f"unknown setting {key!r}; valid: {', '.join(sorted(known))}")
        part, spec = known[key]
        given = parse_steps(value) if spec.option.kind == "steps" else value
        setattr(cfg if part is None else getattr(cfg, part), spec.name, given)
    cfg.validate()
    return cfg


def _task_profile(task: str, profile: str, overrides: dict[str, Any]) -> ProfileConfig:
    """The profile's settings, then its family settings for `task`, then the explicit overrides
    (None: not given)."""
    if profile not in PROFILE_PRESETS:
        make_profile(profile)  # the unknown-profile error
    given = {key: value for key, value in overrides.items() if value is not None}
    return make_profile(profile, **{**family_profile_settings(task, profile), **given})
