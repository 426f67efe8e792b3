"""The config is the CLI: every config field is an option of `mate train` (and of the other
training commands), with the field's default, choices and range; the parser and
`TrainConfig.validate` refuse the same values."""

from __future__ import annotations

import dataclasses

import pytest

from mate.cli import app, options
from mate.config import Maa2cConfig, MateConfig, ProfileConfig, TrainConfig, field_specs, make_config
from mate.config.fields import check
from mate.errors import TrainingError

NESTED = {"profile_settings", "maa2c", "mate"}
SET_BY_COMMAND = {"init_from": "fine-tune --from"}


def _parser_dests(command: str) -> set[str]:
    parser = app.build_parser()
    sub = parser._subparsers._group_actions[0].choices[command]  # type: ignore[union-attr]
    return {a.dest for a in sub._actions}


@pytest.mark.parametrize("cls", [TrainConfig, Maa2cConfig, MateConfig, ProfileConfig])
def test_every_field_has_an_option(cls: type) -> None:
    specs = {s.name: s for s in field_specs(cls)}
    for f in dataclasses.fields(cls):
        if f.name in NESTED:
            continue
        assert f.name in specs, f"{cls.__name__}.{f.name} declares no option(help=...)"
    train = _parser_dests("train")
    for spec in specs.values():
        if spec.name in SET_BY_COMMAND:
            assert "source" in _parser_dests("fine-tune")
            continue
        assert spec.dest in train, f"`mate train` has no --{spec.flag} for {cls.__name__}.{spec.name}"


@pytest.mark.parametrize("command", ["fine-tune", "table1-row", "grid"])
def test_other_training_commands_have_every_generated_option(command: str) -> None:
    assert set(options.generated_dests()) <= _parser_dests(command)


def test_help_shows_defaults_from_the_fields_and_presets(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        app.main(["train", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "--kl-coef KL_COEF β, the weight of the KL term (default: 0.1)" in out
    assert "(default: paper linear; reference mlp)" in out  # --mixer-architecture, from the profiles
    assert "rware 0.0005, lbf 0.0003" in out  # --lr, from the family presets


def test_every_field_is_settable_and_reaches_the_config() -> None:
    args = app.build_parser().parse_args(
        ["train", "--kl-coef", "0.5", "--actor-hidden", "32", "--mate-max-grad-norm", "2", "--tau", "0.1", "--value-coef", "0.25"]
        + ["--max-grad-norm", "1", "--mixer-architecture", "mlp", "--no-tensorboard", "--torch-threads", "2", "--frozen"]
    )
    cfg = make_config(args.task, args.algorithm, profile_overrides=options.profile_overrides(args), **options.config_overrides(args))
    assert (cfg.mate.kl_coef, cfg.maa2c.actor_hidden, cfg.mate.max_grad_norm, cfg.maa2c.tau) == (0.5, 32, 2.0, 0.1)
    assert (cfg.maa2c.value_coef, cfg.maa2c.max_grad_norm, cfg.profile_settings.mixer_architecture) == (0.25, 1.0, "mlp")
    assert (cfg.tensorboard, cfg.torch_threads, cfg.mate.frozen) == (False, 2, True)


def _values_the_parser_refuses(spec) -> list[str]:
    o = spec.option
    bad = []
    if o.low is not None:
        bad.append(str(o.low) if o.positive else str(o.low - 1))
    if o.high is not None:
        bad.append(str(o.high * 2 + 1))
    return bad


@pytest.mark.parametrize(
    "spec",
    [
        s
        for cls in (Maa2cConfig, MateConfig, TrainConfig, ProfileConfig)
        for s in field_specs(cls)
        if s.option.cli and s.base in (int, float)
    ],
    ids=lambda s: s.dest,
)
def test_parser_and_validate_refuse_the_same_numbers(spec, capsys: pytest.CaptureFixture[str]) -> None:
    for text in _values_the_parser_refuses(spec):
        with pytest.raises(SystemExit) as info:
            app.build_parser().parse_args(["train", f"--{spec.flag}", text])
        assert info.value.code == 2
        assert f"--{spec.flag}" in capsys.readouterr().err
        value = spec.base(float(text))
        with pytest.raises(TrainingError, match=spec.dest):
            check(spec, value, spec.dest)
    check(spec, spec.default, spec.dest)  # the default is valid
