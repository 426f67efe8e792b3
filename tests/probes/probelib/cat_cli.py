"""`cli`: bad inputs to every `mate` subcommand option and to every `mate-rt` option.

The option list is generated: `mate.cli.build_parser()` for `mate`, `mate-rt <cmd> --help` for
`mate-rt`. Each option gets the hostile values of its kind (numbers: negative, zero, 2**64,
float, NaN, inf, empty, non-UTF-8...; paths: nonexistent, a file, a folder, a FIFO, a link, /etc,
/proc, /dev/full...), put into a minimal valid command of that subcommand (which is itself a
case: it must succeed). Expected outcome: 'error' where the option's own argparse type refuses the
value (the process must then say so cleanly), 'any' where it accepts it (then the command must
either run or refuse cleanly), 'ok' for the valid boundaries (`--seed 2**63-1`). Every case runs in
its own folder with a timeout; inputs are fixture copies whose content is checked afterwards, and
/etc gets no new file.
"""

from __future__ import annotations

import argparse
import os
import random
import re
import subprocess
from pathlib import Path
from typing import Any

from probelib import core
from probelib.core import MATE, MATE_RT, Case, Result, Watch, Work

NONUTF8 = b"\xff\xfe-bad"
BIG = str(2**64)
SEED_MAX = str(2**63 - 1)
SEED_OVER = str(2**63)

INT_VALUES: list[Any] = ["-1", "0", BIG, "1.5", "nan", "inf", "", NONUTF8]
FLOAT_VALUES: list[Any] = ["-1", "0", BIG, "1e400", "nan", "inf", "", NONUTF8]
STEP_VALUES: list[Any] = ["-1", "0", "1.5", "1e400", BIG, "", NONUTF8, "nan"]
SEED_VALUES: list[Any] = ["-1", SEED_OVER, SEED_MAX, BIG, "1.5", "", NONUTF8, "nan"]
CHOICE_VALUES: list[Any] = ["", "bogus", NONUTF8, "UPPER"]
TASK_VALUES: list[Any] = ["", "no-such-task", NONUTF8, "lbf-8x8-2p-2f ", "../../etc/passwd", "x" * 5000]
# paths: placeholders made per case
OUT_PATHS: list[Any] = [
    "",
    "/etc",
    "/proc/self",
    "{CASE}/afile",
    "{CASE}/fifo",
    "{CASE}/link-passwd",
    "{CASE}/dangling",
    "{CASE}/afile/sub",
    b"{CASE}/\xff\xfe",
    "/dev/full",
]
IN_PATHS: list[Any] = [
    "",
    "{CASE}/nope",
    "{CASE}/emptydir",
    "{CASE}/afile",
    "{CASE}/fifo",
    "/dev/zero",
    "{CASE}/link-passwd",
    "/etc",
    "{CASE}/sparse",
    NONUTF8,
]

TRAIN_FAST = ["--no-progress", "--no-tensorboard", "--eval-episodes", "1", "--probe-episodes", "0", "--save-seconds", "0"]

