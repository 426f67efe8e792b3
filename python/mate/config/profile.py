"""Behaviour profiles: the switches where the released code differs from the paper.

`paper` implements the method as the paper describes it; `reference` reproduces the released code
(docs/training.md, "Profiles"). Each switch is a field of :class:`ProfileConfig` and a command-line
option (``--adam-eps``, ``--mixer-architecture``, ...) that overrides the chosen profile.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from mate.config.fields import check_all, option
from mate.errors import TrainingError

__all__ = ["PROFILES", "PROFILE_PRESETS", "ProfileConfig", "make_profile"]


@dataclass
class ProfileConfig:
    """Individual behaviour switches. `paper` and `reference` are named bundles of these."""

    returns_mask_offset: Literal[0, 1] = option(
        1,
        help="1: returns cut by the step's own done flag, R_t = r_t + γ (1 − done_t) R_{t+1} (correct); "
        "0: the released code's off-by-one, R_t = r_t + γ (1 − done_{t−1}) R_{t+1}",
    )
    bootstrap_truncation: bool = option(
        True,
        help="bootstrap time-limit truncations from the target critic on final_obs (true termination does not); "
        "off: every episode end is terminal. Only with returns-mask-offset 1",
    )
    adam_eps: float = option(
        1e-8,
        low=0.0,
        high=1.0,
        positive=True,
        help="Adam epsilon of both optimisers: 1e-8, what every published run used (the released code never passed "
        "its configured 1e-3 to Adam); the paper's text says 1e-3, with which MAA2C does not learn bpush-small-2ag "
        "within 800k steps (docs/training.md, 'Adam epsilon')",
    )
    encoder_state: Literal["carried", "reference"] = option(
        "carried",
        help="carried: the MATE encoder's GRU state is carried through the episode and reset at its start; "
        "reference: as released (Ind/Mix start from zeros every step; Cen carries a state only into the first "
        "step of each rollout batch in training and fully in evaluation)",
    )
    embedding_alignment: Literal["previous_transition", "reference"] = option(
        "previous_transition",
        help="previous_transition: the embedding used with o_t encodes the trajectory up to t−1 (the prior "
        "[μ=0, log σ²=0] at an episode's first step) and the bootstrap uses the bootstrap observation's; "
        "reference: the released alignment (a batch's first step encodes (o_t, a_{t−1}, r_{t−1}), an episode's "
        "first step the previous episode's last transition, the bootstrap e_{T−1})",
    )
    kl_reduction: Literal["mean", "sum"] = option(
        "mean",
        help="mean: KL per sample summed over latent dims, averaged over samples (and over the agents' encoders "
        "for Ind/Mix), as in eq. 3; sum: summed over samples, dims and encoders, as released",
    )
    recon_reduction: Literal["sum", "mean"] = option(
        "sum",
        help="sum: a sample's reconstruction error is the squared norm of its next-observation and reward errors "
        "(eq. 3), averaged over samples; mean: the mean over the output elements, as released (with a per-sample "
        "KL this makes the effective β N·D times the paper's)",
    )
    encoder_bptt: bool = option(
        True,
        help="train the MATE encoder through time: the update unrolls its GRU over each rollout segment from the "
        "state stored at the segment's start (reset at episode starts); off: each transition is encoded from its "
        "stored state, a constant (as released). Needs encoder-state carried and the previous_transition alignment",
    )
    actor_bptt: bool = option(
        False,
        help="unroll the actors' GRU over each rollout segment in the update (gradients through time); "
        "off, as released: each step restarts from the hidden state stored while acting",
    )
    mixer_training: Literal["expected_loss", "none"] = option(
        "expected_loss",
        help="Mix-MATE: expected_loss trains the mixer through the mixture-weighted decoder loss Σ_k w_k(o) ℓ_k "
        "(exact, no sampling); none: one component sampled per transition, the mixer gets no gradient",
    )
    mixture_kl: Literal["weighted", "per_agent"] = option(
        "weighted",
        help="Mix-MATE KL: weighted is Σ_k w_k(o) KL(q_k ‖ p), the convexity bound the paper's ELBO implies; "
        "per_agent: each agent's Gaussian against the prior, unweighted (as released)",
    )
    mixer_architecture: Literal["linear", "mlp"] = option(
        "linear",
        help="Mix-MATE mixing network: linear is one linear layer + softmax, as the paper describes it; "
        "mlp: a hidden ReLU layer of mixer-hidden units first, as released",
    )
    mate_terminal_transitions: Literal["include", "drop"] = option(
        "include",
        help="include: episode-ending transitions are decoder targets too, with final_obs as the next observation; "
        "drop: such transitions are excluded, rewards included",
    )
    finetune_load_targets: bool = option(
        True,
        help="fine-tuning restores the target critics from the source run (paper) or leaves them as fresh random "
        "networks that drift toward the loaded critics (reference)",
    )
    finetune_load_optimiser: bool = option(
        False,
        help="fine-tuning restores the MAA2C Adam state (moments, step count) from the source run, as the released "
        "code does (reference), or starts it fresh (paper); the configured learning rate is kept either way",
    )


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
"""Each profile's settings that differ from the `ProfileConfig` defaults."""

PROFILES: tuple[str, ...] = tuple(PROFILE_PRESETS)
"""The profile names, written once (as the keys of `PROFILE_PRESETS`)."""


def make_profile(name: str, **overrides: Any) -> ProfileConfig:
    """The named profile with individual settings overridden (None: not overridden)."""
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
    check_all(profile)
    if profile.encoder_bptt and (profile.encoder_state != "carried" or profile.embedding_alignment != "previous_transition"):
        raise TrainingError(
            "encoder_bptt needs encoder_state 'carried' and embedding_alignment 'previous_transition' "
            "(the update must encode the transitions as acting did); pass --no-encoder-bptt with the released alignment"
        )
    return profile
