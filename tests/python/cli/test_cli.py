"""The `mate` command: lazy imports, fast answers, range-checked options, one-line errors."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mate.cli import app as cli
from mate.cli.app import main

REPO = Path(__file__).resolve().parents[3]
HEAVY = ("torch", "scipy", "matplotlib", "sklearn", "onnx", "onnxruntime", "ray", "tensorboard", "safetensors", "tqdm", "PIL")
IMPLEMENTATIONS = ("mate.training", "mate.export.onnx", "mate.analysis", "mate.experiments", "mate.report", "mate.algo")


def _py(code: str, *args: str, **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], capture_output=True, text=True, timeout=120, **kw)


def _commands() -> list[str]:
    return sorted(cli.build_parser()._subparsers._group_actions[0].choices)  # type: ignore[union-attr]


# ---------------------------------------------------------------------------------------------
# lazy imports and speed


def test_help_and_tasks_import_neither_torch_nor_scipy() -> None:
    code = """
        import contextlib, io, json, sys
        from mate.cli.app import main, build_parser
        commands = sorted(build_parser()._subparsers._group_actions[0].choices)
        out = io.StringIO()
        for argv in [["--help"], *[[c, "--help"] for c in commands], ["tasks"], ["tasks", "--json"]]:
            with contextlib.redirect_stdout(out):
                try:
                    code = main(argv)
                except SystemExit as e:
                    code = e.code
            assert code == 0, (argv, code)
        print(json.dumps({"commands": commands, "modules": sorted(sys.modules)}))
    """
    res = _py(code)
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout.strip().splitlines()[-1])
    assert len(data["commands"]) >= 14
    loaded = set(data["modules"])
    heavy = sorted(m for m in loaded if m.split(".")[0] in HEAVY)
    assert heavy == [], heavy
    impl = sorted(m for m in loaded if any(m == i or m.startswith(i + ".") for i in IMPLEMENTATIONS))
    assert impl == [], impl


def test_every_command_has_help(capsys: pytest.CaptureFixture[str]) -> None:
    for command in _commands():
        if command == "rt":
            continue  # `mate rt --help` is mate-rt's own help (tests/python/cli/test_rt.py)
        with pytest.raises(SystemExit) as info:
            main([command, "--help"])
        assert info.value.code == 0
        assert f"usage: mate {command}" in capsys.readouterr().out


def test_constants_repeated_for_the_parser_agree_with_their_sources() -> None:
    pytest.importorskip("torch")
    from mate.cli import export as export_cli
    from mate.cli import report as report_cli
    from mate.export import onnx as export
    from mate.report import tables as report

    assert export_cli.DEFAULT_OPSET == export.DEFAULT_OPSET
    assert export_cli.MIN_OPSET <= export.DEFAULT_OPSET <= export_cli.MAX_OPSET
    assert range(export_cli.MIN_OPSET, export_cli.MAX_OPSET + 1) == export.EXPORT_OPSETS
    assert report_cli.SOURCES == report.SOURCES


# ---------------------------------------------------------------------------------------------
# option ranges


BAD = [
    ["train", "--steps", "0"],
    ["train", "--steps", "1e400"],
    ["train", "--steps", "-5"],
    ["train", "--steps", "ten"],
    ["train", "--gamma", "5"],
    ["train", "--gamma", "-0.1"],
    ["train", "--seed", "2**64"],
    ["train", "--seed", str(2**64)],
    ["train", "--seed", "-1"],
    ["train", "--lr", "nan"],
    ["train", "--lr", "inf"],
    ["train", "--lr", "0"],
    ["train", "--mate-lr", "-1e-4"],
    ["train", "--adam-eps", "0"],
    ["train", "--entropy-coef", "-1"],
    ["train", "--latent-dim", "0"],
    ["train", "--num-envs", "1e8"],
    ["train", "--num-envs", "100000000"],
    ["train", "--num-envs", "0"],
    ["train", "--n-steps", "0"],
    ["train", "--eval-episodes", "1e8"],
    ["train", "--eval-episodes", "100000000"],
    ["train", "--eval-interval", "-1"],
    ["train", "--save-interval", "1e400"],
    ["fine-tune", "--from", "x", "--task", "t", "--steps", "0"],
    ["table1-row", "--row", "r", "--method", "scratch", "--train-steps", "0"],
    ["grid", "--workers", "0"],
    ["grid", "--seeds", "0"],
    ["grid", "--seed-list", "1", "-2"],
    ["grid", "--cpus-per-run", "0"],
    ["train-bench", "--num-envs", "1e8"],
    ["demo", "--num-envs", "0"],
    ["demo", "--steps", "0"],
    ["demo", "--seed", "x"],
    ["render", "--steps", "0"],
    ["render", "--variant", "-1"],
    ["report", "x", "--bins", "0"],
    ["report", "x", "--ddof", "-1"],
    ["report", "x", "--bootstrap-samples", "0"],
    ["export", "run", "--out", "o", "--opset", "99"],
    ["export", "run", "--out", "o", "--opset", "8"],
]


@pytest.mark.parametrize("argv", BAD, ids=[" ".join(a) for a in BAD])
def test_bad_numbers_are_one_error_line_and_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mate: error: argument "), captured.err
    assert argv[-2] in lines[0] or argv[-1] in lines[0], lines[0]
    assert captured.out == ""


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--steps", "10"],
        ["train", "--steps", "99", "--num-envs", "20"],
        ["fine-tune", "--from", "x", "--task", "lbf-8x8-2p-2f", "--steps", "10"],
        ["table1-row", "--row", "lbf-10x10-2p-2f-coop", "--method", "scratch", "--test-steps", "49"],
        ["grid", "--train-steps", "20", "--dry-run"],
    ],
)
def test_budgets_below_one_update_are_refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fewer than one update" in err[0] and err[0].startswith("mate: error: argument --"), err


def test_good_numbers_parse() -> None:
    args = cli.build_parser().parse_args(
        [
            "train",
            "--steps",
            "2.5M",
            "--gamma",
            "1",
            "--lr",
            "3e-4",
            "--seed",
            str(2**63 - 1),
            "--num-envs",
            "65536",
            "--eval-episodes",
            "0",
        ]
    )
    assert (args.steps, args.gamma, args.lr, args.seed, args.num_envs, args.eval_episodes) == (2_500_000, 1.0, 3e-4, 2**63 - 1, 65536, 0)


def test_reward_standardisation_switch_reaches_the_config() -> None:
    from mate.cli.train import _overrides

    parser = cli.build_parser()
    assert "standardise_rewards" not in _overrides(parser.parse_args(["train"]))  # the family's published value
    for flag, value in (("--standardise-rewards", True), ("--no-standardise-rewards", False)):
        for command in ("train", "grid"):
            assert _overrides(parser.parse_args([command, flag]))["standardise_rewards"] is value


# ---------------------------------------------------------------------------------------------
# expected failures: one line, no traceback (unless --debug)


def test_missing_extra_names_the_extra(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "scipy" else real(name, *a))
    assert main(["report", "somewhere"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (
        "mate: error: `mate report` needs the 'analysis' extra (scipy is not installed): pip install 'mate-rl[analysis]' "
        "(in a source checkout: pip install -r requirements/analysis.txt)"
    )
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a))
    for argv, extra in ((["train"], "train"), (["export", "r", "--out", "o"], "export"), (["grid", "--dry-run"], "train")):
        assert main(argv) == 2
        assert f"pip install 'mate-rl[{extra}]'" in capsys.readouterr().err


def test_missing_extra_in_a_fresh_interpreter_without_torch() -> None:
    res = _py(
        """
        import sys
        sys.modules["torch"] = None  # as if torch were not installed
        from mate.cli.app import main
        sys.exit(main(sys.argv[1:]))
        """,
        "train",
        "--steps",
        "1k",
    )
    assert res.returncode == 2
    assert res.stderr.strip().startswith("mate: error: `mate train` needs the 'train' extra (torch is not installed)")
    assert "Traceback" not in res.stderr


def test_a_module_missing_at_run_time_names_its_extra(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    def needs_onnx(args: object) -> int:
        raise ModuleNotFoundError("No module named 'onnx'", name="onnx")

    monkeypatch.setattr(cli, "cmd_tasks", needs_onnx)
    assert main(["tasks"]) == 2
    assert "pip install 'mate-rl[export]'" in capsys.readouterr().err

    def needs_other(args: object) -> int:
        raise ModuleNotFoundError("No module named 'zzz'", name="zzz")

    monkeypatch.setattr(cli, "cmd_tasks", needs_other)
    with pytest.raises(ModuleNotFoundError):  # not an extra of ours: a bug, shown as such
        main(["tasks"])


@pytest.mark.parametrize(
    ("raised", "code", "message"),
    [
        (PermissionError(13, "Permission denied", "/x/y"), 2, "mate: error: /x/y: Permission denied"),
        (OSError(28, "No space left on device"), 2, "mate: error: No space left on device"),
        (KeyboardInterrupt(), 130, "mate: interrupted"),
    ],
)
def test_expected_failures_are_one_line(
    raised: BaseException, code: int, message: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def fail(args: object) -> int:
        raise raised

    monkeypatch.setattr(cli, "cmd_tasks", fail)
    assert main(["tasks"]) == code
    assert capsys.readouterr().err.strip() == message
    with pytest.raises(type(raised)):
        main(["--debug", "tasks"])
    with pytest.raises(type(raised)):
        main(["tasks", "--debug"])


def test_multi_line_messages_become_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("this is [ not toml")
    assert main(["--tasks-file", str(bad), "tasks"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mate: error: ")


def test_broken_pipe_is_quiet() -> None:
    # the reader is gone before `mate tasks` writes: as `mate tasks | head -1` when head exits
    proc = subprocess.Popen([sys.executable, "-m", "mate", "tasks"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141
    assert err == ""


def test_broken_pipe_through_head() -> None:
    res = subprocess.run(
        ["bash", "-c", f"{sys.executable} -m mate tasks --json | head -c 1 >/dev/null; echo ${{PIPESTATUS[0]}} >&2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "Traceback" not in res.stderr and "Exception ignored" not in res.stderr
    assert res.stderr.strip().splitlines()[-1] in ("0", "141")


def test_full_disk_on_stdout_is_one_line() -> None:
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full")
    with open("/dev/full", "w") as full:
        res = subprocess.run([sys.executable, "-m", "mate", "tasks"], stdout=full, stderr=subprocess.PIPE, text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip() == "mate: error: No space left on device", res.stderr


@pytest.mark.parametrize("kind", ["file", "under-a-file"])
def test_bad_run_folder_is_one_line(tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("torch")
    file = tmp_path / "file"
    file.write_text("x")
    run_dir = file if kind == "file" else file / "run"
    assert main(["train", "--steps", "50", "--run-dir", str(run_dir), "--no-progress", "--no-tensorboard"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mate: error: ") and str(file) in err


def test_read_only_run_folder_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("torch")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):  # root writes anywhere: a read-only mount is needed instead
            pytest.skip("running as root: permission bits do not make a folder read-only")
        assert main(["train", "--steps", "50", "--run-dir", str(ro / "run"), "--no-progress", "--no-tensorboard"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("mate: error: ")
    finally:
        ro.chmod(0o755)


def test_tasks_output() -> None:
    res = subprocess.run([sys.executable, "-m", "mate", "tasks", "--json"], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert res.returncode == 0
    assert any(t["id"] == "lbf-8x8-2p-2f" for t in json.loads(res.stdout))


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--task", "\udcff\udcfe-bad"],  # UnicodeEncodeError in the task registry
        ["report", "runs", "--title", "\udcff\udcfe"],  # ... writing report.md
        ["export", "runs/x", "--out", "\udcff\udcfe"],  # ... inside the ONNX exporter
    ],
)
def test_arguments_that_are_not_utf8_are_refused_before_any_command_runs(argv, capsys):
    from mate.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("mate: error: argument '\\xff\\xfe") and "is not valid UTF-8 text" in err
    assert "Traceback" not in err


def test_mate_rt_arguments_pass_through_unchecked():
    from mate.cli.app import split_argv

    assert split_argv(["rt", "embed", "\udcff"]) == (["rt"], ["embed", "\udcff"])


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--run-dir", ""],  # trained into the default folder
        ["train", "--resume", ""],  # ignored --resume: a fresh run
        ["fine-tune", "--from", "", "--task", "lbf-8x8-2p-2f"],
        ["fine-tune", "--from", "runs/x", "--task", "lbf-8x8-2p-2f", "--run-dir", ""],
        # type=Path made '' the current folder: a grid, a row or an export written into it
        ["table1-row", "--out", ""],
        ["grid", "--out", ""],
        ["grid", "--on-record", ""],  # the current folder taken as the record
        ["export", "runs/x", "--out", ""],
        ["report", "runs/x", "--out", ""],
        ["tsne", "e.csv", "--task", "lbf-8x8-2p-2f", "--out", ""],
        ["analyse", "b", "--out", ""],
    ],
)
def test_an_empty_folder_path_is_a_usage_error(argv, capsys):
    from mate.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "an empty path names no folder" in capsys.readouterr().err


def test_analyse_refuses_an_empty_task_id(capsys):
    """`--task ''` took the bundle's task as if the option were left out."""
    from mate.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["analyse", "b", "--task", ""])
    assert exc.value.code == 2 and "an empty task id names no task" in capsys.readouterr().err
