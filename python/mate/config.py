"""Training configuration: dataclasses, the two behaviour profiles and the paper's presets.

Everything a training run depends on lives in one `TrainConfig` (with nested `Maa2cConfig`,
`MateConfig` and `ProfileConfig`), so a run folder's `config.json` fully describes the run.

Sources of the numbers (documented in docs/training.md):
- docs/training.md "Hyperparameters": MAA2C and MATE hyperparameters of the published runs.
- docs/training.md "Protocol and Table 1": run lengths, learning rates and entropy coefficients per
  task family, phase and method.
- docs/training.md "Profiles": where the released code differs from the paper; the `reference` profile reproduces those
  differences, the `paper` profile implements the method as the paper describes it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, Literal

from mate.errors import MateError


class TrainingError(MateError, ValueError):
    """A user-facing training error: bad option, unknown name, mismatched sizes, bad checkpoint."""


ALGORITHMS = ("maa2c", "ind-mate", "cen-mate", "mix-mate")
"""`maa2c` trains without task embeddings; the others add the named MATE variant."""

PROFILES = ("paper", "reference")


# ---------------------------------------------------------------------------------------------
# step counts


def parse_steps(value: str | int | float) -> int:
    """Parse a step count such as `5M`, `100k`, `2.5m`, `1e6` or `5000` into an int."""
    if isinstance(value, bool):
        raise TrainingError(f"invalid step count {value!r}")
    if isinstance(value, int | float):
        if value < 0 or value != int(value):
            raise TrainingError(f"invalid step count {value!r}: must be a non-negative integer")
        return int(value)
    text = str(value).strip().replace("_", "").replace(",", "")
    m = re.fullmatch(r"(\d+(?:\.\d*)?(?:e\d+)?)\s*([kKmMgGbB]?)", text)
    if not m:
        raise TrainingError(f"invalid step count {value!r}: use e.g. 5000, 100k, 5M, 1e6")
    mult = {"": 1, "k": 10**3, "m": 10**6, "g": 10**9, "b": 10**9}[m.group(2).lower()]
    number = float(m.group(1)) * mult
    if number != int(number):
        raise TrainingError(f"invalid step count {value!r}: not a whole number of steps")
    return int(number)


def format_steps(n: int) -> str:
    """Short human form of a step count (`5M`, `100k`, `1234`)."""
    for unit, size in (("M", 10**6), ("k", 10**3)):
        if n >= size and n % (size // 10) == 0:
            v = n / size
            return f"{v:g}{unit}"
    return str(n)


# ---------------------------------------------------------------------------------------------
# behaviour profiles


@dataclass
class ProfileConfig:
    """Individual behaviour switches. `paper` and `reference` are named bundles of these."""

    returns_mask_offset: int = 1
    """1: `R_t = r_t + γ (1 − done_t) R_{t+1}` (correct). 0: the released code's
    `R_t = r_t + γ m_t R_{t+1}` with `m_t = 1 − done_{t−1}` (docs/training.md, "Profiles")."""
    bootstrap_truncation: bool = True
    """True: a time-limit truncation bootstraps from the target critic on `final_obs`; true
    termination does not. False: every episode end is terminal (docs/training.md, "Profiles"). Only applies
    with `returns_mask_offset = 1` (the released recursion has no notion of truncation)."""
    adam_eps: float = 1e-8
    """Adam epsilon of both optimisers. 1e-8: what every published run used (the released code
    never passed its configured 1e-3 to Adam); 1e-3: the paper's text. With 1e-3, MAA2C does not
    learn bpush-small-2ag within 800k steps (docs/training.md, "Adam epsilon")."""
    encoder_state: Literal["carried", "reference"] = "carried"
    """`carried`: the MATE encoder's GRU state is carried through the episode and reset at its
    start. `reference`: as released: Ind/Mix always start from zeros; Cen carries a state
    only into the first step of each rollout batch in training and fully in evaluation."""
    embedding_alignment: Literal["previous_transition", "reference"] = "previous_transition"
    """`previous_transition`: the embedding used with `o_t` encodes the episode's trajectory up
    to t−1; at an episode's first step it is the prior `[μ=0, log σ²=0]`; the bootstrap uses the
    embedding that belongs to the bootstrap observation. `reference`: as released: the
    first step of a batch encodes `(o_t, a_{t−1}, r_{t−1})`, the first step of an episode
    encodes the previous episode's last transition, and the bootstrap uses `e_{T−1}`."""
    kl_reduction: Literal["mean", "sum"] = "mean"
    """`mean`: KL per sample summed over latent dims, averaged over samples (and over agents'
    encoders for Ind/Mix), as in eq. 3. `sum`: summed over samples, dims and encoders as released."""
    recon_reduction: Literal["sum", "mean"] = "sum"
    """`sum`: the reconstruction error of a sample is the squared norm of its next-observation and
    reward prediction errors, summed over output dimensions (eq. 3), averaged over samples.
    `mean`: the mean over the N·D and N output elements, as released (with a per-sample KL this
    makes the effective β N·D times the paper's)."""
    encoder_bptt: bool = True
    """Train the MATE encoder through time: the update unrolls the encoder's GRU over each rollout
    segment from the state stored at its start (reset at episode starts), so gradients reach
    earlier transitions. False: each transition is encoded from its stored state, a constant (as
    released). Needs `encoder_state = carried` and the `previous_transition` alignment."""
    actor_bptt: bool = False
    """Unroll the actors' GRU over each rollout segment in the update (gradients through time).
    False, as released: each step restarts from the hidden state stored while acting."""
    mixer_training: Literal["expected_loss", "none"] = "expected_loss"
    """Mix-MATE. `expected_loss`: the decoder loss is the mixture-weighted expectation
    `Σ_k w_k(o) ℓ_k` over components (exact, no sampling), which trains the mixing network.
    `none`: one component sampled per transition; the mixer gets no gradient."""
    mixture_kl: Literal["weighted", "per_agent"] = "weighted"
    """Mix-MATE's KL term. `weighted`: `Σ_k w_k(o) KL(q_k ‖ p)`, the convexity bound on the KL of
    the mixture posterior that the paper's ELBO implies. `per_agent`: each agent's Gaussian
    against the prior, unweighted (as released)."""
    mixer_architecture: Literal["linear", "mlp"] = "linear"
    """Mix-MATE mixing network. `linear`: a single linear layer with softmax, as the paper
    describes it. `mlp`: a hidden ReLU layer of `mixer_hidden` units first, as released."""
    mate_terminal_transitions: Literal["include", "drop"] = "include"
    """`include`: episode-ending transitions are decoder targets too, with `final_obs` as the next
    observation. `drop`: such transitions are excluded, rewards included."""
    finetune_load_targets: bool = True
    """Fine-tuning: restore the target critics from the source run (True) or leave them as
    fresh random networks that drift toward the loaded critics (False, as released)."""
    finetune_load_optimiser: bool = False
    """Fine-tuning: restore the MAA2C Adam state (moments, step count) from the source run.
    The released code does; the configured learning rate is kept either way."""


