"""Comparing two run folders file by file: the CSV logs byte for byte, config.json and
summary.json as JSON (wall-clock fields and the folder's own path aside), and the checkpoints'
payloads value by value (tensors with `torch.equal`, dtypes and shapes included)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

LOGS = ("episodes.csv", "eval.csv", "metrics.csv", "diagnostics.csv")
TIMING = {"wall_time", "steps_per_second", "run_dir", "exported_at", "elapsed", "seconds"}


def _strip(obj: Any, root: str | None = None) -> Any:
    if isinstance(obj, dict):
        return {k: _strip(v, root) for k, v in obj.items() if k not in TIMING}
    if isinstance(obj, list):
        return [_strip(v, root) for v in obj]
    if isinstance(obj, str) and root:
        return obj.replace(root, "<ROOT>")
    return obj


def _values_equal(a: Any, b: Any, where: str, out: list[str], roots: tuple[str, str] | None = None) -> None:
    import numpy as np
    import torch

    if len(out) > 5:
        return
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        if not (isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor)):
            out.append(f"{where}: tensor vs {type(b).__name__}")
        elif a.dtype != b.dtype or a.shape != b.shape or not torch.equal(a, b):
            if a.dtype == b.dtype and a.shape == b.shape and a.is_floating_point():
                diff = (a.double() - b.double()).abs().max().item()
                out.append(f"{where}: tensors differ (max |diff| {diff:.3g})")
            else:
                out.append(f"{where}: tensors differ ({a.dtype}{tuple(a.shape)} vs {b.dtype}{tuple(b.shape)})")
        return
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if (
            not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray))
            or a.dtype != b.dtype
            or a.shape != b.shape
            or not np.array_equal(a, b)
        ):
            out.append(f"{where}: arrays differ")
        return
    if isinstance(a, dict) and isinstance(b, dict):
        keys_a = {k for k in a if k not in TIMING}
        keys_b = {k for k in b if k not in TIMING}
        if keys_a != keys_b:
            out.append(f"{where}: keys differ {sorted(map(str, keys_a ^ keys_b))[:5]}")
        for k in sorted(keys_a & keys_b, key=str):
            _values_equal(a[k], b[k], f"{where}.{k}", out, roots)
        return
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        if len(a) != len(b) or type(a) is not type(b):
            out.append(f"{where}: {type(a).__name__}[{len(a)}] vs {type(b).__name__}[{len(b)}]")
            return
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _values_equal(x, y, f"{where}[{i}]", out, roots)
        return
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return
    if roots and isinstance(a, str) and isinstance(b, str):
        a, b = a.replace(roots[0], "<ROOT>"), b.replace(roots[1], "<ROOT>")
    if type(a) is not type(b) or a != b:
        out.append(f"{where}: {str(a)[:60]!r} vs {str(b)[:60]!r}")


def load_payload(path: Path) -> dict:
    from mate.training.checkpoint import load_checkpoint

    return load_checkpoint(path)


def compare_runs(base: Path, other: Path, *, checkpoint: bool = True, roots: tuple[Path, Path] | None = None) -> list[str]:
    """The differences between two run folders (empty: equal). `roots`: the two folders above
    them whose paths may appear in the files (a fine-tune's init_from), compared as <ROOT>."""
    r = (str(roots[0]), str(roots[1])) if roots else None
    diffs: list[str] = []
    for name in LOGS:
        a, b = base / name, other / name
        if a.exists() != b.exists():
            diffs.append(f"{name}: {'missing' if not b.exists() else 'extra'}")
        elif a.exists() and a.read_bytes() != b.read_bytes():
            la, lb = a.read_text().splitlines(), b.read_text().splitlines()
            first = next((i for i, (x, y) in enumerate(zip(la, lb, strict=False)) if x != y), min(len(la), len(lb)))
            diffs.append(f"{name}: differs ({len(la)} vs {len(lb)} lines; first difference at line {first + 1})")
    for name in ("config.json", "summary.json"):
        a, b = base / name, other / name
        if a.exists() != b.exists():
            diffs.append(f"{name}: {'missing' if not b.exists() else 'extra'}")
            continue
        if not a.exists():
            continue
        try:
            ja, jb = _strip(json.loads(a.read_text()), r[0] if r else None), _strip(json.loads(b.read_text()), r[1] if r else None)
        except ValueError as err:
            diffs.append(f"{name}: unreadable ({err})")
            continue
        if ja != jb:
            keys = (
                sorted(k for k in set(ja) | set(jb) if ja.get(k) != jb.get(k)) if isinstance(ja, dict) and isinstance(jb, dict) else ["?"]
            )
            diffs.append(f"{name}: differs at {keys[:5]}")
    if checkpoint:
        a, b = base / "checkpoint.pt", other / "checkpoint.pt"
        if not b.exists():
            diffs.append("checkpoint.pt: missing")
        else:
            try:
                pa, pb = load_payload(a), load_payload(b)
            except Exception as err:  # a checkpoint that does not load is a difference
                diffs.append(f"checkpoint.pt: does not load ({type(err).__name__}: {err})")
            else:
                out: list[str] = []
                _values_equal(pa, pb, "checkpoint", out, r)
                diffs += out
    leftovers = sorted(p.name for p in other.iterdir() if p.name == ".lock" or p.name.endswith(".tmp")) if other.exists() else []
    if leftovers:
        diffs.append(f"left behind: {leftovers}")
    return diffs
