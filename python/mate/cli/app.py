"""The ``mate`` command.

Subcommands: ``demo`` (the built-in default job: random play on a default task, returns, steps/s
and a GIF), ``tasks`` (the task registry), ``render`` (a GIF of random play for any task), and the
training, export, report and analysis commands of the `*_cli` modules.

The parser is built from the `*_cli` modules only, which import neither torch nor scipy (nor the
modules that do): `mate --help`, `mate <command> --help` and `mate tasks` answer in a fraction of
a second with only the base install. A command's implementation is imported when it runs; a
command whose optional dependencies are missing says which extra to install
(`pip install 'mate-rl[analysis]'`), before anything starts.

Errors: every expected failure (a bad option, a bad file, an I/O error, a full disk) is one
``mate: error: ...`` line on stderr and exit code 2; a stop asked for by SIGINT / SIGTERM is one
plain ``mate: ...`` line saying what was saved and how to continue, and exit code 130 / 143
(128 + the signal); a closed stdout (``mate tasks | head -1``) ends quietly with exit code 141, as a
SIGPIPE would. ``mate --debug ...`` shows the Python traceback instead.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, NoReturn

from mate._extras import extra_of, installed, missing_extra
from mate.cli import types as ct
from mate.errors import MateError, TrainingInterrupted

DEFAULT_TASK = "rware-tiny-2ag"


def _random_gif(task: str, seed: int, steps: int, out: Path, variant: int | None = None) -> tuple[int, list[float]]:
    """Play uniformly random actions for up to ``steps`` steps (one episode) and write a GIF."""
    import numpy as np

    from mate import envs

    env = envs.make(task, seed=seed, render_mode="rgb_array", variant=variant)
    rng = np.random.default_rng(seed)
    env.reset()
    frames = [np.asarray(env.render(), dtype=np.uint8)]  # rgb_array mode: an (H, W, 3) picture
    returns = np.zeros(env.info.n_agents)
    for _ in range(steps):
        actions = {a: int(rng.integers(env.info.n_actions)) for a in env.agents}
        _, rewards, term, trunc, _ = env.step(actions)
        returns += [rewards[a] for a in env.possible_agents]
        frames.append(np.asarray(env.render(), dtype=np.uint8))
        if not env.agents:
            break
    out.parent.mkdir(parents=True, exist_ok=True)
    envs.save_gif(out, frames, delay_cs=8)
    return len(frames) - 1, returns.tolist()


DEMO_BLOCK_ACTIONS = 1 << 22
"""Actions `mate demo` draws at once (4 Mi int64s: 32 MiB), whatever its --steps."""


def cmd_demo(args: argparse.Namespace) -> int:
    import numpy as np

    from mate import envs

    info = envs.task_info(args.task)
    print(f"task {info.id}: {info.description}")
    print(
        f"  agents {info.n_agents}, obs {info.obs_dim}, actions {info.n_actions}, episode limit {info.episode_limit}, variants {info.n_variants}"
    )
    vec = envs.VecEnv(args.task, args.num_envs, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    vec.reset()
    n_steps = max(1, args.steps // args.num_envs)
    # Actions are drawn a block at a time, outside the timed stepping, and finished episodes are
    # summarised as they come: memory stays bounded for any --steps (10^10 steps is hours, not GiB).
    block = max(1, min(n_steps, DEMO_BLOCK_ACTIONS // (args.num_envs * info.n_agents)))
    elapsed, done = 0.0, 0
    count, total, low, high, total_len = 0, 0.0, np.inf, -np.inf, 0
    shown: list[dict[str, Any]] = []
    while done < n_steps:
        actions = rng.integers(0, info.n_actions, size=(min(block, n_steps - done), args.num_envs, info.n_agents), dtype=np.int64)
        start = time.perf_counter()
        for a in actions:
            vec.step(a)
        elapsed += time.perf_counter() - start
        done += len(actions)
        for e in vec.pop_episodes():
            count, total, total_len = count + 1, total + e["return"], total_len + e["length"]
            low, high = min(low, e["return"]), max(high, e["return"])
            if len(shown) < args.show:
                shown.append(e)
    env_steps = n_steps * args.num_envs
    print(f"random play: {env_steps} env steps over {args.num_envs} envs in {elapsed:.3f} s")
    print(
        f"  {env_steps / elapsed:,.0f} env steps/s, {env_steps * info.n_agents / elapsed:,.0f} agent steps/s (including Python action indexing)"
    )
    if count:
        print(f"  {count} episodes: mean return {total / count:.3f} (min {low:.3f}, max {high:.3f}), mean length {total_len / count:.1f}")
        for e in shown:
            per_agent = ", ".join(f"{r:.3f}" for r in e["agent_returns"])
            print(
                f"    env {e['env']} variant {info.variants[e['variant']]}: return {e['return']:.3f} [{per_agent}] in {e['length']} steps"
            )
    steps, returns = _random_gif(args.task, args.seed, info.episode_limit if args.gif_steps <= 0 else args.gif_steps, Path(args.gif))
    print(f"wrote {args.gif}: {steps} steps of random play, returns {[round(r, 3) for r in returns]}")
    return 0


def cmd_tasks(args: argparse.Namespace) -> int:
    # straight from the compiled registry (the source of `mate.envs.list_tasks`): a listing must
    # not wait for numpy, gymnasium and pettingzoo to import
    from mate import _core

    tasks = sorted(_core.list_tasks(), key=lambda t: t["id"])
    if args.json:
        keys = ("id", "family", "n_agents", "obs_dim", "n_actions", "episode_limit", "variants")
        print(json.dumps([{k: t[k] for k in keys} for t in tasks], indent=1))
        return 0
    lines = [f"{'id':28} {'agents':>6} {'obs':>5} {'acts':>4} {'limit':>5} {'variants':>8}  description"]
    for t in tasks:
        lines.append(
            f"{t['id']:28} {t['n_agents']:6} {t['obs_dim']:5} {t['n_actions']:4} {t['episode_limit']:5} {len(t['variants']):8}  {t['description']}"
        )
    print("\n".join(lines))
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    steps, returns = _random_gif(args.task, args.seed, args.steps, Path(args.out), args.variant)
    print(f"wrote {args.out}: {steps} steps of random play on {args.task}, returns {[round(r, 3) for r in returns]}")
    return 0


# ---------------------------------------------------------------------------------------------
# optional dependencies

COMMAND_NEEDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "train": ("train", ("torch", "safetensors")),
    "fine-tune": ("train", ("torch", "safetensors")),
    "table1-row": ("train", ("torch", "safetensors")),
    "grid": ("train", ("torch", "safetensors")),
    "train-bench": ("train", ("torch", "safetensors")),
    "export": ("export", ("torch", "safetensors", "onnx", "onnxruntime")),
    "eval": ("export", ("onnxruntime",)),
    "report": ("analysis", ("scipy", "matplotlib")),
    "tsne": ("analysis", ("sklearn", "matplotlib")),
    "mixing": ("analysis", ("matplotlib", "PIL")),
    "analyse": ("analysis", ("sklearn", "matplotlib", "PIL")),
}
"""Command -> (the extra it needs, the modules checked before it starts). The other commands run
with the base install."""


def check_extra(command: str) -> None:
    """Raise `MissingExtraError` when a module that `command` needs is not installed (found
    without importing it)."""
    need = COMMAND_NEEDS.get(command)
    if need is None:
        return
    extra, modules = need
    for module in modules:
        if not installed(module):
            raise missing_extra(module, extra, command)


# ---------------------------------------------------------------------------------------------
# the parser


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``mate: error: <what> (see `mate <command> --help`)``."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"mate: error: {message} (see `{self.prog} --help`)\n")


GLOBAL_OPTIONS: dict[str, dict[str, Any]] = {
    "--tasks-file": {
        "action": "append",
        "default": [],
        "metavar": "PATH",
        "help": "register the tasks of a .toml/.json task file first (repeatable)",
    },
    "--debug": {"action": "store_true", "help": "show Python tracebacks instead of one-line error messages"},
}
"""mate's own options, given before the command (read by the parser and by :func:`split_argv`)."""


