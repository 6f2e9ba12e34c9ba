"""The env lifecycle: ``step`` needs an episode started by a reset that succeeded, and nothing
runs after ``close``."""

from __future__ import annotations

from gymnasium.error import ClosedEnvironmentError, ResetNeeded

__all__ = ["Lifecycle"]


class Lifecycle:
    """State of one env instance: open or closed, and whether an episode is running.

    Parameters
    ----------
    name : str
        The env's class name, for messages.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.closed = False
        self.live = False
        self.reset_failure: str | None = None

    def check_open(self, call: str) -> None:
        """Raise ``ClosedEnvironmentError`` after :meth:`close`."""
        if self.closed:
            raise ClosedEnvironmentError(
                f"{call}() after close(): this {self.name} is closed; make a new env"
            )

    def start_reset(self) -> None:
        """A reset begins: no episode runs until it succeeds."""
        self.check_open("reset")
        self.live = False

    def end_reset(self, error: BaseException | None = None) -> None:
        """The reset succeeded (``error`` None) or raised ``error``."""
        self.live = error is None
        self.reset_failure = None if error is None else f"{type(error).__name__}: {error}"

    def check_step(self) -> None:
        """Raise unless ``step`` may run: open, and an episode started by a good reset."""
        self.check_open("step")
        if not self.live:
            why = (
                f"the last reset() failed ({self.reset_failure}); call reset() again"
                if self.reset_failure is not None
                else "call reset() first"
            )
            raise ResetNeeded(f"step() without a started episode: {why}")

    def close(self) -> None:
        self.closed = True
        self.live = False
