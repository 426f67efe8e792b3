"""`mate demo` draws its random actions a block at a time and summarises episodes as they end:
the figures do not depend on the block size, and a huge --steps is long work in bounded memory,
not a MemoryError before the first step (it built every step's actions as one array: 1.6 GB
for --steps 1e8 with one env, 149 GiB for the 1e10 it used to accept; at most 1e8 now)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from mate.cli import app, main


def _figures(out: str) -> list[str]:
    # everything but the timing lines
    return [line for line in out.splitlines() if "steps/s" not in line and not line.startswith("random play")]


def test_the_figures_do_not_depend_on_the_block(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ["demo", "--task", "lbf-8x8-2p-2f", "--steps", "3000", "--num-envs", "4", "--gif", str(tmp_path / "a.gif"), "--show", "3"]
    assert main(args) == 0
    whole = _figures(capsys.readouterr().out)
    monkeypatch.setattr(app, "DEMO_BLOCK_ACTIONS", 8)  # one step of 4 envs x 2 agents per block
    assert main(args) == 0
    blocked = _figures(capsys.readouterr().out)
    assert blocked == whole
    assert any(re.search(r"\d+ episodes: mean return", line) for line in whole), whole


def test_a_huge_demo_runs_in_bounded_memory() -> None:
    limit = 1 << 30
    code = (
        "import resource, sys\n"
        f"resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))\n"
        "from mate.cli import main\n"
        "sys.exit(main(['demo', '--steps', str(10**8), '--num-envs', '1', '--gif', '/dev/null']))\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=12)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return  # still stepping after 12 s under a 1 GiB address-space limit: the case asked for
    pytest.fail(f"mate demo --steps 1e8 ended with {proc.returncode}: {err[-2000:]}")


def test_more_than_1e8_steps_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["demo", "--steps", "1e10"])
    assert info.value.code == 2 and "--steps" in capsys.readouterr().err
