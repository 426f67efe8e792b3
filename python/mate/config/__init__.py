"""Training configuration: the dataclasses, the behaviour profiles, the registries and Table 1.

- :mod:`~mate.config.fields`: what a field declares (help, range, flag); the CLI is built from it.
- :mod:`~mate.config.registry`: the algorithms and Table-1 methods, written once.
- :mod:`~mate.config.profile`: `ProfileConfig` and the `paper` / `reference` profiles.
- :mod:`~mate.config.train`: `TrainConfig` (+ `Maa2cConfig`, `MateConfig`), family presets, `make_config`.
- :mod:`~mate.config.table1`: the rows of the paper's Table 1.
- :mod:`~mate.config.steps`: step counts (`5M`, `100k`).

Nothing here imports torch.
"""

from __future__ import annotations

from mate.config.fields import FieldSpec, Option, field_specs, option
from mate.config.profile import PROFILE_PRESETS, PROFILES, ProfileConfig, make_profile
from mate.config.registry import ALGORITHMS, MATE_ALGORITHMS, METHODS, REGISTRY, Method, method_algorithm, method_of
from mate.config.steps import format_steps, parse_steps
from mate.config.table1 import TABLE1_ROWS, PhaseSpec, Table1Row, find_row
from mate.config.train import (
    FAMILY_PRESETS,
    FAMILY_PROFILE_PRESETS,
    MAX_ENVS,
    MAX_SEED,
    MAX_STEPS,
    Maa2cConfig,
    MateConfig,
    TrainConfig,
    family_profile_settings,
    make_config,
    override_fields,
    task_family,
)
from mate.errors import TrainingError

__all__ = [
    "ALGORITHMS",
    "FAMILY_PRESETS",
    "FAMILY_PROFILE_PRESETS",
    "MATE_ALGORITHMS",
    "MAX_ENVS",
    "MAX_SEED",
    "MAX_STEPS",
    "METHODS",
    "PROFILES",
    "PROFILE_PRESETS",
    "REGISTRY",
    "TABLE1_ROWS",
    "FieldSpec",
    "Maa2cConfig",
    "MateConfig",
    "Method",
    "Option",
    "PhaseSpec",
    "ProfileConfig",
    "Table1Row",
    "TrainConfig",
    "TrainingError",
    "family_profile_settings",
    "field_specs",
    "find_row",
    "format_steps",
    "make_config",
    "make_profile",
    "method_algorithm",
    "method_of",
    "option",
    "override_fields",
    "parse_steps",
    "task_family",
]