PROFILE_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "reference": {
        "returns_mask_offset": 0,
        "bootstrap_truncation": False,
        "adam_eps": 1e-8,
        "encoder_state": "reference",
        "embedding_alignment": "reference",
        "kl_reduction": "sum",
        "recon_reduction": "mean",
        "encoder_bptt": False,
        "mixture_kl": "per_agent",
        "mixer_architecture": "mlp",
        "mixer_training": "none",
        "mate_terminal_transitions": "drop",
        "finetune_load_targets": False,
        "finetune_load_optimiser": True,
    },
}


def make_profile(name: str, **overrides: Any) -> ProfileConfig:
    """The named profile with individual settings overridden."""
    if name not in PROFILE_PRESETS:
        raise TrainingError(f"unknown profile {name!r}; valid profiles: {', '.join(PROFILES)}")
    values = dict(PROFILE_PRESETS[name])
    valid = {f.name for f in dataclasses.fields(ProfileConfig)}
    for key, value in overrides.items():
        if key not in valid:
            raise TrainingError(f"unknown profile setting {key!r}; valid: {', '.join(sorted(valid))}")
        if value is not None:
            values[key] = value
    profile = ProfileConfig(**values)
    _check_choice("encoder_state", profile.encoder_state, ("carried", "reference"))
    _check_choice("embedding_alignment", profile.embedding_alignment, ("previous_transition", "reference"))
    _check_choice("kl_reduction", profile.kl_reduction, ("mean", "sum"))
    _check_choice("mixer_training", profile.mixer_training, ("expected_loss", "none"))
    _check_choice("mate_terminal_transitions", profile.mate_terminal_transitions, ("include", "drop"))
    _check_choice("returns_mask_offset", profile.returns_mask_offset, (0, 1))
    _check_choice("recon_reduction", profile.recon_reduction, ("sum", "mean"))
    _check_choice("mixture_kl", profile.mixture_kl, ("weighted", "per_agent"))
    _check_choice("mixer_architecture", profile.mixer_architecture, ("linear", "mlp"))
    if profile.encoder_bptt and (profile.encoder_state != "carried" or profile.embedding_alignment != "previous_transition"):
        raise TrainingError(
            "encoder_bptt needs encoder_state 'carried' and embedding_alignment 'previous_transition' "
            "(the update must encode the transitions as acting did); pass --no-encoder-bptt with the released alignment"
        )
    if not (profile.adam_eps > 0 and math.isfinite(profile.adam_eps)):
        raise TrainingError(f"invalid adam_eps {profile.adam_eps!r}: must be a positive finite number such as 1e-8")
    return profile


