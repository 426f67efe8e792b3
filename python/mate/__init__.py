"""MATE-RL: multi-agent task embeddings for teamwork adaptation.

Train in Python, deploy in Rust, meet at ONNX. This package holds the Python half: the
environments (compiled from Rust, in :mod:`mate.envs`), and training, export and reports.
"""

from __future__ import annotations

from mate import envs, errors
from mate._core import __version__
from mate.errors import MateError

__all__ = ["MateError", "__version__", "envs", "errors"]
