"""Export: the team-bundle contract, reading and sealing bundles (`bundle`, no torch) and the ONNX
exporter (`onnx`, torch and onnx)."""

from __future__ import annotations

from typing import Any

__all__ = ["export_run", "export_team", "load_manifest"]


def __getattr__(name: str) -> Any:  # lazy: reading a bundle must not pay for torch
    if name in ("export_run", "export_team"):
        import importlib

        return getattr(importlib.import_module("mate.export.onnx"), name)
    if name == "load_manifest":
        from mate.export.bundle import load_manifest

        return load_manifest
    raise AttributeError(f"module 'mate.export' has no attribute {name!r}")
