"""The ``mate`` command: one module per group of subcommands, every training option generated from
the config dataclasses (:mod:`mate.cli.options`). Building the parser imports neither torch nor
scipy; a command's implementation is imported when it runs."""

from __future__ import annotations

import sys

from mate.cli.app import build_parser
from mate.cli.app import main as _app_main

__all__ = ["build_parser", "main"]


def main(argv: list[str] | None = None) -> int:
    """Run `mate` with `argv` (default: the process's arguments); returns the exit code.

    An argument that is not valid UTF-8 text (bytes the locale could not decode, which Python
    keeps as lone surrogates) is refused here, before any command runs: mate writes its arguments
    into UTF-8 files (config.json, summary.json, checkpoints, reports, the task registry) and
    they failed there with UnicodeEncodeError tracebacks, some after a whole training run. The
    arguments of `mate rt` go to mate-rt unchecked (it takes any path)."""
    from mate.cli.app import split_argv

    args = list(sys.argv[1:] if argv is None else argv)
    mine, _ = split_argv(args)
    for a in mine:
        try:
            a.encode("utf-8")
        except UnicodeEncodeError:
            shown = a.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
            print(
                f"mate: error: argument '{shown}' is not valid UTF-8 text; mate records its arguments in UTF-8 files "
                "(configs, logs, reports), so pass paths and names of UTF-8 characters",
                file=sys.stderr,
            )
            return 2
    return _app_main(args)
