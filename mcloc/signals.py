"""The user's stop, handled for a while: Ctrl-C (SIGINT, from a terminal) and SIGTERM (from ``kill`` or a batch
system such as Slurm at its time limit or on preemption) take the same path, so a run stopped either way keeps
its work and resumes. The command-line tools exit with 128 + the signal's number: 130, or 143 for SIGTERM."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any

STOPS = (signal.SIGINT, signal.SIGTERM)
# what each signal does when no one has handled it: Python's KeyboardInterrupt, and the OS's end of the process
_DEFAULTS = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}

_last = [signal.SIGINT]  # the stop signal received last by a handler installed here


def last_stop() -> int:
    """The signal that stopped the run (SIGINT when none was received through :func:`stops_handled`)."""
    return _last[0]


def stop_words() -> tuple[str, int]:
    """``("interrupted", 130)`` after Ctrl-C, ``("stopped by SIGTERM", 143)``: the CLIs' words and exit code for
    :func:`last_stop`."""
    signum = last_stop()
    word = "interrupted" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
    return word, 128 + signum


def raise_stop(signum: int, frame: Any) -> None:
    """A handler for :func:`stops_handled`: either signal raises KeyboardInterrupt, as Ctrl-C does by default."""
    raise KeyboardInterrupt


@contextlib.contextmanager
def stops_handled(handler: Callable[[int, Any], Any] | signal.Handlers, only_over_default: bool = False,
                  signals: tuple[int, ...] = STOPS) -> Iterator[None]:
    """SIGINT and SIGTERM handled by ``handler`` (a function, or ``signal.SIG_IGN``) while inside, the previous
    handlers back after. Only in the main thread, where Python runs handlers; with ``only_over_default``, each
    signal only over its default (Python's KeyboardInterrupt for SIGINT, the end of the process for SIGTERM): a
    caller's handler, or a signal ignored from the start (SIGINT in a job a shell put in the background), is left
    alone. ``signals``: SIGINT alone, say, where a process's SIGTERM must keep its meaning."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if callable(handler):
        user = handler

        def handler(signum: int, frame: Any) -> Any:
            _last[0] = signum
            return user(signum, frame)

    _last[0] = signal.SIGINT
    old = {s: signal.getsignal(s) for s in signals}
    mine = [s for s in signals if not only_over_default or old[s] is _DEFAULTS[s]]
    for s in mine:
        signal.signal(s, handler)
    try:
        yield
    finally:
        for s in mine:
            signal.signal(s, old[s])


def ignore_stops() -> None:
    """For a helper process that its parent stops (a plugin host, the benchmark's worker): a stop sent to the
    whole process group (a terminal's Ctrl-C, Slurm's SIGTERM) is the parent's to act on, which then ends it
    after it has handed back what it holds."""
    for s in STOPS:
        signal.signal(s, signal.SIG_IGN)
