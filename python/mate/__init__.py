"""MATE-RL: multi-agent task embeddings for teamwork adaptation.

Train in Python, deploy in Rust, meet at ONNX. This package holds the Python half: the
environments (compiled from Rust, in :mod:`mate.envs`), and training, export and reports.

`mate.envs` (numpy, gymnasium, pettingzoo) and `__version__` (the compiled module) are loaded on
first use, so that `mate --help` does not pay for them.
"""

from __future__ import annotations

import importlib
from typing import Any

from mate import errors
from mate.errors import MateError

__all__ = ["MateError", "__version__", "envs", "errors"]


def __getattr__(name: str) -> Any:
    if name == "envs":
        return importlib.import_module("mate.envs")
    if name == "__version__":
        from mate._core import __version__

        return __version__
    raise AttributeError(f"module 'mate' has no attribute {name!r}")
