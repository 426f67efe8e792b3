"""The default run folder of `mate train` / `mate fine-tune` names the run: two commands that
differ in one setting (say `--adam-eps 1e-5`) get two folders, not one folder the second run
collides with. A command with no setting changed keeps the name it always had."""

from __future__ import annotations

import types
from pathlib import Path

import pytest

pytest.importorskip("torch")

import mate.training.checkpoint as checkpoint  # noqa: E402
import mate.training.loop as loop  # noqa: E402
from mate.cli.app import main  # noqa: E402
from mate.config.train import make_config  # noqa: E402


@pytest.fixture
def run_dirs(monkeypatch, tmp_path) -> list[Path]:
    """The run folder each `mate train` / `fine-tune` would train into (nothing is trained)."""
    monkeypatch.chdir(tmp_path)
    seen: list[Path] = []

    def fake_train(cfg, run_dir, **kw):
        seen.append(Path(run_dir))
        return types.SimpleNamespace(run_dir=run_dir, global_step=0, episodes=0, steps_per_second=0.0, recent_return=None, final_eval=None)

    monkeypatch.setattr(loop, "train", fake_train)
    source = make_config("rware-tiny-2ag", "maa2c").to_dict()
    monkeypatch.setattr(checkpoint, "load_trained", lambda run: {"config": source})
    return seen


TRAIN = ["train", "--task", "rware-tiny-2ag", "--algorithm", "maa2c", "--steps", "100k", "--no-progress"]
FINE_TUNE = ["fine-tune", "--from", "runs/src", "--task", "rware-tiny-4ag", "--steps", "100k", "--no-progress"]


def test_default_train_folder_differs_with_one_override(run_dirs):
    assert main(TRAIN) == 0
    assert main([*TRAIN, "--adam-eps", "1e-5"]) == 0
    assert main([*TRAIN, "--adam-eps", "1e-3"]) == 0
    assert main([*TRAIN, "--adam-eps", "1e-5"]) == 0  # stable: the same settings, the same name
    plain, eps5, eps3, again = run_dirs
    assert plain == Path("runs/rware-tiny-2ag-maa2c-paper-s0")  # unchanged without overrides
    assert len({plain, eps5, eps3}) == 3
    assert eps5 == again
    assert eps5.name.startswith(plain.name + "-") and len(eps5.name) == len(plain.name) + 9


def test_an_override_equal_to_the_default_keeps_the_plain_name(run_dirs):
    default_eps = make_config("rware-tiny-2ag", "maa2c").profile_settings.adam_eps
    assert main(TRAIN) == 0
    assert main([*TRAIN, "--adam-eps", repr(default_eps)]) == 0
    assert run_dirs[0] == run_dirs[1]


def test_default_fine_tune_folder_differs_with_one_override(run_dirs):
    assert main(FINE_TUNE) == 0
    assert main([*FINE_TUNE, "--adam-eps", "1e-5"]) == 0
    plain, eps5 = run_dirs
    assert plain == Path("runs/rware-tiny-4ag-maa2c-finetune-s0")
    assert eps5 != plain and eps5.name.startswith(plain.name + "-")