def split_argv(argv: list[str]) -> tuple[list[str], list[str] | None]:
    """`argv` cut after the `rt` command word: (mate's part, mate-rt's arguments), or (argv, None)
    when the command is not `rt`. Only mate's own options (:data:`GLOBAL_OPTIONS`) may come
    before the command."""
    from mate.cli.rt import COMMAND

    i = 0
    while i < len(argv):
        flag, eq, _ = argv[i].partition("=")
        if flag not in GLOBAL_OPTIONS:
            break
        takes_value = GLOBAL_OPTIONS[flag]["action"] != "store_true"
        i += 2 if takes_value and not eq else 1
    if i < len(argv) and argv[i] == COMMAND:
        return argv[: i + 1], argv[i + 1 :]
    return argv, None


def build_parser() -> argparse.ArgumentParser:
    """The `mate` parser; imports only the `*_cli` modules (no torch, no scipy)."""
    from mate.cli import analysis as analysis_cli
    from mate.cli import eval as eval_cli
    from mate.cli import export as export_cli
    from mate.cli import report as report_cli
    from mate.cli import rt as rt_cli
    from mate.cli import train as train_cli

    p = _Parser(prog="mate", description="MATE-RL: multi-agent task embeddings for teamwork adaptation.")
    for flag, settings in GLOBAL_OPTIONS.items():
        p.add_argument(flag, **settings)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    d = sub.add_parser("demo", help="random play on a task: returns, steps/s and a GIF (the default job)")
    d.add_argument("--task", default=DEFAULT_TASK, help=f"task id (default {DEFAULT_TASK}; see `mate tasks`)")
    d.add_argument("--num-envs", type=ct.count(1, ct.MAX_ENVS), default=64, help="parallel envs for the throughput run (default 64)")
    d.add_argument("--steps", type=ct.steps(1, 10**8), default=200_000, help="total env steps of random play, at most 1e8 (default 200000)")
    d.add_argument("--seed", type=ct.seed, default=0, help="seed (default 0)")
    d.add_argument("--gif", default="out/demo.gif", help="GIF path (default out/demo.gif)")
    d.add_argument("--gif-steps", type=ct.count(0, 100_000), default=0, help="steps in the GIF (default: one full episode)")
    d.add_argument("--show", type=ct.count(0, 1_000_000), default=5, help="episodes to list (default 5)")
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser("tasks", help="list the registered tasks")
    t.add_argument("--json", action="store_true", help="print JSON")
    t.set_defaults(func=cmd_tasks)

    r = sub.add_parser("render", help="write a GIF of random play for any task")
    r.add_argument("--task", default=DEFAULT_TASK, help=f"task id (default {DEFAULT_TASK})")
    r.add_argument("--steps", type=ct.count(1, 100_000), default=100, help="max steps (default 100; stops at episode end)")
    r.add_argument("--seed", type=ct.seed, default=0, help="seed (default 0)")
    r.add_argument("--variant", type=ct.count(0, 1_000_000), default=None, help="pin one variant (default: drawn)")
    r.add_argument("--out", default="out/random.gif", help="GIF path (default out/random.gif)")
    r.set_defaults(func=cmd_render)

    train_cli.register(sub)
    export_cli.register(sub)
    eval_cli.register(sub)
    report_cli.register(sub)
    analysis_cli.register(sub)
    rt_cli.register(sub)
    for name, sp in sub.choices.items():
        # `mate train --debug ...` works too; SUPPRESS keeps a flag given before the command
        sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        need = COMMAND_NEEDS.get(name)
        if need is not None and sp.epilog is None:
            sp.epilog = f"needs the '{need[0]}' extra: pip install 'mate-rl[{need[0]}]'"
    return p


