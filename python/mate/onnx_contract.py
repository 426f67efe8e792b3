"""Constants of the team-bundle contract (`models/README.md`), importable without torch or onnx.

`mate.export` writes bundles with them; `mate export --help` shows them without importing the
exporter (which imports torch).
"""

from __future__ import annotations

__all__ = ["BUNDLE_FORMAT", "DEFAULT_OPSET", "EXPORT_OPSETS", "MANIFEST_NAME", "METADATA_KEYS"]

BUNDLE_FORMAT = 1
"""Version of the bundle contract in `models/README.md`; bumped on any incompatible change."""
DEFAULT_OPSET = 17
EXPORT_OPSETS = range(9, 22)
"""ONNX opsets `mate export` writes: 9 to 21. Below 9 the TorchScript exporter turns the weights
into graph inputs (which the contract forbids); above 21 the Rust runtime's native backend stops
(`mate_runtime::SUPPORTED_OPSETS` is 7..=21). `tests/python/test_export.py` exports both ends."""
MANIFEST_NAME = "manifest.json"
METADATA_KEYS = ("mate.format", "mate.format_version", "mate.task", "mate.variant", "mate.role", "mate.agent", "mate.manifest_sha256")
"""The `metadata_props` keys of every exported model (`mate.agent` only on per-agent models)."""
