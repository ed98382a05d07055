"""SIGTERM handled as Ctrl-C while a run records or serves a view, so the ``finally`` that
finishes the record (and stops the view) runs whichever of the two stops it; and both held back
while a record writes a step (`deferred_interrupts`), so the interrupt never lands inside the
MCAP writer's bookkeeping."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt in the main thread (elsewhere: no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Within the block SIGINT and SIGTERM are only noted; at its end the first one noted goes to
    the handler that was in place (Ctrl-C's KeyboardInterrupt, `sigterm_as_interrupt`'s, or the
    default action). Outside the main thread (where no handler runs): a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[tuple[int, object]] = []

    def note(signum, frame):
        noted.append((signum, frame))

    old = {s: signal.signal(s, note) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        if noted:
            signum, frame = noted[0]
            handler = old[signum]
            if callable(handler):
                handler(signum, frame)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), signum)


__all__ = ["deferred_interrupts", "sigterm_as_interrupt"]