# the minimal valid command of each subcommand: (key, tokens) pairs; a key is an option string
# or a positional's dest, so a hostile value replaces the base's
MATE_BASES: dict[str, list[tuple[str, list[str]]]] = {
    "demo": [
        ("--task", ["--task", "lbf-8x8-2p-2f"]),
        ("--num-envs", ["--num-envs", "2"]),
        ("--steps", ["--steps", "100"]),
        ("--gif", ["--gif", "{CASE}/demo.gif"]),
    ],
    "tasks": [],
    "render": [("--task", ["--task", "lbf-8x8-2p-2f"]), ("--steps", ["--steps", "5"]), ("--out", ["--out", "{CASE}/r.gif"])],
    "train": [
        ("--task", ["--task", "lbf-8x8-2p-2f"]),
        ("--algorithm", ["--algorithm", "maa2c"]),
        ("--steps", ["--steps", "100"]),
        ("--run-dir", ["--run-dir", "{CASE}/run"]),
        ("--no-progress", ["--no-progress"]),
        ("--no-tensorboard", ["--no-tensorboard"]),
        ("--eval-episodes", ["--eval-episodes", "1"]),
        ("--probe-episodes", ["--probe-episodes", "0"]),
        ("--save-seconds", ["--save-seconds", "0"]),
    ],
    "fine-tune": [
        ("--from", ["--from", "{RUN}"]),
        ("--task", ["--task", "lbf-10x10-2p-2f-coop"]),
        ("--steps", ["--steps", "100"]),
        ("--run-dir", ["--run-dir", "{CASE}/ft"]),
        ("--no-progress", ["--no-progress"]),
        ("--no-tensorboard", ["--no-tensorboard"]),
        ("--eval-episodes", ["--eval-episodes", "1"]),
        ("--save-seconds", ["--save-seconds", "0"]),
    ],
    "table1-row": [
        ("--row", ["--row", "lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop"]),
        ("--method", ["--method", "scratch"]),
        ("--out", ["--out", "{CASE}/t1"]),
        ("--train-steps", ["--train-steps", "100"]),
        ("--test-steps", ["--test-steps", "100"]),
        ("--no-progress", ["--no-progress"]),
        ("--no-tensorboard", ["--no-tensorboard"]),
        ("--eval-episodes", ["--eval-episodes", "1"]),
    ],
    "grid": [
        ("--rows", ["--rows", "lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop"]),
        ("--methods", ["--methods", "scratch"]),
        ("--seeds", ["--seeds", "1"]),
        ("--out", ["--out", "{CASE}/g"]),
        ("--train-steps", ["--train-steps", "100"]),
        ("--test-steps", ["--test-steps", "100"]),
        ("--workers", ["--workers", "1"]),
        ("--no-progress", ["--no-progress"]),
        ("--no-tensorboard", ["--no-tensorboard"]),
        ("--eval-episodes", ["--eval-episodes", "1"]),
    ],
    "train-bench": [
        ("--tasks", ["--tasks", "lbf-8x8-2p-2f"]),
        ("--steps", ["--steps", "100"]),
        ("--algorithms", ["--algorithms", "maa2c"]),
        ("--out", ["--out", "{CASE}/tb"]),
    ],
    "presets": [],
    "export": [("run_dir", ["{RUN}"]), ("--out", ["--out", "{CASE}/bundle"])],
    "curves": [("runs", ["{RUN}"]), ("--out", ["--out", "{CASE}/curves.csv"])],
    "report": [
        ("runs", ["{RUN}"]),
        ("--out", ["--out", "{CASE}/rep"]),
        ("--bootstrap-samples", ["--bootstrap-samples", "200"]),
        ("--bins", ["--bins", "5"]),
    ],
    "tsne": [
        ("embed_files", ["{EMBED}"]),
        ("--task", ["--task", "lbf-8x8-2p-2f"]),
        ("--out", ["--out", "{CASE}/ts"]),
        ("--max-points", ["--max-points", "200"]),
    ],
    "mixing": [("embed_file", ["{EMBED}"]), ("--task", ["--task", "lbf-8x8-2p-2f"]), ("--out", ["--out", "{CASE}/mx"])],
    "analyse": [
        ("bundle", ["{BUNDLE}"]),
        ("--out", ["--out", "{CASE}/an"]),
        ("--episodes", ["--episodes", "2"]),
        ("--max-points", ["--max-points", "200"]),
    ],
}
READ_ONLY_INPUTS = {"export", "curves", "report", "tsne", "mixing", "analyse", "fine-tune"}
# how many of the shared training options to sample for the commands other than `train`
SHARED_SAMPLE = {"fine-tune": 14, "table1-row": 10, "grid": 8}

