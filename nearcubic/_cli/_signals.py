"""Clean stops on SIGINT and SIGTERM for the long-running subcommands (private).

While a :class:`SignalStop` is active, the first SIGINT (Ctrl-C) or SIGTERM calls its `stop`
callback instead of ending the process, so the command can finish its work in order (the live
pipeline publishes its last window, the player reports every frame) and exit with
:func:`SignalStop.exit_code`: 128 + the signal number (130, 143), the shell's and python-can's
convention. A second signal acts as it normally would (SIGINT raises KeyboardInterrupt).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

#: Exit code of a command stopped by signal N: SIGNAL_EXIT_BASE + N.
SIGNAL_EXIT_BASE = 128
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class SignalStop:
    """Context manager: route SIGINT and SIGTERM to `stop` (main thread only; elsewhere a
    no-op, signals keep their handlers)."""

    def __init__(self, stop: Callable[[], None]) -> None:
        self._stop = stop
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def _handle(self, signum, _frame) -> None:
        self.signum = signum
        for sig in STOP_SIGNALS:  # a second signal: what it did before
            signal.signal(sig, self._previous.get(sig, signal.SIG_DFL))
        self._stop()

    def __enter__(self) -> SignalStop:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    @property
    def name(self) -> str:
        """``"SIGINT"``/``"SIGTERM"``, or ``""`` when no signal came."""
        return signal.Signals(self.signum).name if self.signum is not None else ""

    @property
    def exit_code(self) -> int | None:
        """128 + the signal number, or None when no signal came."""
        return None if self.signum is None else SIGNAL_EXIT_BASE + self.signum
