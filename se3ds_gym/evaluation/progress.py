"""One progress display for a run's units: done / total, failures, and what is running.

On a terminal it is a tqdm bar. Anywhere else (a log file, CI) it writes a plain line when
something changed, at most once every ``interval_s``, and always the last state, so a log
gets a few lines instead of a bar redrawn with carriage returns.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence

__all__ = ["UnitProgress"]


def _running_text(running: Sequence[str], limit: int = 2) -> str:
    if not running:
        return ""
    more = f" (+{len(running) - limit} more)" if len(running) > limit else ""
    return "running " + ", ".join(running[:limit]) + more


class UnitProgress:
    """Progress of a run's units.

    Parameters
    ----------
    total : int
        Units in the run.
    done : int
        Units already stored (a resumed run).
    enabled : bool
        False shows nothing.
    stream : file, optional
        Where to write (default ``sys.stderr``).
    interval_s : float
        Off a terminal: the shortest time between two lines, s.
    """

    def __init__(
        self,
        total: int,
        *,
        done: int = 0,
        enabled: bool = True,
        stream=None,
        interval_s: float = 5.0,
    ) -> None:
        self.total = total
        self.done = done
        self.failed = 0
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.interval_s = interval_s
        self._running: list[str] = []
        self._last_line = ""
        self._last_time = -float("inf")
        self._bar = None
        if enabled and getattr(self.stream, "isatty", lambda: False)():
            from tqdm.auto import tqdm

            self._bar = tqdm(
                total=total, initial=done, unit="unit", file=self.stream, dynamic_ncols=True
            )

    def running(self, names: Sequence[str]) -> None:
        """The units running now."""
        self._running = list(names)
        self._show()

    def finished(self, name: str, *, failed: bool = False) -> None:
        """One unit finished (``failed``: it raised)."""
        self.done += 1
        self.failed += failed
        self._running = [n for n in self._running if n != name]
        if self._bar is not None:
            self._bar.update()
        self._show()

    def _text(self) -> str:
        failed = f", {self.failed} failed" if self.failed else ""
        running = _running_text(self._running)
        return f"units {self.done}/{self.total} done{failed}" + (f"; {running}" if running else "")

    def _show(self, *, force: bool = False) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            failed = f"{self.failed} failed; " if self.failed else ""
            self._bar.set_postfix_str(failed + _running_text(self._running), refresh=True)
            return
        line = self._text()
        now = time.monotonic()
        if line != self._last_line and (force or now - self._last_time >= self.interval_s):
            print(f"se3ds-eval: {line}", file=self.stream, flush=True)
            self._last_line, self._last_time = line, now

    def close(self) -> None:
        """Show the final state and release the bar."""
        self._running = []
        if self._bar is not None:
            self._show()
            self._bar.close()
            self._bar = None
        else:
            self._show(force=True)