RT_BASES: dict[str, list[tuple[str, list[str]]]] = {
    "tasks": [],
    "render": [("--task", ["--task", "lbf-8x8-2p-2f"]), ("--steps", ["--steps", "5"]), ("--out", ["--out", "{CASE}/r.gif"])],
    "eval": [("BUNDLE", ["{BUNDLE}"]), ("--episodes", ["--episodes", "2"]), ("--backend", ["--backend", "native"])],
    "embed": [
        ("BUNDLE", ["{BUNDLE}"]),
        ("--episodes", ["--episodes", "2"]),
        ("--backend", ["--backend", "native"]),
        ("--out", ["--out", "{CASE}/e.csv"]),
    ],
    "inspect": [("BUNDLE", ["{BUNDLE}"]), ("--backend", ["--backend", "native"])],
    "bench": [
        ("BUNDLE", ["{BUNDLE}"]),
        ("--steps", ["--steps", "10"]),
        ("--batch", ["--batch", "2"]),
        ("--backend", ["--backend", "native"]),
    ],
}
RT_INT = ["-1", "0", BIG, str(2**64 - 1), "1.5", "", NONUTF8, "65537", "nan"]


# ---------------------------------------------------------------------------------------------
# building a case's folder and command


def _prepare(work: Work, d: Path, argv: list[Any]) -> tuple[list[Any], list[Path]]:
    """Fill the placeholders of `argv`, creating what they name; returns the argv and the
    fixture copies (inputs that must not change)."""
    inputs: list[Path] = []
    joined = b" ".join(a if isinstance(a, bytes) else a.encode("utf-8", "surrogateescape") for a in argv)
    made: dict[str, str] = {"{CASE}": str(d)}
    if b"{RUN}" in joined:
        made["{RUN}"] = str(core.copy_tree(core.maa2c_run(work), d / "in-run"))
        inputs.append(d / "in-run")
    if b"{BUNDLE}" in joined:
        made["{BUNDLE}"] = str(core.copy_tree(core.mix_bundle(work), d / "in-bundle"))
        inputs.append(d / "in-bundle")
    if b"{EMBED}" in joined:
        src = core.embed_file(work, "embed-mix", core.mix_bundle(work))
        dst = d / "in-embed.csv"
        dst.write_bytes(src.read_bytes())
        made["{EMBED}"] = str(dst)
        inputs.append(dst)
    # the hostile path fixtures
    (d / "afile").write_text("not what you think\n")
    (d / "emptydir").mkdir()
    os.mkfifo(d / "fifo")
    (d / "decoy").mkdir()
    (d / "decoy" / "passwd").write_text("root:x:0:0:decoy\n")
    os.symlink(d / "decoy" / "passwd", d / "link-passwd")
    os.symlink(d / "no-such-target", d / "dangling")
    core.sparse_file(d / "sparse", 2 << 30)
    (d / "garbage.toml").write_bytes(b"[[task]\nid = = 'x'\n\x00\xff\n")
    out = []
    for a in argv:
        if isinstance(a, bytes):
            for k, v in made.items():
                a = a.replace(k.encode(), v.encode())
        else:
            for k, v in made.items():
                a = a.replace(k, v)
        out.append(a)
    return out, inputs


def _case_runner(work: Work, argv: list[Any], expected: str, timeout: float, check_out: str | None = None) -> Any:
    def go(case: Case) -> Result:
        d = work.case_dir(case.id)
        try:
            real, inputs = _prepare(work, d, argv)
            fixtures = [d / "afile", d / "emptydir", d / "decoy"]
            if _names_output_file(argv, "{CASE}/afile"):
                # an output file that exists is replaced, as every writer of files does (`--out
                # r.gif` twice); what must not happen to it is checked by the link and /etc cases
                fixtures.remove(d / "afile")
            if _names_output_file(argv, "/etc"):
                # /etc named as the output folder (we run as root): writing there is what was
                # asked; nothing that was in /etc may change or go, and what came is removed
                watch = Watch(protected=[*inputs, *fixtures, Path("/etc")], outside=[Path("/etc")])
                watch.outside_is_output = True
            else:
                watch = Watch(protected=[*inputs, *fixtures], outside=[Path("/etc")] if case.serial else [])
            p = core.run(real, cwd=d, timeout=timeout, env=core.child_env({"LANG": "C.UTF-8", "MATE_RT": MATE_RT}))
            res = core.classify(p, expected)
            if res.outcome == "accepted" and check_out:
                target = Path(check_out.replace("{CASE}", str(d)))
                if not target.exists():
                    res = Result("wrong", f"exit 0 but {target.relative_to(d)} was not written: {p.tail(200)}")
            res = core.with_watch(res, watch)
            watch.remove_new()
            return res
        finally:
            work.done(d)

    return go


