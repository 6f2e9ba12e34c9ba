"""The look shared by every figure of a comparison: colours and hatches per policy, PNG output."""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

#: Colour of the j-th policy (cycled).
COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
#: Hatch of the j-th policy's boxes (cycled), so that the boxes differ without colour too.
HATCHES = ("", "//", "..", "xx", "\\\\", "oo")


def policy_colour(j: int) -> str:
    """The colour of the ``j``-th policy."""
    return COLOURS[j % len(COLOURS)]


def save_png(fig: Figure, path) -> Path:
    """Write ``fig`` to ``path`` as a PNG (100 dpi) and return the path."""
    path = Path(path)
    fig.savefig(path, dpi=100)
    return path
