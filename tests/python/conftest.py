"""Shared helpers for the environment tests (API, PettingZoo, properties, differential, golden).

Nothing here imports ``mate`` at module level: the training tests must still collect when the
compiled extension is missing.
"""

from __future__ import annotations

import gzip
import itertools
import json
import multiprocessing as mp
import os
import uuid
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]

# Every task of the paper: id -> (agents, obs dim, actions, episode limit, variants).
PAPER_TASKS: dict[str, tuple[int, int, int, int, int]] = {
    "rware-tiny-2ag": (2, 131, 5, 500, 8),
    "rware-tiny-4ag": (4, 131, 5, 500, 8),
    "rware-small-2ag": (2, 131, 5, 500, 8),
    "rware-small-4ag": (4, 131, 5, 500, 8),
    "rware-corridor-2ag": (2, 131, 5, 500, 8),
    "rware-corridor-4ag": (4, 131, 5, 500, 8),
    "rware-wide-onesided": (2, 131, 5, 500, 16),
    "rware-wide-both": (2, 131, 5, 500, 8),
    "lbf-8x8-2p-2f": (2, 75, 6, 50, 1),
    "lbf-8x8-4p-4f": (4, 75, 6, 50, 1),
    "lbf-10x10-2p-2f-coop": (2, 75, 6, 50, 1),
    "lbf-10x10-4p-2f-coop": (4, 75, 6, 50, 1),
    "lbf-15x15-2p-4f": (2, 75, 6, 50, 1),
    "lbf-15x15-2p-2f-pen": (2, 75, 6, 50, 1),
    "lbf-15x15-4p-6f": (4, 75, 6, 50, 1),
    "lbf-15x15-4p-4f-pen": (4, 75, 6, 50, 1),
    "bpush-small-2ag": (2, 166, 4, 50, 1),
    "bpush-small-pen-2ag": (2, 166, 4, 50, 1),
    "bpush-medium-2ag": (2, 166, 4, 50, 1),
    "bpush-medium-pen-2ag": (2, 166, 4, 50, 1),
    "bpush-large-2ag": (2, 166, 4, 50, 1),
    "mpe-navigation-pen1": (3, 14, 5, 25, 1),
    "mpe-navigation-pen5": (3, 14, 5, 25, 1),
    "mpe-navigation-pen50": (3, 14, 5, 25, 1),
}

_counter = itertools.count()


def unique_task_id(prefix: str) -> str:
    """A task id that no other registration in this process uses (the registry is process-wide)."""
    return f"{prefix}-{os.getpid()}-{next(_counter)}-{uuid.uuid4().hex[:8]}"


GOLDEN_IN_REPO = REPO_ROOT / "tests" / "golden"


def golden_dir() -> Path:
    """``$MATE_GOLDEN_DIR`` if set, else the fixtures kept in the repository (``tests/golden``,
    schema in its README)."""
    env = os.environ.get("MATE_GOLDEN_DIR")
    return Path(env) if env else GOLDEN_IN_REPO


def golden_files(folder: Path) -> list[str]:
    """The fixture names in ``folder`` as ``*.json`` names, whether stored gzip-compressed
    (``*.json.gz``, as in the repository) or plain; sorted, without duplicates."""
    if not folder.is_dir():
        return []
    names = {p.name.removesuffix(".gz") for p in folder.iterdir() if p.name.endswith((".json", ".json.gz"))}
    return sorted(names)


def load_golden(folder: Path, name: str) -> dict:
    """Parse fixture ``name`` (e.g. ``"lbf-8x8-2p-2f.json"``) from ``folder``: ``name.gz`` if
    present, else the plain file."""
    gz = folder / f"{name}.gz"
    if gz.is_file():
        with gzip.open(gz, "rt", encoding="utf-8") as f:
            return json.load(f)
    return json.loads((folder / name).read_text(encoding="utf-8"))


def random_actions(rng: np.random.Generator, n_agents: int, n_actions: int) -> np.ndarray:
    return rng.integers(0, n_actions, size=n_agents, dtype=np.int64)


def snapshot(core_env) -> dict:
    """Full state of a ``mate._core.Env`` (generator included), for unchanged-state checks."""
    return core_env.get_state()


START_METHOD = mp.get_start_method(allow_none=True)
"""The multiprocessing start method of the session, read before any test module is collected.
Importing torchrl (at collection of the interop tests) makes "spawn" the global method."""


@pytest.fixture(autouse=True)
def _session_start_method():
    """Every test runs, and leaves the session, with the session's start method, whatever an
    import (torchrl's) or a test set."""
    if mp.get_start_method(allow_none=True) != START_METHOD:
        mp.set_start_method(START_METHOD, force=True)
    yield
    if mp.get_start_method(allow_none=True) != START_METHOD:
        mp.set_start_method(START_METHOD, force=True)


@pytest.fixture
def tmp_task_id():
    """A factory of fresh task ids."""
    return unique_task_id


def import_lbforaging_env():
    """``lbforaging.foraging.environment`` (PyPI lbforaging 1.1.1) without running the package's
    ``__init__``, which registers ~100k gym ids and takes minutes under gym 0.26. Returns the module,
    or raises ImportError."""
    import importlib
    import importlib.util
    import sys
    import types
    import warnings

    if "lbforaging" not in sys.modules:
        spec = importlib.util.find_spec("lbforaging")
        if spec is None or not spec.submodule_search_locations:
            raise ImportError("lbforaging is not installed")
        pkg = types.ModuleType("lbforaging")
        pkg.__path__ = list(spec.submodule_search_locations)
        # A real spec, so that importlib.util.find_spec("lbforaging") keeps working for other
        # libraries in the same process (torchrl probes for it at import).
        pkg.__spec__ = spec
        sys.modules["lbforaging"] = pkg
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return importlib.import_module("lbforaging.foraging.environment")