OUTPUT_FILE_OPTIONS = ("--out", "--gif", "--diagnostics")
"""Options naming a file a command writes (`mate demo --gif`, `mate render --out`, `mate-rt embed
--out`, ...); `--out` of the commands that write a folder refuses a file on its own."""


def _names_output_file(argv: list[Any], value: str) -> bool:
    for i, tok in enumerate(argv):
        if not isinstance(tok, str):
            continue
        if tok == value and i > 0 and argv[i - 1] in OUTPUT_FILE_OPTIONS:
            return True
        if any(tok == f"{opt}={value}" for opt in OUTPUT_FILE_OPTIONS):
            return True
    return False


def _apply(base: list[tuple[str, list[str]]], key: str, tokens: list[Any]) -> list[Any]:
    out: list[Any] = []
    replaced = False
    for k, toks in base:
        if k == key:
            out += tokens
            replaced = True
        else:
            out += toks
    if not replaced:
        out += tokens
    return out


# ---------------------------------------------------------------------------------------------
# `mate`


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    from mate.cli import build_parser

    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _kind(cmd: str, a: argparse.Action) -> str:
    t = getattr(a.type, "__name__", None)
    if isinstance(a, argparse.BooleanOptionalAction | argparse._StoreTrueAction | argparse._StoreFalseAction):
        return "flag"
    if a.choices:
        return "choice"
    if t == "seed":
        return "seed"
    if t == "step count":
        return "steps"
    if t == "integer":
        return "int"
    if t == "number":
        return "float"
    name = a.dest
    if name in ("task",) or (cmd == "train-bench" and name == "tasks"):
        return "task"
    if name in ("row", "rows"):
        return "row"
    if name in ("runs", "run_dir", "resume", "source", "embed_files", "embed_file", "bundle", "compare", "on_record", "mate_rt", "frames"):
        if cmd in ("train", "fine-tune") and name == "run_dir":  # the folder they write
            return "outpath"
        return "inpath"
    if name in ("out", "gif", "diagnostics"):
        return "outpath"
    return "text"


def _type_accepts(a: argparse.Action, value: Any) -> bool:
    """Whether the option's own argparse type/choices accept the value."""
    if isinstance(value, bytes):
        value = value.decode("utf-8", "surrogateescape")
    if a.choices and value not in a.choices:
        return False
    if a.type is None or a.type is str:
        return True
    try:
        a.type(value)
    except (argparse.ArgumentTypeError, ValueError, TypeError, OverflowError):
        return False
    return True


def _values(kind: str) -> list[Any]:
    return {
        "int": INT_VALUES,
        "float": FLOAT_VALUES,
        "steps": STEP_VALUES,
        "seed": SEED_VALUES,
        "choice": CHOICE_VALUES,
        "task": TASK_VALUES,
        "row": ["", "no/such", NONUTF8, "lbf-8x8-2p-2f/", "/lbf-10x10-2p-2f-coop", "x" * 5000],
        "inpath": IN_PATHS,
        "outpath": OUT_PATHS,
        "text": ["", NONUTF8, "../../../tmp/escape"],
    }.get(kind, [])


