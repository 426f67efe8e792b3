"""The `mate export` subcommand: a training run folder → a team bundle (see `models/README.md`).

`mate.cli.build_parser` calls `register(subparsers)`. Errors are `ExportError` / `TrainingError`
(both `MateError`), which the CLI prints as `mate: error: ...` with exit code 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mate.cli import types as ct
from mate.export.bundle import DEFAULT_OPSET, EXPORT_OPSETS

MIN_OPSET, MAX_OPSET = EXPORT_OPSETS.start, EXPORT_OPSETS.stop - 1
"""Opsets `mate export` accepts (`mate.export.bundle.EXPORT_OPSETS`, torch-free)."""


def cmd_export(args: argparse.Namespace) -> int:
    from mate.export.onnx import export_run

    bundle = export_run(args.run_dir, args.out, opset=args.opset, overwrite=args.force)
    man = bundle.manifest
    print(
        f"wrote {bundle.path}: {man['variant']} team of {man['n_agents']} agents for {man['task']} "
        f"(step {man['provenance']['step']}), {len(man['models'])} models, opset {man['opset']}"
    )
    for m in man["models"]:
        who = f" agent {m['agent']}" if "agent" in m else ""
        print(f"  {m['file']:<16} {m['role']}{who}  sha256 {bundle.hashes[m['file']][:16]}…")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `export` to the `mate` command's subparsers (without importing torch)."""
    p = subparsers.add_parser("export", help="export a trained team to ONNX (a bundle mate-rt and the Rust runtime load)")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="training run folder (or its checkpoint.pt)")
    p.add_argument("--out", type=ct.folder, required=True, metavar="DIR", help="bundle folder to write, e.g. models/NAME")
    p.add_argument(
        "--opset",
        type=ct.count(MIN_OPSET, MAX_OPSET),
        default=DEFAULT_OPSET,
        help=f"ONNX opset {MIN_OPSET}-{MAX_OPSET} (default {DEFAULT_OPSET})",
    )
    p.add_argument("--force", action="store_true", help="replace a previous team bundle in --out (any other non-empty folder is refused)")
    p.set_defaults(func=cmd_export)
