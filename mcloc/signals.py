"""Ctrl-C (SIGINT) handled for a while, for the command-line tools' runs and the processes they start."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any


@contextlib.contextmanager
def sigint_handled(handler: Callable[[int, Any], Any] | signal.Handlers, only_over_default: bool = False
                   ) -> Iterator[None]:
    """SIGINT handled by ``handler`` (a function, or ``signal.SIG_IGN``) while inside, the previous handler back
    after. Only in the main thread, where Python runs handlers; with ``only_over_default``, only over Python's
    own KeyboardInterrupt handler (a caller's handler, or SIGINT ignored from the start, is left alone)."""
    old = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or (
            only_over_default and old is not signal.default_int_handler):
        yield
        return
    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