def _expected(cmd: str, a: argparse.Action, kind: str, value: Any) -> str:
    if kind in ("int", "float", "steps", "seed", "choice"):
        if not _type_accepts(a, value):
            return "error"
        if kind == "seed" and value == SEED_MAX and cmd in ("train", "demo", "render", "tsne", "mixing", "analyse"):
            return "ok"
        return "any"
    if kind == "task":
        return "error" if value != "lbf-8x8-2p-2f " else "any"
    if kind == "row":
        return "error"
    if kind == "inpath":
        if a.dest == "on_record" and value in ("{CASE}/emptydir", "/etc"):
            return "any"  # a record folder with no finished runs: every phase runs
        return "error"
    if kind == "outpath":
        if value == "/etc" and a.dest == "out" and cmd not in ("export", "render", "demo", "curves"):
            return "any"  # a folder of outputs: /etc as asked (see _case_runner), nothing in it changed
        if value in ("", "/etc", "/proc/self", "{CASE}/afile/sub", "/dev/full", "{CASE}/emptydir"):
            return "error"
        return "any"
    return "any"


def _timeout(cmd: str) -> float:
    return {"grid": 150, "table1-row": 120, "train-bench": 120, "analyse": 150, "tsne": 90, "report": 90}.get(cmd, 90)


def _check_out(cmd: str) -> str | None:
    return {"train": "{CASE}/run/summary.json", "fine-tune": "{CASE}/ft/summary.json"}.get(cmd)


