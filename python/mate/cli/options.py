"""The training options of `mate train`, `fine-tune`, `table1-row` and `grid`, generated from the
config dataclasses: one option per field, with the field's flag, help, choices (its `Literal`
type or registry) and range (:mod:`mate.config.fields`). Nothing is restated here, so a new field
is a new option, and `tests/python/cli/test_options.py` fails when a field has none.

Every generated option defaults to None ("not given"): the task family's presets, the chosen
profile and the dataclass defaults apply in that order (`mate.config.make_config`), and `--help`
shows where each default comes from.

Why not `tyro` (CleanRL's choice): it would change the flags (`--maa2c.lr`) and the one-line
`mate: error: ...` messages that scripts and the tests rely on; building argparse options from the
same field metadata is 150 lines and keeps `mate --help` at the speed of argparse.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any

from mate.cli import types as ct
from mate.config.fields import FieldSpec, field_specs
from mate.config.profile import PROFILE_PRESETS, ProfileConfig
from mate.config.train import FAMILY_PRESETS, FAMILY_PROFILE_PRESETS, Maa2cConfig, MateConfig, TrainConfig

__all__ = ["add_config_options", "arg_type", "config_overrides", "field_option", "generated_dests", "profile_overrides"]


def arg_type(spec: FieldSpec) -> Callable[[str], Any]:
    """The argparse `type` of a field: range-checked, with messages that say what is allowed."""
    o = spec.option
    if o.kind == "steps":
        return ct.steps(int(o.low or 0), int(o.high or ct.MAX_STEPS))
    if o.kind == "seed":
        return ct.seed
    if spec.base is int:
        return ct.count(int(o.low if o.low is not None else -(2**63)), int(o.high if o.high is not None else 2**63 - 1))
    if spec.base is float:
        low = o.low if o.low is not None else -1e300
        return ct.float_range(low, o.high if o.high is not None else 1e300, low_open=o.positive)
    return str


def _shown(value: Any) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _default_text(spec: FieldSpec) -> str:
    """Where the default comes from, in words."""
    if spec.owner is ProfileConfig:
        per_profile = []
        for name in PROFILE_PRESETS:
            value = PROFILE_PRESETS[name].get(spec.name, spec.default)
            families = [f"{fam} {_shown(v[spec.name])}" for fam, v in FAMILY_PROFILE_PRESETS.get(name, {}).items() if spec.name in v]
            per_profile.append(f"{name} {_shown(value)}" + (f" ({', '.join(families)})" if families else ""))
        return "; ".join(per_profile)
    if spec.owner is Maa2cConfig and any(spec.name in v for v in FAMILY_PRESETS.values()):
        return ", ".join(f"{fam} {_shown(v.get(spec.name, spec.default))}" for fam, v in FAMILY_PRESETS.items())
    return _shown(spec.default)


def field_option(group: Any, spec: FieldSpec, **overrides: Any) -> argparse.Action:
    """Add the option of one field to `group` (a parser or an argument group)."""
    kwargs: dict[str, Any] = {"default": None, "dest": spec.dest, "help": f"{spec.option.help} (default: {_default_text(spec)})"}
    if spec.base is bool and spec.choices is None:
        kwargs["action"] = argparse.BooleanOptionalAction
    elif spec.choices is not None:
        kwargs.update(choices=spec.choices, type=spec.base)
    else:
        kwargs["type"] = arg_type(spec)
        if spec.option.kind == "steps":
            kwargs["metavar"] = "STEPS"
    kwargs.update(overrides)
    return group.add_argument(f"--{spec.flag}", **kwargs)


_GROUPS = (
    (ProfileConfig, "profile settings (each overrides the chosen --profile)"),
    (Maa2cConfig, "MAA2C hyperparameters"),
    (MateConfig, "MATE hyperparameters"),
    (TrainConfig, "evaluation, checkpoints and logging"),
)


def add_config_options(parser: argparse.ArgumentParser) -> None:
    """Add `--profile` and an option for every command-line field of the training config."""
    profile = next(s for s in field_specs(TrainConfig) if s.name == "profile")
    field_option(parser, profile)
    for cls, title in _GROUPS:
        group = parser.add_argument_group(title)
        for spec in field_specs(cls):
            if spec.option.cli:
                field_option(group, spec)


def generated_dests() -> dict[str, FieldSpec]:
    """Every option `add_config_options` adds: its dest -> its field."""
    out = {s.dest: s for s in field_specs(TrainConfig) if s.name == "profile"}
    for cls, _ in _GROUPS:
        out.update({s.dest: s for s in field_specs(cls) if s.option.cli})
    return out


def profile_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The profile settings given on the command line."""
    return {s.name: getattr(args, s.dest) for s in field_specs(ProfileConfig) if getattr(args, s.dest, None) is not None}


def config_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The `make_config` overrides given on the command line (MAA2C, MATE and run fields)."""
    out = {}
    for cls in (Maa2cConfig, MateConfig, TrainConfig):
        for spec in field_specs(cls):
            if spec.option.cli and getattr(args, spec.dest, None) is not None:
                out[spec.dest] = getattr(args, spec.dest)
    return out