# ---------------------------------------------------------------------------------------------
# running a command


def _one_line(err: BaseException) -> str:
    text = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
    return text or type(err).__name__


def _io_message(err: OSError) -> str:
    what = err.strerror or str(err)
    where = f"{err.filename}: " if err.filename else ""
    if isinstance(err, MateError):
        return _one_line(err)
    return f"{where}{what}"


def _drop_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's final flush cannot fail again."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
        os.close(fd)
    except (OSError, ValueError, AttributeError):
        pass


def _flush_stdout() -> None:
    if sys.stdout is not None:
        sys.stdout.flush()


RESUMED_BY_TRAIN = ("train", "fine-tune")
"""Commands whose interrupted run continues with `mate train --resume DIR`; the others (`table1-row`,
`grid`) continue when the same command runs again."""


def interrupted_message(err: TrainingInterrupted, command: str, argv: list[str]) -> str:
    """What to print when a run stopped on a signal: what was saved, and the command that
    continues it (the same command line for the commands that resume their phases themselves)."""
    import shlex

    if err.completed or err.run_dir is None:
        return f"mate: {err}"
    if command in RESUMED_BY_TRAIN:
        return f"mate: {err}; continue with `mate train --resume {shlex.quote(str(err.run_dir))}`"
    return f"mate: {err}; continue by running the same command again: `mate {shlex.join(argv)}`"


def main(argv: list[str] | None = None) -> int:
    """Run `mate` with `argv` (default: the process's arguments); returns the exit code."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    argv, rt_args = split_argv(argv)  # `mate rt ...`: the rest is mate-rt's, unparsed
    args = parser.parse_args(argv)
    if rt_args is not None:
        args.rt_args = rt_args
    debug = bool(getattr(args, "debug", False))
    try:
        check_extra(args.command)
        if args.tasks_file:
            from mate import _core

            for path in args.tasks_file:
                _core.register_task_file(str(path))
        code = int(args.func(args) or 0)
        _flush_stdout()
        return code
    except BrokenPipeError:
        # the reader went away (`mate tasks | head -1`): stop quietly, as a SIGPIPE would
        _drop_stdout()
        if debug:
            raise
        return 141
    except KeyboardInterrupt:
        if debug:
            raise
        print("mate: interrupted", file=sys.stderr)
        return 130
    except TrainingInterrupted as err:
        if debug:
            raise
        _flush_stdout()
        print(interrupted_message(err, args.command, argv), file=sys.stderr)
        return 128 + err.signum
    except ModuleNotFoundError as err:
        extra = extra_of(err.name)
        if debug or extra is None:
            raise
        print(f"mate: error: {missing_extra(str(err.name), extra, args.command)}", file=sys.stderr)
        return 2
    except MateError as err:
        if debug:
            raise
        print(f"mate: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except OSError as err:  # I/O: a full disk, a read-only folder, a path that is a file...
        if debug:
            raise
        try:
            _flush_stdout()
        except OSError:
            _drop_stdout()
        print(f"mate: error: {_io_message(err)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