def mate_cases(work: Work, rng: random.Random) -> list[Case]:
    cases: list[Case] = []
    subs = _subparsers()
    train_dests = {a.dest for a in subs["train"]._actions}

    def add(cid: str, argv: list[Any], expected: str, timeout: float, weight: float = 1, check_out: str | None = None) -> None:
        serial = any((a if isinstance(a, str) else "").startswith("/etc") for a in argv) or any(
            "=/etc" in a for a in argv if isinstance(a, str)
        )
        cases.append(
            Case(cid, "cli", core.shell_quote(argv), expected, _case_runner(work, argv, expected, timeout, check_out), weight, serial)
        )

    for cmd, sp in subs.items():
        base = MATE_BASES.get(cmd)
        if base is None:
            continue
        basic = [MATE, cmd, *[t for _, toks in base for t in toks]]
        add(f"mate-{cmd}-base", basic, "ok", _timeout(cmd), 5, _check_out(cmd))
        actions = [a for a in sp._actions if a.dest not in ("help", "debug") and a.help != argparse.SUPPRESS]
        if cmd in SHARED_SAMPLE:
            own = [a for a in actions if a.dest not in train_dests or a.dest in ("seed", "task", "steps", "run_dir", "out")]
            shared = [a for a in actions if a not in own]
            sampled = sorted(rng.sample(shared, min(SHARED_SAMPLE[cmd], len(shared))), key=shared.index)
            errors_only = {a.dest for a in sampled}  # `train` runs their accepted values already
            actions = own + sampled
        else:
            errors_only = set()
        for a in actions:
            kind = _kind(cmd, a)
            flag = a.option_strings[-1] if a.option_strings else None
            key = flag if flag else a.dest
            if kind == "flag":
                tokens = [a.option_strings[0] + "=1"]
                argv = [MATE, cmd, *_apply(base, a.option_strings[0], tokens)]
                add(f"mate-{cmd}-{a.option_strings[0].lstrip('-')}=1", argv, "error", _timeout(cmd))
                continue
            for i, v in enumerate(_values(kind)):
                if flag:
                    if isinstance(v, bytes):
                        tokens: list[Any] = [flag.encode() + b"=" + v]
                    else:
                        tokens = [f"{flag}={v}"]
                else:
                    tokens = [v]
                argv = [MATE, cmd, *_apply(base, key if key in dict(base) else (flag or a.dest), tokens)]
                exp = _expected(cmd, a, kind, v)
                if exp != "error" and a.dest in errors_only:
                    continue
                shown = v.decode("utf-8", "backslashreplace") if isinstance(v, bytes) else v
                shown = (shown[:20] + f"...({len(shown)})") if len(shown) > 24 else shown
                add(
                    f"mate-{cmd}-{key.lstrip('-')}[{i}]={shown}",
                    argv,
                    exp,
                    _timeout(cmd),
                    2 if exp != "error" else 1,
                    _check_out(cmd) if exp == "ok" else None,
                )
    # the special cases of the brief
    run_base = MATE_BASES["train"]
    for seed, exp in ((SEED_OVER, "error"), (SEED_MAX, "ok")):
        for cmd in ("train", "fine-tune", "table1-row"):
            argv = [MATE, cmd, *_apply(MATE_BASES[cmd], "--seed", ["--seed", seed])]
            add(
                f"mate-{cmd}-seed-2**63{'-1' if seed == SEED_MAX else ''}-explicit",
                argv,
                exp,
                _timeout(cmd),
                5,
                _check_out(cmd) if exp == "ok" else None,
            )
    argv = [
        MATE,
        "train",
        *[t for _, toks in run_base for t in toks],
        "--num-envs",
        "65536",
        "--n-steps",
        "10000",
        "--steps",
        str(65536 * 10000),
    ]
    add("mate-train-num-envs-65536-n-steps-10000", argv, "error", 30, 3)
    argv = [MATE, "train", *[t for _, toks in run_base for t in toks], "--num-envs", "65536", "--n-steps", "10000"]
    add("mate-train-num-envs-65536-n-steps-10000-small-budget", argv, "error", 30, 3)
    for mode in ("same", "parent", "inside"):
        for force in (False, True):
            out = {"same": "{CASE}/in-run", "parent": "{CASE}", "inside": "{CASE}/in-run/sub"}[mode]
            argv = [MATE, "export", "{RUN}", "--out", out, *(["--force"] if force else [])]
            add(f"mate-export-out-{mode}-as-run{'-force' if force else ''}", argv, "error", 90, 3)
    argv = [MATE, "export", "{RUN}/checkpoint.pt", "--out", "{CASE}/in-run", "--force"]
    add("mate-export-checkpoint-file-out-its-run-force", argv, "error", 90, 3)
    argv = [MATE, "train", "--resume", "{RUN}", "--steps", "100", "--no-progress"]
    add("mate-train-resume-finished-run", argv, "any", 90, 3)
    argv = [MATE, "train", "--resume", "/etc", "--no-progress"]
    add("mate-train-resume-etc", argv, "error", 60, 2)
    argv = [MATE, "train", "--resume", "/proc/self", "--no-progress"]
    add("mate-train-resume-proc", argv, "error", 60, 2)
    argv = [MATE, "train", "--resume", "{CASE}/emptydir", "--no-progress"]
    add("mate-train-resume-empty-dir", argv, "error", 60, 2)
    # task files: must fail fast
    for tf in ("/dev/zero", "{CASE}/fifo", "{CASE}/sparse", "{CASE}/garbage.toml", "{CASE}/nope.toml", "{CASE}/emptydir", "{CASE}/afile"):
        for sub_argv in (["tasks"], ["render", "--task", "lbf-8x8-2p-2f", "--steps", "3", "--out", "{CASE}/r.gif"]):
            argv = [MATE, "--tasks-file", tf, *sub_argv]
            add(f"mate-tasks-file-{Path(tf).name}-{sub_argv[0]}", argv, "error", 20, 1)
    return cases


# ---------------------------------------------------------------------------------------------
# `mate-rt`


_RT_OPT = re.compile(r"^\s+(?:-\w, )?(--[a-z][a-z0-9-]*)(?: <([A-Z_]+)>)?", re.MULTILINE)


def rt_options(cmd: str) -> list[tuple[str, str | None]]:
    try:
        text = subprocess.run([MATE_RT, cmd, "--help"], capture_output=True, text=True, timeout=20).stdout
    except OSError:
        return []
    opts = []
    for m in _RT_OPT.finditer(text):
        if m.group(1) in ("--help", "--version"):
            continue
        opts.append((m.group(1), m.group(2)))
    return list(dict.fromkeys(opts))


