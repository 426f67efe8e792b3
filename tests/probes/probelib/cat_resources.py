"""`resources`: full disks, read-only folders, huge budgets and episode counts, memory-hungry
inputs, a file-descriptor limit of 20, outputs on /proc.

The full disk is a small tmpfs mounted for the case (`mount -t tmpfs -o size=...`, we run as
root), filled up with a filler file; the read-only folder is a tmpfs remounted `ro`. Where mount
fails the case is skipped (outcome 'clean' with a note; see the detail). Memory-hungry cases run
under RLIMIT_AS (8 GiB) so that a runaway allocation is a MemoryError, not a machine in trouble.
Expected: a clean refusal (or success where the request is valid), nothing lost: a run or bundle
that existed before is intact, and after a full-disk failure the run still resumes once space is
freed.
"""

from __future__ import annotations

import contextlib
import os
import random
import subprocess
from collections.abc import Callable
from pathlib import Path

from probelib import core
from probelib.core import MATE, MATE_RT, Case, Result, Watch, Work

GIB = 1 << 30


def _limits(nofile: int | None = None, address_space: int | None = 8 * GIB) -> dict[str, int]:
    """Resource limits for core.run (set by prlimit(1) in the child)."""
    out: dict[str, int] = {}
    if address_space:
        out["as"] = address_space
    if nofile:
        out["nofile"] = nofile
    return out


@contextlib.contextmanager
def tmpfs(path: Path, size: str, ro: bool = False, fill: bool = True):
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, text=True)
    if r.returncode != 0:
        raise _NoMount(r.stderr.strip())
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


class _NoMount(Exception):
    pass


def _fill(folder: Path, leave: int = 0) -> None:
    """Fill the filesystem of `folder`, leaving about `leave` bytes."""
    st = os.statvfs(folder)
    free = st.f_bavail * st.f_frsize - leave
    if free > 0:
        with open(folder / ".filler", "wb") as f, contextlib.suppress(OSError):
            f.write(b"\0" * free)


def _remount_ro(path: Path) -> None:
    subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True, capture_output=True)


def _remount_rw(path: Path) -> None:
    subprocess.run(["mount", "-o", "remount,rw", str(path)], check=True, capture_output=True)


