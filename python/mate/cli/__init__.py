"""The ``mate`` command: one module per group of subcommands, every training option generated from
the config dataclasses (:mod:`mate.cli.options`). Building the parser imports neither torch nor
scipy; a command's implementation is imported when it runs."""

from __future__ import annotations

from mate.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
