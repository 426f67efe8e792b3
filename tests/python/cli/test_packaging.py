"""Packaging: the extras of pyproject.toml, and the wheel installed into fresh virtual envs.

The slow test builds the wheel (`maturin build`, reusing the cargo build cache), makes two fresh
venvs and installs the wheel into each with pip, offline: one with only the base dependencies
(every `--help`, `mate tasks`, and the missing-extra messages), one with the `train` extra
(`mate tasks` and a 2k-step `mate train`). The dependencies are not downloaded again: the
distributions that the install needs (and nothing else) are linked into the fresh venv from this
one, so pip finds them installed, and a command importing anything outside its extra fails.
"""

from __future__ import annotations

import importlib.metadata as md
import os
import re
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
import tomllib

from mate import _extras
from mate.cli import app as cli

REPO = Path(__file__).resolve().parents[3]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
IMPORT_TO_DIST = {"sklearn": "scikit-learn", "PIL": "pillow", "stable_baselines3": "stable-baselines3", "pygame": "pygame-ce"}


def _name(req: str) -> str:
    return re.split(r"[\s<>=!~;\[]", req.strip(), maxsplit=1)[0].lower().replace("_", "-")


def _pins(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            name = name.split("[", 1)[0]  # `ray[rllib]==2.60.0` pins ray
            out[name.strip().lower().replace("_", "-")] = version.strip()
    return out


def test_extras_cover_what_each_command_imports() -> None:
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert {"train", "export", "analysis", "interop", "render", "dev"} <= set(extras)
    for extra, modules in _extras.EXTRA_MODULES.items():
        declared = {_name(r) for r in extras[extra]}
        for module in modules:
            assert IMPORT_TO_DIST.get(module, module).lower() in declared, (extra, module)
    for command, (extra, modules) in cli.COMMAND_NEEDS.items():
        assert set(modules) <= set(_extras.EXTRA_MODULES[extra]), command


def test_requirement_files_pin_versions_that_satisfy_pyproject() -> None:
    from packaging.requirements import Requirement

    extras = PYPROJECT["project"]["optional-dependencies"]
    for extra in ("train", "export", "analysis", "interop", "render", "dev"):
        pins = _pins(REPO / "requirements" / f"{extra}.txt")
        for text in extras[extra]:
            req = Requirement(text)
            if req.name == "mate-rl":
                continue
            name = req.name.lower()
            pinned = pins.get(name) or _pins(REPO / "requirements" / "train.txt").get(name)
            assert pinned, f"{name} of extra {extra} is not pinned in requirements/{extra}.txt"
            assert req.specifier.contains(pinned, prereleases=True), (extra, name, pinned, str(req.specifier))
    dev = _pins(REPO / "requirements" / "dev.txt")
    for text in PYPROJECT["project"]["dependencies"]:
        req = Requirement(text)
        assert req.specifier.contains(dev[req.name.lower()]), text


# ---------------------------------------------------------------------------------------------
# the wheel in fresh venvs


def _closure(requirements: list[str]) -> set[str]:
    """The distributions of this venv that `requirements` need, recursively (markers evaluated,
    extras followed)."""
    from packaging.requirements import Requirement

    done: dict[str, set[str]] = {}
    todo = [(Requirement(r), ("",)) for r in requirements]
    while todo:
        req, parent_extras = todo.pop()
        if req.marker is not None and not any(req.marker.evaluate({"extra": e}) for e in parent_extras):
            continue
        key = req.name.lower().replace("_", "-")
        wanted = set(req.extras)
        if key in done and wanted <= done[key]:
            continue
        done[key] = done.get(key, set()) | wanted
        dist = md.distribution(req.name)
        todo += [(Requirement(r), ("", *sorted(done[key]))) for r in dist.requires or []]
    return set(done)


def _project_requirements(extras: tuple[str, ...]) -> list[str]:
    out = list(PYPROJECT["project"]["dependencies"])
    for e in extras:
        out += PYPROJECT["project"]["optional-dependencies"][e]
    return out


def _link_distributions(names: set[str], site: Path) -> None:
    """Symlink each distribution's top-level files and its metadata into `site`."""
    here = Path(sysconfig.get_paths()["purelib"])
    tops: set[str] = set()
    for name in names:
        dist = md.distribution(name)
        for f in dist.files or []:
            parts = Path(f).parts
            if parts and parts[0] not in ("..", "__pycache__") and not parts[0].endswith(".pth"):
                tops.add(parts[0])
    for top in sorted(tops):
        src = here / top
        if src.exists() and not (site / top).exists():
            (site / top).symlink_to(src)


def _venv(root: Path, names: set[str]) -> Path:
    subprocess.run([sys.executable, "-m", "venv", str(root)], check=True, timeout=300)
    py = root / "bin" / "python"
    site = Path(
        subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], check=True, capture_output=True, text=True
        ).stdout.strip()
    )
    _link_distributions(names, site)
    return py


