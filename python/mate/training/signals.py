"""SIGINT and SIGTERM turned into a stop request that the loop honours at its next safe point
(a checkpoint is written, the run can be resumed).
"""

from __future__ import annotations

import signal
import threading
from typing import Any, TypeVar

_Signals = TypeVar("_Signals", bound="StopSignals")


class StopSignals:
    """While active (main thread only), SIGINT and SIGTERM are recorded instead of raising, so
    the loop can finish its update, checkpoint and stop cleanly; a second signal stops at once
    (KeyboardInterrupt, unless `second_signal_stops` is off). `first` is called on the first one
    (the grid forwards it to its workers)."""

    second_signal_stops = True
    """A second signal raises KeyboardInterrupt (an impatient user); `mate grid` workers turn this
    off, where a second signal never comes from a user and must not cut a checkpoint short."""

    def __init__(self) -> None:
        self.signal: str | None = None
        """Name of the first signal (SIGINT, SIGTERM), None while none came."""
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:  # noqa: ARG002 - a signal handler's signature
        if self.signal is not None:
            if self.second_signal_stops:
                raise KeyboardInterrupt
            return
        self.signum, self.signal = signum, signal.Signals(signum).name
        self.first(signum)

    def first(self, signum: int) -> None:
        """Hook run on the first signal, inside the handler."""

    def __enter__(self: _Signals) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
