"""A finished run's trained weights (`source.pt`): what it holds, that a fine-tune from it equals
one from the full checkpoint, and that a damaged or foreign one is a clear error."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from mate.config.train import make_config
from mate.errors import TrainingError
from mate.experiments.protocol import fine_tune_config
from mate.training.checkpoint import encode_checkpoint, load_trained, read_checkpoint, source_payload
from mate.training.loop import train

TINY = {"eval_episodes": 2, "eval_interval": 0, "log_interval": 10**9, "tensorboard": False}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished Cen-MATE run under the paper profile and a MAA2C run under the reference profile."""
    root = tmp_path_factory.mktemp("source-weights")
    train(make_config("lbf-8x8-2p-2f", "cen-mate", total_steps=600, seed=1, **TINY), root / "cen")
    train(make_config("lbf-8x8-2p-2f", "maa2c", profile="reference", total_steps=600, seed=1, **TINY), root / "ref")
    return root


def test_source_holds_the_weights_and_summary_only(runs: Path) -> None:
    full = read_checkpoint(runs / "cen" / "checkpoint.pt")
    src = read_checkpoint(runs / "cen" / "source.pt")
    assert sorted(src) == ["agent", "config", "env_spec", "kind", "mate", "summary"]
    assert encode_checkpoint(src) == encode_checkpoint(source_payload(full))  # bit for bit
    assert (runs / "cen" / "source.pt").stat().st_size < 0.5 * (runs / "cen" / "checkpoint.pt").stat().st_size
    # the reference profile restores the MAA2C optimiser in fine-tuning: its weights file keeps it
    assert "optimiser" in read_checkpoint(runs / "ref" / "source.pt")


def test_fine_tuning_from_the_weights_alone_equals_fine_tuning_from_the_checkpoint(runs: Path, tmp_path: Path) -> None:
    alone = tmp_path / "alone"
    alone.mkdir()
    for name in ("config.json", "summary.json", "source.pt"):
        shutil.copy(runs / "cen" / name, alone / name)
    assert load_trained(alone)["kind"] == "trained-weights"
    for src, out in ((runs / "cen", tmp_path / "from-checkpoint"), (alone, tmp_path / "from-weights")):
        train(fine_tune_config(src, "lbf-10x10-2p-2f-coop", total_steps=600, seed=2, **TINY), out)
    for name in ("episodes.csv", "eval.csv", "metrics.csv"):
        assert (tmp_path / "from-checkpoint" / name).read_bytes() == (tmp_path / "from-weights" / name).read_bytes(), name


def test_a_fine_tune_that_restores_the_optimiser_needs_it_in_the_weights(runs: Path, tmp_path: Path) -> None:
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(runs / "cen" / "source.pt", alone / "source.pt")
    cfg = fine_tune_config(alone, "lbf-10x10-2p-2f-coop", total_steps=600, profile_overrides={"finetune_load_optimiser": True}, **TINY)
    with pytest.raises(TrainingError, match="without the optimiser state.*--no-finetune-load-optimiser"):
        train(cfg, tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda p: p.update(kind="something-else"), "its kind is 'something-else'"),
        (lambda p: p.pop("agent"), "it lacks agent"),
        (lambda p: p.update(rng={}), "sections mate train does not write: rng"),
        (lambda p: p["agent"].update({next(iter(p["agent"])): p["agent"][next(iter(p["agent"]))] * float("nan")}), "non-finite"),
        (lambda p: p.pop("mate"), "lacks MATE weights"),
    ],
)
def test_a_damaged_weights_file_is_a_clear_error(runs: Path, tmp_path: Path, edit, message: str) -> None:
    payload = read_checkpoint(runs / "cen" / "source.pt")
    edit(payload)
    bad = tmp_path / "source.pt"
    bad.write_bytes(encode_checkpoint(payload))
    with pytest.raises(TrainingError, match=message):
        load_trained(bad)
