"""How fast `mate` answers the commands that need no training stack (help, task list).

Each command runs in a fresh interpreter, timed from before `import mate` to its answer (best of
N), beside the interpreter's own start-up (`python -c pass`, same run) as the baseline. The target
is an answer within 0.5 s on a quiet machine; `tests/python/cli/test_cli.py` checks the cause
(no torch, scipy or command implementation is imported), this prints the figures.

    .venv/bin/python benchmarks/bench_cli.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

CODE = """
import contextlib, io, sys, time
t0 = time.perf_counter()
from mate.cli.app import main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        main(sys.argv[1:])
    except SystemExit:
        pass
print(time.perf_counter() - t0)
"""
COMMANDS = [["--help"], ["train", "--help"], ["grid", "--help"], ["report", "--help"], ["tasks"]]


def wall(argv: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(argv, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    n = ap.parse_args().repeat
    base = min(wall([sys.executable, "-c", "pass"]) for _ in range(n))
    print(f"interpreter start-up (python -c pass): {base * 1000:.0f} ms wall, best of {n}")
    print(f"{'command':<22} {'mate (import + answer)':>24} {'process wall':>14} {'wall / start-up':>16}")
    for argv in COMMANDS:
        inner = min(
            float(subprocess.run([sys.executable, "-c", CODE, *argv], check=True, capture_output=True, text=True).stdout) for _ in range(n)
        )
        outer = min(wall([sys.executable, "-c", CODE, *argv]) for _ in range(n))
        print(f"{' '.join(argv):<22} {inner * 1000:>21.0f} ms {outer * 1000:>11.0f} ms {outer / base:>15.1f}x")


if __name__ == "__main__":
    main()
