"""What a config field says about itself: its help, range and command-line spelling.

Every option of `mate train`, `fine-tune`, `table1-row` and `grid` is a field of the training
dataclasses (:mod:`mate.config.train`, :mod:`mate.config.profile`). A field declares, once, in
:func:`option`:

- its default (the dataclass default),
- its help text (shown by ``--help`` and in the dataclass's documentation),
- its range (``low``/``high``; ``positive`` for an open lower bound at 0, ``finite`` for floats),
- its kind when the type alone does not say it (``steps``: `5M`, `100k`; ``seed``),
- its flag, when it is not ``--<field-name>`` (e.g. ``--mate-lr`` for `MateConfig.lr`).

Choices come from the field's ``Literal[...]`` annotation. :func:`check` validates a value with
the same facts, so the parser (:mod:`mate.cli.options`) and ``TrainConfig.validate`` cannot
disagree. Nothing here imports torch: the parser is built from these on every `mate` call.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from typing import Any, Literal

from mate.errors import TrainingError

__all__ = ["FieldSpec", "Option", "check", "check_all", "describe_range", "field_specs", "option"]


@dataclass(frozen=True)
class Option:
    """The metadata of one config field (see the module docstring)."""

    help: str
    low: float | None = None
    high: float | None = None
    positive: bool = False
    """The value must be > `low` (an open lower bound), e.g. learning rates."""
    kind: Literal["plain", "steps", "seed"] = "plain"
    flag: str | None = None
    """The command-line name without dashes (default: the field name with `-` for `_`)."""
    cli: bool = True
    """False: not a command-line option (set by the program, e.g. the resolved profile)."""
    choices: tuple[Any, ...] | None = None
    """The valid values of a `str` field whose choices are listed elsewhere (a registry)."""
    preset: str | None = None
    """Where the default comes from when it is not the dataclass default (shown in `--help`)."""


def option(
    default: Any = dataclasses.MISSING,
    *,
    help: str,  # noqa: A002 - the field's help text, as argparse names it
    default_factory: Any = dataclasses.MISSING,
    **meta: Any,
) -> Any:
    """A dataclass field carrying an :class:`Option`."""
    info = Option(help=help, **meta)
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata={"mate": info})
    return dataclasses.field(default=default, metadata={"mate": info})


@dataclass(frozen=True)
class FieldSpec:
    """A config field with its resolved type: what the parser and the validator read."""

    name: str
    owner: type
    option: Option
    type: Any
    """The resolved annotation (`int`, `float`, `bool`, `str`, `str | None`, a `Literal`)."""
    default: Any

    @property
    def choices(self) -> tuple[Any, ...] | None:
        if self.option.choices is not None:
            return self.option.choices
        return typing.get_args(self.type) if typing.get_origin(self.type) is Literal else None

    @property
    def base(self) -> type:
        """The scalar type: int, float, bool or str (Literal choices: their common type)."""
        if self.choices is not None:
            return type(self.choices[0])
        args = [a for a in typing.get_args(self.type) if a is not type(None)]
        return args[0] if args else self.type

    @property
    def optional(self) -> bool:
        return type(None) in typing.get_args(self.type)

    @property
    def flag(self) -> str:
        return self.option.flag or self.name.replace("_", "-")

    @property
    def dest(self) -> str:
        """The option's key in `make_config(**overrides)` and on the parsed arguments."""
        return self.flag.replace("-", "_")


_SPECS: dict[type, tuple[FieldSpec, ...]] = {}


def field_specs(cls: type) -> tuple[FieldSpec, ...]:
    """The fields of dataclass `cls` that carry an :class:`Option`, in declaration order."""
    if cls in _SPECS:
        return _SPECS[cls]
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        info = f.metadata.get("mate")
        if info is None:
            continue
        default = f.default if f.default is not dataclasses.MISSING else None
        out.append(FieldSpec(f.name, cls, info, hints[f.name], default))
    _SPECS[cls] = tuple(out)
    return _SPECS[cls]


def describe_range(spec: FieldSpec) -> str | None:
    """The allowed values in words (`between 1 and 65536`, `in (0, 1]`, `>= 0`), or None."""
    o = spec.option
    if o.low is None and o.high is None:
        return None
    if spec.base is int:
        return f"between {o.low:g} and {o.high:g}" if o.high is not None else f">= {o.low:g}"
    if o.high is None:
        return f"a positive finite number (> {o.low:g})" if o.positive else f"a finite number >= {o.low:g}"
    return f"in {'(' if o.positive else '['}{o.low:g}, {o.high:g}]"


def check(spec: FieldSpec, value: Any, name: str | None = None) -> None:
    """Raise `TrainingError` when `value` is not a valid value of the field."""
    label = name or spec.name
    if value is None and spec.optional:
        return
    choices = spec.choices
    if choices is not None:
        if value not in choices or isinstance(value, bool) != isinstance(choices[0], bool):
            raise TrainingError(f"invalid {label} {value!r}; valid: {', '.join(map(str, choices))}")
        return
    base, o = spec.base, spec.option
    if base is bool:
        if not isinstance(value, bool):
            raise TrainingError(f"invalid {label} {value!r}: must be true or false")
        return
    if base is str:
        if not isinstance(value, str):
            raise TrainingError(f"invalid {label} {value!r}: must be a string")
        return
    numeric = (int,) if base is int else (int, float)
    if isinstance(value, bool) or not isinstance(value, numeric):
        raise TrainingError(f"invalid {label} {value!r}: must be {'a whole number' if base is int else 'a number'}")
    if base is float and not math.isfinite(value):
        raise TrainingError(f"invalid {label} {value!r}: must be a finite number")
    low_ok = o.low is None or (value > o.low if o.positive else value >= o.low)
    high_ok = o.high is None or value <= o.high
    if not (low_ok and high_ok):
        raise TrainingError(f"invalid {label} {value!r}: must be {describe_range(spec)}")


def check_all(obj: Any) -> None:
    """Check every :class:`Option` field of the dataclass instance `obj` (errors name its `dest`)."""
    for spec in field_specs(type(obj)):
        check(spec, getattr(obj, spec.name), spec.dest)