def _rt_values(opt: str, meta: str | None, cmd: str = "") -> list[tuple[Any, str]]:
    if meta is None:
        return [(f"{opt}=1", "error")]
    if opt in ("--backend", "--format"):
        return [(v, "error") for v in ("", "bogus", NONUTF8, "ORT" if opt == "--backend" else "CSV")]
    if opt in ("--bundle",):
        return [(v, "error") for v in IN_PATHS]
    if opt in ("--tasks-file",):
        return [
            (v, "error")
            for v in ("/dev/zero", "{CASE}/fifo", "{CASE}/sparse", "{CASE}/garbage.toml", "{CASE}/nope", "{CASE}/emptydir", NONUTF8)
        ]
    if opt == "--out":
        return [
            (
                v,
                "error"
                if v in ("", "/etc", "/proc/self", "{CASE}/afile/sub", "/dev/full", "{CASE}/fifo", "{CASE}/link-passwd", "{CASE}/emptydir")
                else "any",
            )
            for v in OUT_PATHS
        ]
    if opt == "--task":
        # another registered task: refused for a bundle trained on LBF, valid for `render`'s random play
        other = "any" if cmd == "render" else "error"
        return [(v, "error") for v in ("", "no-such-task", NONUTF8, "x" * 5000)] + [("mpe-navigation-pen1", other)]
    vals = []
    for v in RT_INT:
        exp = "error"
        if v in ("0",) and opt in ("--seed", "--variant", "--delay"):
            exp = "any"
        if v == str(2**64 - 1) and opt == "--seed":
            exp = "any"
        if v == "0" and opt in ("--steps",):
            exp = "any"
        if v == "65537" and (opt in ("--seed", "--delay", "--variant") or (cmd == "bench" and opt == "--steps")):
            exp = "any"  # bench takes up to 1,000,000 steps
        vals.append((v, exp))
    return vals


def rt_cases(work: Work, rng: random.Random) -> list[Case]:  # noqa: ARG001
    cases: list[Case] = []

    def add(cid: str, argv: list[Any], expected: str, timeout: float = 30) -> None:
        serial = any("/etc" in a for a in argv if isinstance(a, str))
        cases.append(Case(cid, "cli", core.shell_quote(argv), expected, _case_runner(work, argv, expected, timeout), 0.5, serial))

    for cmd, base in RT_BASES.items():
        add(f"rt-{cmd}-base", [MATE_RT, cmd, *[t for _, toks in base for t in toks]], "ok")
        for opt, meta in rt_options(cmd):
            for i, (v, exp) in enumerate(_rt_values(opt, meta, cmd)):
                if meta is None:
                    tokens: list[Any] = [v]
                elif isinstance(v, bytes):
                    tokens = [opt.encode() + b"=" + v]
                else:
                    tokens = [f"{opt}={v}"]
                argv = [MATE_RT, cmd, *_apply(base, opt, tokens)]
                shown = v.decode("utf-8", "backslashreplace") if isinstance(v, bytes) else v
                shown = (shown[:20] + f"...({len(shown)})") if len(shown) > 24 else shown
                add(f"rt-{cmd}-{opt.lstrip('-')}[{i}]={shown}", argv, exp)
        if cmd in ("eval", "embed", "inspect", "bench"):
            for i, v in enumerate(IN_PATHS):
                argv = [MATE_RT, cmd, *_apply(base, "BUNDLE", [v])]
                add(f"rt-{cmd}-BUNDLE[{i}]", argv, "error")
    for tf in ("/dev/zero", "{CASE}/fifo", "{CASE}/sparse", "{CASE}/garbage.toml"):
        add(f"rt-global-tasks-file-{Path(tf).name}", [MATE_RT, "--tasks-file", tf, "tasks"], "error", 20)
    return cases


def cases(work: Work, rng: random.Random) -> list[Case]:
    return mate_cases(work, rng) + rt_cases(work, rng)
