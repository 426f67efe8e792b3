"""The `mate rt` subcommand: `mate rt ARGS...` runs the Rust runtime, `mate-rt ARGS...`, with
the binary found for the user (`mate.export.runtime.find_mate_rt`) and `ORT_DYLIB_PATH` set to
the `onnxruntime` wheel's library when it is installed and the variable is unset. Every argument
after `rt` goes to `mate-rt` unchanged (`mate rt --help` is mate-rt's help); `--tasks-file`s
given to `mate` before `rt` are passed on too. The exit code is mate-rt's.
"""

from __future__ import annotations

import argparse
import subprocess

COMMAND = "rt"


def cmd_rt(args: argparse.Namespace) -> int:
    from mate.export.runtime import find_mate_rt, runtime_environment

    binary = find_mate_rt()
    forwarded = [x for path in args.tasks_file for x in ("--tasks-file", str(path))]
    proc = subprocess.Popen([str(binary), *forwarded, *args.rt_args], env=runtime_environment())
    while True:
        try:
            return proc.wait()
        except KeyboardInterrupt:
            # Ctrl-C reached mate-rt too (same process group): wait for it to end on its own
            continue


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `rt` to the `mate` command's subparsers."""
    p = subparsers.add_parser(
        COMMAND,
        add_help=False,
        help="run the Rust runtime: `mate rt ARGS` is `mate-rt ARGS` (eval, embed, render, inspect, tasks; `mate rt --help`)",
        usage="mate rt [MATE-RT ARGUMENTS...]",
    )
    p.set_defaults(func=cmd_rt, rt_args=[])