MAX_ENVS = 65_536
"""Cap on parallel training, evaluation and probe envs (checked before anything is allocated)."""


def _check_range(name: str, value: Any, low: float, high: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not (low <= value <= high):
        raise TrainingError(f"invalid {name} {value!r}: must be between {low:g} and {high:g}")


def _check_choice(name: str, value: Any, choices: tuple[Any, ...]) -> None:
    if value not in choices:
        raise TrainingError(f"invalid {name} {value!r}; valid: {', '.join(map(str, choices))}")


# ---------------------------------------------------------------------------------------------
# algorithm configs


@dataclass
class Maa2cConfig:
    """MAA2C hyperparameters (docs/training.md "Hyperparameters"; the published runs' values are the defaults)."""

    lr: float = 5e-4
    """Adam learning rate of actors and critics (5e-4 RWARE, 3e-4 LBF/BPUSH/MPE in the runs)."""
    gamma: float = 0.99
    """Discount factor."""
    n_steps: int = 5
    """Rollout length per update (n of the n-step returns)."""
    num_envs: int = 10
    """Parallel training environments."""
    entropy_coef: float = 0.01
    """Entropy bonus coefficient (1e-4 in some BPUSH runs, docs/training.md "Protocol and Table 1")."""
    value_coef: float = 0.5
    """Value-loss coefficient."""
    tau: float = 0.01
    """Soft-update rate of the target critics, applied after every optimiser step."""
    max_grad_norm: float = 0.0
    """Gradient-norm clip of the MAA2C update; 0 disables it (as in every published run)."""
    standardise_rewards: bool = True
    """Per-batch, per-agent z-score of the rewards used by the RL loss (on in all published runs)."""
    actor_hidden: int = 128
    """Width of the actor's FC layers and GRU."""
    critic_hidden: int = 128
    """Width of the critic's two hidden layers."""


@dataclass
class MateConfig:
    """MATE hyperparameters (docs/training.md "Hyperparameters", paper-run values)."""

    latent_dim: int = 3
    """Size d of μ and of log σ²; policies and critics receive 2d numbers."""
    encoder_hidden: int = 64
    """Width of the encoder's FC layers and GRU."""
    decoder_hidden: int = 64
    """Width of the decoder's two hidden layers."""
    mixer_hidden: int = 64
    """Width of the Mix-MATE mixing network's hidden layer."""
    lr: float = 1e-4
    """Learning rate of the MATE Adam optimiser."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip of the MATE update."""
    obs_loss_coef: float = 1.0
    """Weight of the next-observation reconstruction loss."""
    rew_loss_coef: float = 1.0
    """Weight of the reward reconstruction loss."""
    kl_coef: float = 0.1
    """β, the weight of the KL term."""
    frozen: bool = False
    """Do not update encoders, decoder or mixer (set for MATE fine-tuning)."""


@dataclass
class TrainConfig:
    """One training run."""

    task: str = "lbf-8x8-2p-2f"
    """Task id from the registry (`mate tasks`); a task holds its set of variants/layouts."""
    algorithm: str = "maa2c"
    """`maa2c` (no task embedding), `ind-mate`, `cen-mate` or `mix-mate`."""
    total_steps: int = 100_000
    """Environment transitions summed over the parallel envs."""
    seed: int = 0
    """Seed of torch, numpy, Python `random` and the environments."""
    profile: str = "paper"
    """Name of the behaviour profile the `profile_settings` started from."""
    profile_settings: ProfileConfig = field(default_factory=ProfileConfig)
    """Resolved behaviour switches."""
    maa2c: Maa2cConfig = field(default_factory=Maa2cConfig)
    """MAA2C hyperparameters."""
    mate: MateConfig = field(default_factory=MateConfig)
    """MATE hyperparameters (unused for `maa2c`)."""
    eval_interval: int = 0
    """Evaluate every this many env steps (0: only at the end)."""
    eval_episodes: int = 8
    """Episodes per evaluation, for each of the stochastic and greedy policies."""
    save_interval: int = 1_000_000
    """Checkpoint every this many env steps (0: only by wall time and at the end)."""
    save_seconds: float = 300.0
    """Also checkpoint when this many seconds of wall time passed since the last one (0: never)."""
    log_interval: int = 10_000
    """Write training metrics to TensorBoard every this many env steps."""
    init_from: str | None = None
    """Fine-tuning: a run folder (or checkpoint file) whose actors, critics, targets and MATE
    modules are loaded before training; the step counter starts at 0."""
    probe_episodes: int = 32
    """MATE on tasks with several variants: episodes (one per env instance) from which each
    evaluation fits and scores the linear variant probe of the embeddings (0: no probe)."""
    tensorboard: bool = True
    """Write TensorBoard event files into the run folder."""
    torch_threads: int = 1
    """`torch.set_num_threads`; 1 is fastest for these small networks and deterministic."""
    flush_denormal: bool = True
    """Flush denormal floats to zero while training (`torch.set_flush_denormal`): Adam moments
    decaying below 1.2e-38 otherwise slow every op on them down many times."""
    compile: bool = False
    """Compile the MAA2C and MATE losses with `torch.compile` (the same definitions, fused by
    TorchInductor; needs a C++ compiler). About 40 s of compilation per loss at the start of every
    process, then the MATE update's forward + backward about 2.4x faster and MAA2C's 1.1x
    (docs/training.md, "Performance"; a 1M-step Ind-MATE run: 367 s eager, 339 s compiled): worth
    it for runs of several million steps, not for short ones.
    Numerically close to, not bit-identical with, the eager run; deterministic either way."""

    @property
    def uses_mate(self) -> bool:
        return self.algorithm != "maa2c"

    def validate(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise TrainingError(f"unknown algorithm {self.algorithm!r}; valid algorithms: {', '.join(ALGORITHMS)}")
        if self.profile not in PROFILES:
            raise TrainingError(f"unknown profile {self.profile!r}; valid profiles: {', '.join(PROFILES)}")
        m, e = self.maa2c, self.mate
        _check_range("num_envs", m.num_envs, 1, MAX_ENVS)
        _check_range("n_steps", m.n_steps, 1, 10_000)
        _check_range("eval_episodes", self.eval_episodes, 0, MAX_ENVS)
        _check_range("probe_episodes", self.probe_episodes, 0, MAX_ENVS)
        _check_range("latent_dim", e.latent_dim, 1, 1024)
        for name in ("actor_hidden", "critic_hidden"):
            _check_range(name, getattr(m, name), 1, 65_536)
        for name in ("encoder_hidden", "decoder_hidden", "mixer_hidden"):
            _check_range(name, getattr(e, name), 1, 65_536)
        _check_range("gamma", m.gamma, 0.0, 1.0)
        _check_range("tau", m.tau, 0.0, 1.0)
        _check_range("seed", self.seed, 0, 2**63 - 1)
        for name, value in (("lr", m.lr), ("mate_lr", e.lr)):
            if not (math.isfinite(value) and value > 0):
                raise TrainingError(f"invalid {name} {value!r}: must be a positive finite number")
        for name, value in (("entropy_coef", m.entropy_coef), ("value_coef", m.value_coef), ("max_grad_norm", m.max_grad_norm),
                            ("mate_max_grad_norm", e.max_grad_norm), ("kl_coef", e.kl_coef), ("obs_loss_coef", e.obs_loss_coef),
                            ("rew_loss_coef", e.rew_loss_coef), ("save_seconds", self.save_seconds)):  # fmt: skip
            if not (math.isfinite(value) and value >= 0):
                raise TrainingError(f"invalid {name} {value!r}: must be a finite number >= 0")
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
        nested = {
            "profile_settings": ProfileConfig,
            "maa2c": Maa2cConfig,
            "mate": MateConfig,
        }
        for key, kind in nested.items():
            if key in data and isinstance(data[key], dict):
                data[key] = kind(**data[key])
        return cls(**data)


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

    `overrides` may name any `TrainConfig` field or any `Maa2cConfig`/`MateConfig` field
    (prefix `mate_` for MATE fields whose names clash, e.g. `mate_lr`).
    """
    if algorithm not in ALGORITHMS:
        raise TrainingError(f"unknown algorithm {algorithm!r}; valid algorithms: {', '.join(ALGORITHMS)}")
    family_values = FAMILY_PRESETS.get(task.split("-", 1)[0], {})
    maa2c = Maa2cConfig(**family_values)
    mate = MateConfig()
    cfg = TrainConfig(
        task=task,
        algorithm=algorithm,
        total_steps=parse_steps(total_steps),
        seed=seed,
        profile=profile,
        profile_settings=_task_profile(task, profile, profile_overrides or {}),
        maa2c=maa2c,
        mate=mate,
    )
    top = {f.name for f in dataclasses.fields(TrainConfig)}
    m_fields = {f.name for f in dataclasses.fields(Maa2cConfig)}
    e_fields = {f.name for f in dataclasses.fields(MateConfig)}
    for key, value in overrides.items():
        if value is None:
            continue
        if key.startswith("mate_") and key[5:] in e_fields:
            setattr(cfg.mate, key[5:], value)
        elif key in top:
            if key in ("eval_interval", "save_interval", "log_interval", "total_steps"):
                value = parse_steps(value)
            setattr(cfg, key, value)
        elif key in m_fields:
            setattr(cfg.maa2c, key, value)
        elif key in e_fields:
            setattr(cfg.mate, key, value)
        else:
            raise TrainingError(f"unknown setting {key!r}")
    cfg.validate()
    return cfg


def _task_profile(task: str, profile: str, overrides: dict[str, Any]) -> ProfileConfig:
    """The profile's settings, then its family settings for `task`, then the explicit overrides
    (None: not given)."""
    if profile not in PROFILE_PRESETS:
        make_profile(profile)  # the unknown-profile error
    given = {key: value for key, value in overrides.items() if value is not None}
    return make_profile(profile, **{**family_profile_settings(task, profile), **given})


# ---------------------------------------------------------------------------------------------
# Table 1 rows (docs/training.md "Protocol and Table 1")


METHODS = ("scratch", "fine-tune", "ind-mate", "cen-mate", "mix-mate")
"""Table-1 columns: two baselines without MATE and the three MATE variants."""


@dataclass(frozen=True)
class PhaseSpec:
    """Steps, learning rate and entropy coefficient of one phase of one method."""

    steps: int
    lr: float
    entropy_coef: float


@dataclass(frozen=True)
class Table1Row:
    """One row of the paper's Table 1: a training task set and a testing task."""

    name: str
    """Short id of the row, e.g. `lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop`."""
    train_task: str
    """Task (set) trained on for N_train steps."""
    test_task: str
    """Task fine-tuned on for N_test steps."""
    n_train: int
    """N_train of the table (MATE runs; the fine-tune baseline loads the checkpoint at N_train)."""
    n_test: int
    """N_test of the table."""
    train: dict[str, PhaseSpec]
    """Per method (`fine-tune`, `ind-mate`, ...): the training phase (absent for scratch)."""
    test: dict[str, PhaseSpec]
    """Per method: the testing phase (fine-tuning, or training from scratch)."""
    published_scratch_steps: int
    """How long the published scratch baseline actually ran (it is plotted over N_test)."""

    def describe(self) -> str:
        return f"{self.name}: train {self.train_task} ({format_steps(self.n_train)}) -> test {self.test_task} ({format_steps(self.n_test)})"


def _row(
    train_task: str,
    test_task: str,
    n_train: int,
    n_test: int,
    lr: float,
    *,
    scratch_steps: int | None = None,
    entropy: dict[str, float] | None = None,
) -> Table1Row:
    ent = {m: 0.01 for m in METHODS}
    ent.update(entropy or {})
    train = {m: PhaseSpec(n_train, lr, 0.01) for m in METHODS if m != "scratch"}
    test = {m: PhaseSpec(n_test, lr, ent[m]) for m in METHODS}
    return Table1Row(
        name=f"{train_task}/{test_task}",
        train_task=train_task,
        test_task=test_task,
        n_train=n_train,
        n_test=n_test,
        train=train,
        test=test,
        published_scratch_steps=scratch_steps or n_test,
    )


M = 1_000_000
_BPUSH_PEN = {"scratch": 1e-4, "fine-tune": 1e-4, "ind-mate": 1e-4, "cen-mate": 1e-4, "mix-mate": 1e-4}
_BPUSH_PLAIN = {"fine-tune": 1e-4}

TABLE1_ROWS: list[Table1Row] = [
    _row("rware-tiny-2ag", "rware-small-2ag", 25 * M, 25 * M, 5e-4, scratch_steps=100 * M),
    _row("rware-tiny-2ag", "rware-corridor-2ag", 25 * M, 25 * M, 5e-4, scratch_steps=50 * M),
    _row("rware-tiny-4ag", "rware-small-4ag", 25 * M, 25 * M, 5e-4, scratch_steps=100 * M),
    _row("rware-tiny-4ag", "rware-corridor-4ag", 25 * M, 25 * M, 5e-4, scratch_steps=50 * M),
    _row("rware-wide-both", "rware-wide-onesided", 50 * M, 50 * M, 5e-4, scratch_steps=100 * M),
    _row("rware-wide-onesided", "rware-wide-both", 50 * M, 50 * M, 5e-4, scratch_steps=100 * M),
    _row("mpe-navigation-pen1", "mpe-navigation-pen5", 10 * M, 10 * M, 3e-4, scratch_steps=20 * M),
    _row("mpe-navigation-pen1", "mpe-navigation-pen50", 10 * M, 10 * M, 3e-4, scratch_steps=20 * M),
    _row("bpush-small-2ag", "bpush-small-pen-2ag", 5 * M, 20 * M, 3e-4, scratch_steps=25 * M, entropy=_BPUSH_PEN),
    _row("bpush-small-2ag", "bpush-medium-pen-2ag", 5 * M, 20 * M, 3e-4, scratch_steps=25 * M, entropy=_BPUSH_PEN),
    _row("bpush-small-2ag", "bpush-medium-2ag", 5 * M, 20 * M, 3e-4, scratch_steps=25 * M, entropy=_BPUSH_PLAIN),
    _row("bpush-small-2ag", "bpush-large-2ag", 5 * M, 20 * M, 3e-4, scratch_steps=25 * M, entropy=_BPUSH_PLAIN),
    _row("lbf-8x8-2p-2f", "lbf-10x10-2p-2f-coop", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-2p-2f", "lbf-15x15-2p-4f", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-2p-2f", "lbf-15x15-2p-2f-pen", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-4p-4f", "lbf-10x10-4p-2f-coop", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-4p-4f", "lbf-15x15-4p-6f", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
    _row("lbf-8x8-4p-4f", "lbf-15x15-4p-4f-pen", 5 * M, 5 * M, 3e-4, scratch_steps=10 * M),
]
"""Every row of Table 1 with the settings of the published runs (docs/training.md "Protocol and Table 1")."""


def find_row(name: str) -> Table1Row:
    """A Table-1 row by its name (`train/test`) or by its testing task when that is unique."""
    for row in TABLE1_ROWS:
        if name == row.name:
            return row
    matches = [row for row in TABLE1_ROWS if row.test_task == name]
    if len(matches) == 1:
        return matches[0]
    names = "\n  ".join(r.name for r in TABLE1_ROWS)
    raise TrainingError(f"unknown Table-1 row {name!r}; valid rows:\n  {names}")


def method_algorithm(method: str) -> str:
    """The training algorithm of a Table-1 method."""
    if method not in METHODS:
        raise TrainingError(f"unknown method {method!r}; valid methods: {', '.join(METHODS)}")
    return "maa2c" if method in ("scratch", "fine-tune") else method
