"""Shared set-up of the end-to-end tests (a module, not a conftest.py: one here would shadow
tests/python/conftest.py, which the tests import by name)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def build_mate_rt() -> Path:
    """The debug `mate-rt` binary, built if needed (skips the test where cargo is missing)."""
    if shutil.which("cargo") is None:
        pytest.skip("cargo not available")
    subprocess.run(["cargo", "build", "-q", "-p", "mate-cli", "--bin", "mate-rt"], cwd=REPO, check=True, timeout=1800)
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "debug" / "mate-rt"
