"""Ctrl-C during a unit stops the run, whatever the code it landed in did with it.

Python turns SIGINT into a ``KeyboardInterrupt`` raised wherever the interpreter next checks for
signals, and that is not always code that lets it through. A numba-compiled function that
returns an array calls back into Python to rebuild the array's type; when the
``KeyboardInterrupt`` is raised there, the function returns its result anyway and Python reports
a ``SystemError`` ("returned a result with an exception set") caused by the interrupt. An
exception raised in a ``__del__`` method or a weakref callback is printed and dropped. A unit that
took such a ``SystemError`` for a failed fit, or finished after its interrupt was dropped, would
be recorded and the run would go on.

:func:`watch_interrupts` counts the SIGINTs that arrive during a block without changing what
they do (the handler in place is still called, so a ``KeyboardInterrupt`` is still raised), and
:func:`caused_by_interrupt` recognises an exception raised because of a ``KeyboardInterrupt``.

:func:`signals_as_interrupts` makes SIGTERM (``kill``, a batch system's stop) and SIGHUP (a
closed terminal) stop a run as Ctrl-C does: they raise ``KeyboardInterrupt`` and are counted
like a SIGINT, so the same clean-up runs (workers stopped, finished units kept).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = [
    "TERMINATING_SIGNALS",
    "caused_by_interrupt",
    "signals_as_interrupts",
    "watch_interrupts",
]

#: Signals that :func:`signals_as_interrupts` turns into a ``KeyboardInterrupt``.
TERMINATING_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name)
)

#: SIGINTs (and, under :func:`signals_as_interrupts`, SIGTERMs and SIGHUPs) received in this
#: process while a watch was installed.
_received = 0


class _CountingHandler:
    """A SIGINT handler that counts the signal, then calls the handler it replaced."""

    def __init__(self, previous: Callable) -> None:
        self.previous = previous

    def __call__(self, signum, frame):
        global _received
        _received += 1
        return self.previous(signum, frame)


@contextmanager
def watch_interrupts() -> Iterator[Callable[[], bool]]:
    """Count the SIGINTs that arrive in the block; yields ``interrupted()``.

    ``interrupted()`` is True once a SIGINT has arrived since the block began. The handler is
    installed only from the main thread (the only one Python runs signal handlers in) and only
    over a Python-level handler: with ``SIG_IGN`` nothing interrupts, with ``SIG_DFL`` the
    process ends. Blocks can nest (the outer handler already counts).
    """
    start = _received
    installed = None
    current = signal.getsignal(signal.SIGINT)
    if (
        threading.current_thread() is threading.main_thread()
        and callable(current)
        and not isinstance(current, _CountingHandler)
    ):
        installed = _CountingHandler(current)
        signal.signal(signal.SIGINT, installed)
    try:
        yield lambda: _received != start
    finally:
        if installed is not None and signal.getsignal(signal.SIGINT) is installed:
            signal.signal(signal.SIGINT, installed.previous)


def caused_by_interrupt(exc: BaseException) -> bool:
    """True if ``exc`` is, or was raised because of or while handling, a ``KeyboardInterrupt``."""
    seen: set[int] = set()
    todo: list[BaseException | None] = [exc]
    while todo:
        e = todo.pop()
        if e is None or id(e) in seen:
            continue
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        todo += [e.__cause__, e.__context__]
    return False


@contextmanager
def signals_as_interrupts() -> Iterator[Callable[[], int | None]]:
    """In the block, SIGTERM and SIGHUP raise ``KeyboardInterrupt`` (in the main thread) and
    count as interrupts for :func:`watch_interrupts`; yields ``received()``, the number of the
    last of them that arrived (None if none did). A signal that is ignored (``nohup``'s SIGHUP)
    stays ignored; outside the main thread it does nothing.
    """
    last: list[int] = []

    def handler(signum, frame):
        global _received
        _received += 1
        last.append(signum)
        raise KeyboardInterrupt(f"received {signal.Signals(signum).name}")

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in TERMINATING_SIGNALS:
            if signal.getsignal(sig) is not signal.SIG_IGN:  # nohup's SIGHUP stays ignored
                previous[sig] = signal.signal(sig, handler)
    try:
        yield lambda: last[-1] if last else None
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
