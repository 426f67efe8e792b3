"""`mate rt ARGS...` runs `mate-rt ARGS...`: every argument after `rt` passed on unchanged (leading
options and `--help` included), `--tasks-file`s given to mate passed on, mate-rt's exit code
returned, ORT_DYLIB_PATH set to the onnxruntime wheel's library only when unset, and a clear error
when no binary is found. A stand-in script records what it was given."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from mate.cli.app import split_argv
from mate.export.runtime import ort_library


@pytest.fixture
def fake_rt(tmp_path: Path) -> Path:
    script = tmp_path / "mate-rt"
    record = tmp_path / "record.json"
    script.write_text(
        f"#!{sys.executable}\n"
        "import json, os, sys\n"
        f"json.dump({{'argv': sys.argv[1:], 'ort': os.environ.get('ORT_DYLIB_PATH')}}, open({str(record)!r}, 'w'))\n"
        "sys.exit(int(os.environ.get('FAKE_RT_EXIT', '0')))\n"
    )
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return script


def _mate(args: list[str], env_extra: dict[str, str], drop: tuple[str, ...] = ()) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-m", "mate", *args], capture_output=True, text=True, env=env, timeout=120)


def test_split_argv_cuts_after_the_command_word_only() -> None:
    assert split_argv(["rt", "--help"]) == (["rt"], ["--help"])
    assert split_argv(["--debug", "rt", "eval", "B", "--greedy"]) == (["--debug", "rt"], ["eval", "B", "--greedy"])
    assert split_argv(["--tasks-file", "rt", "rt", "x"]) == (["--tasks-file", "rt", "rt"], ["x"])
    assert split_argv(["--tasks-file=t.toml", "rt"]) == (["--tasks-file=t.toml", "rt"], [])
    assert split_argv(["eval", "rt"]) == (["eval", "rt"], None)
    assert split_argv(["train", "--task", "rt"]) == (["train", "--task", "rt"], None)


def test_arguments_and_exit_code_are_mate_rts(fake_rt: Path, tmp_path: Path) -> None:
    tasks = tmp_path / "t.toml"
    tasks.write_text('[[task]]\nid = "rt-forwarded-nav"\nenv = "mpe"\ncollision_pen = 1\n')
    res = _mate(["--tasks-file", str(tasks), "rt", "--help", "eval", "B", "--seed", "3"], {"MATE_RT": str(fake_rt), "FAKE_RT_EXIT": "7"})
    assert res.returncode == 7, res.stderr
    rec = json.loads((tmp_path / "record.json").read_text())
    assert rec["argv"] == ["--tasks-file", str(tasks), "--help", "eval", "B", "--seed", "3"]


@pytest.mark.skipif(ort_library() is None, reason="the onnxruntime wheel (export extra) is not installed")
def test_the_wheels_onnx_runtime_is_found_unless_one_is_set(fake_rt: Path, tmp_path: Path) -> None:
    assert _mate(["rt", "tasks"], {"MATE_RT": str(fake_rt)}, drop=("ORT_DYLIB_PATH",)).returncode == 0
    found = json.loads((tmp_path / "record.json").read_text())["ort"]
    assert found == str(ort_library()) and Path(found).is_file() and "onnxruntime" in found
    assert _mate(["rt", "tasks"], {"MATE_RT": str(fake_rt), "ORT_DYLIB_PATH": "/my/own/libonnxruntime.so"}).returncode == 0
    assert json.loads((tmp_path / "record.json").read_text())["ort"] == "/my/own/libonnxruntime.so"


def test_a_missing_binary_is_a_clear_error(tmp_path: Path) -> None:
    res = _mate(["rt", "eval", "B"], {"MATE_RT": str(tmp_path / "nothing")})
    assert res.returncode == 2
    assert res.stderr.startswith("mate: error: mate-rt binary") and "cargo build --release -p mate-cli" in res.stderr
    assert "Traceback" not in res.stderr
