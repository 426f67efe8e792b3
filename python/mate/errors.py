"""The exception classes of the project, declared once.

Every error raised on purpose by ``mate`` derives from :class:`MateError` *and* from the builtin
that fits it, so callers can catch either (``except KeyError`` works for an unknown task id).
The compiled module ``mate._core`` raises these classes (mapping in ``rust/mate-py/src/errors.rs``).
"""

from __future__ import annotations

__all__ = [
    "MateError",
    "UnknownTaskError",
    "InvalidActionError",
    "BufferError",
    "TaskFileError",
    "LayoutError",
    "ConfigError",
    "StateError",
    "LifecycleError",
    "MateIOError",
    "AnalysisError",
    "UsageError",
    "MissingExtraError",
    "TrainingError",
    "NonFiniteLossError",
    "TrainingInterrupted",
    "CheckpointEncodeError",
    "ExportError",
    "ReportError",
]


class MateError(Exception):
    """Base class of every error raised by mate."""


class UnknownTaskError(MateError, KeyError):
    """A task id that is not registered. The message lists the valid ids."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class InvalidActionError(MateError, ValueError):
    """An action index out of range, or an actions array of the wrong shape or dtype."""


class BufferError(MateError, ValueError):  # noqa: A001 - deliberately namespaced under mate.errors
    """An output buffer of the wrong shape, dtype or memory layout."""


class TaskFileError(MateError, ValueError):
    """A malformed task file or task definition."""


class LayoutError(TaskFileError):
    """A malformed RWARE layout string; ``line`` and ``column`` (1-based) say where."""

    line: int
    column: int


class ConfigError(MateError, ValueError):
    """An invalid parameter (environment configuration, variant index, env index...)."""


class StateError(MateError, ValueError):
    """A state that cannot be loaded into an environment."""


class LifecycleError(MateError, RuntimeError):
    """Stepping before ``reset``, after the episode ended, or after ``close``."""


class MateIOError(MateError, OSError):
    """Writing an output file failed."""


class AnalysisError(MateError, ValueError):
    """Embedding analysis input that cannot be used: a missing, empty or malformed embedding file,
    frames of a different episode, or a missing ``mate-rt`` binary."""


class UsageError(MateError, ValueError):
    """Command-line options that are invalid together (the `mate` command prints them as
    ``mate: error: ...`` with exit code 2, like argparse's own errors)."""


class MissingExtraError(MateError, ImportError):
    """A command needs an optional dependency group (``pip install 'mate-rl[EXTRA]'``) that is
    not installed; ``extra`` names the group, ``module`` the missing module."""

    def __init__(self, message: str, *, extra: str, module: str):
        super().__init__(message)
        self.extra = extra
        self.module = module


class TrainingError(MateError, ValueError):
    """A user-facing training error: bad option, unknown name, mismatched sizes, bad checkpoint."""


class NonFiniteLossError(TrainingError):
    """A loss became NaN or Inf; the run stopped and the last good checkpoint was kept."""


class TrainingInterrupted(TrainingError):
    """SIGINT or SIGTERM arrived and the run stopped at a safe point.

    `signum` is the signal (the CLI exits with 128 + signum), `run_dir` the run folder (None when
    the signal came before a run began), `completed` whether the run had nevertheless finished
    (the signal came during its final evaluation, which ends in the finished checkpoint and
    summary.json anyway): then there is nothing to resume. The message says what was saved; the
    CLI adds how to continue, which depends on the command that ran."""

    def __init__(self, message: str, *, signum: int = 2, run_dir: object = None, completed: bool = False):
        super().__init__(message)
        self.signum = signum
        self.run_dir = run_dir
        self.completed = completed

    def __reduce__(self) -> tuple:  # keeps the attributes across processes (grid workers)
        return (_interrupted, (str(self), self.signum, self.run_dir, self.completed))


def _interrupted(message: str, signum: int, run_dir: object, completed: bool) -> TrainingInterrupted:
    return TrainingInterrupted(message, signum=signum, run_dir=run_dir, completed=completed)


class CheckpointEncodeError(TrainingError, TypeError):
    """A payload value that a checkpoint cannot hold (not a tensor, array or plain data)."""


class ExportError(TrainingError):
    """Export failed: bad run folder, unsupported network layout, or a model failed its checks."""


class ReportError(MateError):
    """Run folders that cannot be reported (none found, malformed, or inconsistent)."""