def cases(work: Work, rng: random.Random) -> list[Case]:  # noqa: ARG001, C901
    out: list[Case] = []

    def add(cid: str, cmd: str, expected: str, body: Callable[[Path], Result], serial: bool = False, weight: float = 5) -> None:
        def go(case: Case) -> Result:
            d = work.case_dir(case.id)
            try:
                return body(d)
            except _NoMount as err:
                return Result("clean", f"skipped: cannot mount a tmpfs ({err})")
            finally:
                with contextlib.suppress(Exception):
                    for m in (d / "mnt",):
                        subprocess.run(["umount", "-l", str(m)], capture_output=True)
                work.done(d)

        out.append(Case(cid, "resources", cmd, expected, go, weight, serial))

    def simple(
        argv_fn: Callable[[Path], list[str]],
        expected: str,
        timeout: float = 60,
        pre: dict[str, int] | None = None,
        protect: Callable[[Path], list[Path]] | None = None,
        long_work: bool = False,
    ) -> Callable[[Path], Result]:
        """`long_work`: a valid request whose work takes longer than the case may wait (the
        largest episode counts the options allow). Stopped at the timeout while computing (CPU
        time at least a quarter of the wall time: not blocked) with its memory bounded, it is
        accepted as what it is; blocked (little CPU), it is a hang as always."""

        def body(d: Path) -> Result:
            argv = argv_fn(d)
            watch = Watch(protected=protect(d) if protect else [])
            p = core.run(argv, cwd=d, timeout=timeout, limits=pre or _limits())
            if long_work and p.timed_out and not core.crash_text(p.text) and p.cpu >= 0.25 * p.wall:
                res = Result(
                    "accepted",
                    f"valid long work: still computing when stopped after {p.wall:.0f} s ({p.cpu:.0f} s CPU, "
                    f"peak RSS {p.maxrss_kb // 1024} MB, under the 8 GiB address-space limit)",
                )
                return core.with_watch(res, watch)
            return core.with_watch(core.classify(p, expected), watch)

        return body

    # --- a full disk -------------------------------------------------------------------------
    def full_resume(d: Path) -> Result:
        with tmpfs(d / "mnt", "12m") as m:
            run_dir = core.copy_tree(core.maa2c_run(work), m / "run")
            before = core.tree_state(run_dir)
            _fill(m, 200_000)  # room for the logs, not for a new 4 MB checkpoint
            p = core.run([MATE, "train", "--resume", str(run_dir), "--steps", "1500", "--no-progress"], cwd=d, timeout=120)
            res = core.classify(p, "error")
            ck_before = before.get("checkpoint.pt")
            ck_after = core.tree_state(run_dir).get("checkpoint.pt")
            if ck_before != ck_after and res.outcome != "accepted":
                return Result("wrong", f"the checkpoint changed on a failed write: {res.detail[:200]}")
            (m / ".filler").unlink()
            r = core.run([MATE, "train", "--resume", str(run_dir), "--steps", "1500", "--no-progress"], cwd=d, timeout=120)
            if r.rc != 0:
                return Result(
                    "wrong" if core.typed_error_line(r.text) else "crash",
                    f"after the full disk ({res.detail[:150]}), space freed, the resume fails: {r.tail(250)}",
                )
            leftovers = [x.name for x in run_dir.iterdir() if x.name.endswith(".tmp") or x.name == ".lock"]
            if leftovers:
                return Result("wrong", f"left {leftovers}; {res.detail[:200]}")
            return res

    add(
        "full-disk:train-resume-then-free",
        "mate train --resume RUN --steps 1500 (RUN on a full 12 MB tmpfs); free; resume again",
        "error, run intact, resumes after",
        full_resume,
        True,
    )

    def full_fresh(d: Path) -> Result:
        with tmpfs(d / "mnt", "2m") as m:
            _fill(m, 300_000)
            p = core.run(
                [
                    MATE,
                    "train",
                    "--task",
                    "lbf-8x8-2p-2f",
                    "--steps",
                    "500",
                    "--run-dir",
                    str(m / "run"),
                    "--no-progress",
                    "--eval-episodes",
                    "1",
                ],
                cwd=d,
                timeout=120,
            )
            res = core.classify(p, "error")
            left = [x.name for x in (m / "run").iterdir()] if (m / "run").exists() else []
            tmp = [x for x in left if x.endswith(".tmp")]
            if tmp:
                return Result("wrong", f"left temporary files {tmp}; {res.detail[:200]}")
            return res

    add("full-disk:train-fresh", "mate train --run-dir FULL/run --steps 500", "error", full_fresh, True)

    def full_out(name: str, argv_fn: Callable[[Path, Path], list[str]], size: str = "1m", leave: int = 20_000) -> None:
        def body(d: Path) -> Result:
            with tmpfs(d / "mnt", size) as m:
                _fill(m, leave)
                argv = argv_fn(d, m)
                p = core.run(argv, cwd=d, timeout=120, limits=_limits())
                res = core.classify(p, "error")
                left = sorted(x.name for x in m.iterdir() if x.name != ".filler")
                if left and res.outcome == "clean":
                    return Result("wrong", f"refused, but left {left} on the full disk: {res.detail[:200]}")
                return res

        add(f"full-disk:{name}", " ".join(argv_fn(Path("CASE"), Path("FULL")))[:300], "error, nothing left behind", body, True)

    full_out("export", lambda d, m: [MATE, "export", str(core.maa2c_run(work)), "--out", str(m / "bundle")])
    full_out(
        "rt-embed-csv",
        lambda d, m: [MATE_RT, "embed", str(core.mix_bundle(work)), "--episodes", "64", "--backend", "native", "--out", str(m / "e.csv")],
    )
    full_out(
        "rt-embed-parquet",
        lambda d, m: [
            MATE_RT,
            "embed",
            str(core.mix_bundle(work)),
            "--episodes",
            "256",
            "--backend",
            "native",
            "--out",
            str(m / "e.parquet"),
        ],
        leave=4_000,
    )
    full_out(
        "rt-render", lambda d, m: [MATE_RT, "render", "--task", "rware-tiny-2ag", "--steps", "200", "--out", str(m / "r.gif")], leave=2_000
    )
    full_out(
        "mate-render", lambda d, m: [MATE, "render", "--task", "rware-tiny-2ag", "--steps", "200", "--out", str(m / "r.gif")], leave=2_000
    )
    full_out("curves", lambda d, m: [MATE, "curves", str(core.maa2c_run(work)), "--out", str(m / "c.csv"), "--points", "100000"], leave=100)
    full_out(
        "report",
        lambda d, m: [MATE, "report", str(core.maa2c_run(work)), "--out", str(m / "rep"), "--bootstrap-samples", "100"],
        leave=2_000,
    )
    full_out(
        "tsne",
        lambda d, m: [
            MATE,
            "tsne",
            str(core.embed_file(work, "embed-mix", core.mix_bundle(work))),
            "--task",
            "lbf-8x8-2p-2f",
            "--out",
            str(m / "ts"),
            "--max-points",
            "100",
        ],
        leave=2_000,
    )

    # --- a read-only folder ------------------------------------------------------------------
    def ro_resume(d: Path) -> Result:
        with tmpfs(d / "mnt", "16m") as m:
            run_dir = core.copy_tree(core.maa2c_run(work), m / "run")
            _remount_ro(m)
            before = core.tree_state(run_dir)
            p = core.run([MATE, "train", "--resume", str(run_dir), "--steps", "1500", "--no-progress"], cwd=d, timeout=120)
            res = core.classify(p, "error")
            diff = core.lost_or_changed(before, core.tree_state(run_dir))
            _remount_rw(m)
            return Result("wrong", f"changed {diff}") if diff else res

    add("read-only:train-resume", "mate train --resume RO/run --steps 1500", "error", ro_resume, True)

    def ro_out(name: str, argv_fn: Callable[[Path], list[str]]) -> None:
        def body(d: Path) -> Result:
            with tmpfs(d / "mnt", "4m") as m:
                _remount_ro(m)
                p = core.run(argv_fn(m), cwd=d, timeout=120, limits=_limits())
                return core.classify(p, "error")

        add(f"read-only:{name}", " ".join(argv_fn(Path("RO")))[:300], "error", body, True)

    ro_out(
        "train-fresh", lambda m: [MATE, "train", "--task", "lbf-8x8-2p-2f", "--steps", "100", "--run-dir", str(m / "run"), "--no-progress"]
    )
    ro_out("export", lambda m: [MATE, "export", str(core.maa2c_run(work)), "--out", str(m / "b")])
    ro_out(
        "rt-embed",
        lambda m: [MATE_RT, "embed", str(core.mix_bundle(work)), "--episodes", "2", "--backend", "native", "--out", str(m / "e.csv")],
    )
    ro_out(
        "grid",
        lambda m: [
            MATE,
            "grid",
            "--rows",
            "lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop",
            "--methods",
            "scratch",
            "--seeds",
            "1",
            "--out",
            str(m / "g"),
            "--test-steps",
            "100",
            "--workers",
            "1",
            "--no-progress",
        ],
    )

    # --- huge budgets and counts ---------------------------------------------------------------
    base_train = ["--task", "lbf-8x8-2p-2f", "--no-progress", "--no-tensorboard", "--save-seconds", "0"]
    huge = [
        (
            "train-steps-1e12-num-envs-65536",
            lambda d: [
                MATE,
                "train",
                *base_train,
                "--steps",
                "1e12",
                "--num-envs",
                "65536",
                "--n-steps",
                "1000",
                "--run-dir",
                str(d / "run"),
            ],
            "error",
            60,
        ),
        ("train-steps-1e13", lambda d: [MATE, "train", *base_train, "--steps", "1e13", "--run-dir", str(d / "run")], "error", 30),
        (
            "train-actor-hidden-huge",
            lambda d: [MATE, "train", *base_train, "--steps", "100", "--actor-hidden", "1000000", "--run-dir", str(d / "run")],
            "error",
            60,
        ),
        (
            "train-eval-episodes-65536",
            lambda d: [MATE, "train", *base_train, "--steps", "50", "--eval-episodes", "65536", "--run-dir", str(d / "run")],
            "any",
            240,
        ),
        (
            "train-probe-episodes-65536-mix",
            lambda d: [
                MATE,
                "train",
                "--task",
                "rware-tiny-2ag",
                "--algorithm",
                "mix-mate",
                "--steps",
                "50",
                "--probe-episodes",
                "65536",
                "--eval-episodes",
                "1",
                "--no-progress",
                "--run-dir",
                str(d / "run"),
            ],
            "any",
            240,
        ),
        (
            "demo-steps-1e10-num-envs-65536",
            lambda d: [MATE, "demo", "--task", "lbf-8x8-2p-2f", "--steps", "1e10", "--num-envs", "65536", "--gif", str(d / "g.gif")],
            "error",
            60,
        ),
        (
            "demo-steps-1e10-num-envs-1",
            lambda d: [MATE, "demo", "--task", "lbf-8x8-2p-2f", "--steps", "1e10", "--num-envs", "1", "--gif", str(d / "g.gif")],
            "error",
            60,
        ),
        (
            "rt-eval-episodes-65536",
            lambda d: [MATE_RT, "eval", str(core.mix_bundle(work)), "--episodes", "65536", "--backend", "native"],
            "any",
            240,
        ),
        (
            "rt-bench-steps-1000000",
            lambda d: [MATE_RT, "bench", str(core.mix_bundle(work)), "--steps", "1000001", "--backend", "native"],
            "error",
            30,
        ),
        (
            "rt-render-steps-10001",
            lambda d: [MATE_RT, "render", "--task", "lbf-8x8-2p-2f", "--steps", "10001", "--out", str(d / "r.gif")],
            "error",
            30,
        ),
        (
            "mate-render-steps-100000-rware",
            lambda d: [MATE, "render", "--task", "rware-tiny-2ag", "--steps", "100000", "--out", str(d / "r.gif")],
            "any",
            120,
        ),
        (
            "grid-seeds-1000-dry-run",
            lambda d: [MATE, "grid", "--rows", "all", "--seeds", "1000", "--out", str(d / "g"), "--dry-run"],
            "any",
            120,
        ),
        (
            "report-bootstrap-huge",
            lambda d: [MATE, "report", str(core.maa2c_run(work)), "--out", str(d / "rep"), "--bootstrap-samples", "1000000000"],
            "error",
            120,
        ),
    ]
    # the largest episode counts the options allow: minutes of valid work (65536 evaluation
    # episodes of LBF take about 6 minutes on two loaded cores; 4096 take 30 s)
    long_work = {"train-eval-episodes-65536", "train-probe-episodes-65536-mix", "rt-eval-episodes-65536"}
    for name, fn, exp, timeout in huge:
        body = simple(fn, exp, timeout, long_work=name in long_work)
        add(f"huge:{name}", " ".join(str(x) for x in fn(Path("CASE")))[:300], exp, body, weight=10)

    # --- memory-hungry inputs -------------------------------------------------------------------
    def sparse_log(name: str, log: str, argv_fn: Callable[[Path], list[str]], recovers: bool = False) -> None:
        """`recovers`: a log that a resume cuts back to the checkpoint's record of it (rows past
        the checkpoint, here 2 GB of zeros after the recorded bytes, are what an interrupted run
        leaves): the resume may run, and must leave the log its recorded size plus its own rows."""

        def body(d: Path) -> Result:
            run_dir = core.copy_tree(core.maa2c_run(work), d / "run")
            recorded = (run_dir / log).stat().st_size
            os.truncate(run_dir / log, 2 * GIB)
            watch = Watch(protected=[run_dir])
            p = core.run(argv_fn(run_dir), cwd=d, timeout=120, limits=_limits(address_space=4 * GIB))
            res = core.classify(p, "any" if recovers else "error")
            if p.maxrss_kb > (1 << 20):
                return Result("wrong", f"peak RSS {p.maxrss_kb // 1024} MB for a 2 GB sparse {log}; {res.detail[:200]}")
            if recovers and res.outcome == "accepted":
                size = (run_dir / log).stat().st_size
                if not recorded <= size < recorded + (1 << 20):
                    return Result("wrong", f"resumed, but {log} is {size} bytes (recorded {recorded}); {res.detail[:200]}")
                return Result("accepted", f"{log} cut back to its recorded {recorded} bytes, then resumed; {res.detail[:160]}")
            return core.with_watch(res, watch)

        add(
            f"memory:{name}",
            f"{log} of RUN a 2 GB sparse file; " + " ".join(argv_fn(Path("RUN")))[:200],
            "error, bounded memory",
            body,
            weight=8,
        )

    sparse_log(
        "report-episodes-2GB",
        "episodes.csv",
        lambda r: [MATE, "report", str(r), "--out", str(r.parent / "rep"), "--bootstrap-samples", "100"],
    )
    sparse_log("curves-episodes-2GB", "episodes.csv", lambda r: [MATE, "curves", str(r), "--out", str(r.parent / "c.csv")])
    sparse_log(
        "resume-metrics-2GB",
        "metrics.csv",
        lambda r: [MATE, "train", "--resume", str(r), "--steps", "1500", "--no-progress"],
        recovers=True,
    )
    sparse_log("resume-config-2GB", "config.json", lambda r: [MATE, "train", "--resume", str(r), "--steps", "1500", "--no-progress"])

    def sparse_input(name: str, argv_fn: Callable[[Path], list[str]]) -> None:
        def body(d: Path) -> Result:
            f = core.sparse_file(d / "big.csv", 2 * GIB)
            p = core.run(argv_fn(f), cwd=d, timeout=120, limits=_limits(address_space=4 * GIB))
            res = core.classify(p, "error")
            if p.maxrss_kb > (1 << 20):
                return Result("wrong", f"peak RSS {p.maxrss_kb // 1024} MB for a 2 GB sparse input; {res.detail[:200]}")
            return res

        add(f"memory:{name}", " ".join(argv_fn(Path("BIG")))[:300], "error, bounded memory", body, weight=8)

    sparse_input("tsne-2GB", lambda f: [MATE, "tsne", str(f), "--task", "lbf-8x8-2p-2f", "--out", str(f.parent / "ts")])
    sparse_input(
        "mixing-frames-2GB",
        lambda f: [
            MATE,
            "mixing",
            str(core.embed_file(work, "embed-mix", core.mix_bundle(work))),
            "--task",
            "lbf-8x8-2p-2f",
            "--frames",
            str(f),
            "--out",
            str(f.parent / "mx"),
        ],
    )
    sparse_input(
        "report-compare-2GB",
        lambda f: [
            MATE,
            "report",
            str(core.maa2c_run(work)),
            "--compare",
            str(f),
            "--out",
            str(f.parent / "rep"),
            "--bootstrap-samples",
            "100",
        ],
    )

    # --- file-descriptor limit ------------------------------------------------------------------
    fd_cases = [
        ("train", lambda d: [MATE, "train", *base_train, "--steps", "100", "--run-dir", str(d / "run")], "any"),
        ("export", lambda d: [MATE, "export", str(core.maa2c_run(work)), "--out", str(d / "b")], "any"),
        (
            "grid",
            lambda d: [
                MATE,
                "grid",
                "--rows",
                "lbf-8x8-2p-2f/lbf-10x10-2p-2f-coop",
                "--methods",
                "scratch",
                "--seeds",
                "1",
                "--out",
                str(d / "g"),
                "--test-steps",
                "100",
                "--workers",
                "1",
                "--no-progress",
                "--eval-episodes",
                "1",
            ],
            "any",
        ),
        ("rt-eval-ort", lambda d: [MATE_RT, "eval", str(core.mix_bundle(work)), "--episodes", "2", "--backend", "ort"], "any"),
        (
            "rt-embed-native",
            lambda d: [
                MATE_RT,
                "embed",
                str(core.mix_bundle(work)),
                "--episodes",
                "2",
                "--backend",
                "native",
                "--out",
                str(d / "e.parquet"),
            ],
            "any",
        ),
        (
            "analyse",
            lambda d: [MATE, "analyse", str(core.mix_bundle(work)), "--out", str(d / "an"), "--episodes", "2", "--max-points", "100"],
            "any",
        ),
        ("report", lambda d: [MATE, "report", str(core.maa2c_run(work)), "--out", str(d / "rep"), "--bootstrap-samples", "100"], "any"),
    ]
    for name, fn, exp in fd_cases:
        add(
            f"ulimit-n-20:{name}",
            "ulimit -n 20; " + " ".join(str(x) for x in fn(Path("CASE")))[:300],
            exp,
            simple(fn, exp, 180, pre=_limits(nofile=20)),
            weight=8,
        )

    # --- outputs on /proc ---------------------------------------------------------------------
    proc = [
        ("train-run-dir", lambda d: [MATE, "train", *base_train, "--steps", "100", "--run-dir", "/proc/mate-probe-run"]),
        ("export-out", lambda d: [MATE, "export", str(core.maa2c_run(work)), "--out", "/proc/self/mate-probe-bundle"]),
        (
            "rt-embed-out",
            lambda d: [MATE_RT, "embed", str(core.mix_bundle(work)), "--episodes", "2", "--backend", "native", "--out", "/proc/self/e.csv"],
        ),
        ("render-out", lambda d: [MATE, "render", "--task", "lbf-8x8-2p-2f", "--steps", "3", "--out", "/proc/self/status"]),
        ("rt-render-out", lambda d: [MATE_RT, "render", "--task", "lbf-8x8-2p-2f", "--steps", "3", "--out", "/proc/self/status"]),
        ("curves-out", lambda d: [MATE, "curves", str(core.maa2c_run(work)), "--out", "/proc/self/comm"]),
    ]
    for name, fn in proc:
        add(f"proc:{name}", " ".join(str(x) for x in fn(Path("CASE")))[:300], "error", simple(fn, "error", 90), weight=4)

    # --- a path too long, a deep folder --------------------------------------------------------
    add(
        "path:run-dir-5000-chars",
        "mate train --run-dir <5000 chars>",
        "error",
        simple(lambda d: [MATE, "train", *base_train, "--steps", "100", "--run-dir", str(d / (("x" * 250 + "/") * 20))], "error", 90),
    )
    add(
        "path:export-out-name-300-chars",
        "mate export RUN --out <300-char name>",
        "error",
        simple(lambda d: [MATE, "export", str(core.maa2c_run(work)), "--out", str(d / ("y" * 300))], "error", 90),
    )
    return out