def _run(py: Path, *args: str, cwd: Path, timeout: int = 300) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(py), *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    maturin = shutil.which("maturin") or str(Path(sys.executable).parent / "maturin")
    if not Path(maturin).exists():
        pytest.skip("maturin is not installed (requirements/dev.txt)")
    out = tmp_path_factory.mktemp("wheels")
    res = subprocess.run(
        [maturin, "build", "--release", "--quiet", "--interpreter", sys.executable, "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=1500,
    )
    assert res.returncode == 0, res.stderr[-4000:]
    wheels = list(out.glob("mate_rl-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


@pytest.mark.slow
def test_base_install_answers_help_and_names_missing_extras(wheel: Path, tmp_path: Path) -> None:
    py = _venv(tmp_path / "base", _closure(_project_requirements(())))
    res = _run(
        py,
        "-m",
        "pip",
        "install",
        "--no-index",
        "--find-links",
        str(wheel.parent),
        "--disable-pip-version-check",
        "-q",
        "mate-rl",
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    mate = py.parent / "mate"
    assert _run(py, "-c", "import torch", cwd=tmp_path).returncode != 0  # really absent
    assert _run(py, "-c", "import scipy", cwd=tmp_path).returncode != 0
    for argv in [["--help"], *[[c, "--help"] for c in sorted(cli.COMMAND_NEEDS)], ["demo", "--help"], ["tasks"], ["presets"]]:
        res = _run(mate, *argv, cwd=tmp_path)
        assert res.returncode == 0, (argv, res.stderr)
        assert "Traceback" not in res.stderr
    for argv, extra in (
        (["report", "x"], "analysis"),
        (["train", "--steps", "1k"], "train"),
        (["export", "r", "--out", "o"], "export"),
        (["tsne", "f", "--task", "t"], "analysis"),
    ):
        res = _run(mate, *argv, cwd=tmp_path)
        assert res.returncode == 2, (argv, res.stdout, res.stderr)
        assert res.stderr.startswith("mate: error: ") and f"pip install 'mate-rl[{extra}]'" in res.stderr, res.stderr
        assert res.stderr.count("\n") == 1


@pytest.mark.slow
def test_train_install_runs_tasks_and_a_short_training_run(wheel: Path, tmp_path: Path) -> None:
    py = _venv(tmp_path / "train", _closure(_project_requirements(("train",))))
    res = _run(
        py,
        "-m",
        "pip",
        "install",
        "--no-index",
        "--find-links",
        str(wheel.parent),
        "--disable-pip-version-check",
        "-q",
        "mate-rl[train]",
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    assert _run(py, "-c", "import scipy", cwd=tmp_path).returncode != 0  # the analysis extra is not there
    mate = py.parent / "mate"
    res = _run(mate, "tasks", cwd=tmp_path)
    assert res.returncode == 0 and "lbf-8x8-2p-2f" in res.stdout, res.stderr
    run = tmp_path / "run"
    res = _run(
        mate,
        "train",
        "--task",
        "lbf-8x8-2p-2f",
        "--steps",
        "2k",
        "--seed",
        "0",
        "--run-dir",
        str(run),
        "--no-progress",
        "--no-tensorboard",
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "2000 steps" in res.stdout, res.stdout
    assert (run / "summary.json").is_file() and (run / "checkpoint.pt").is_file()
