"""The look shared by every figure of a comparison: colours and hatches per policy, PNG output."""

from __future__ import annotations

import io
from pathlib import Path

from matplotlib.figure import Figure

from se3ds_gym.evaluation._files import write_file

#: Colour of the j-th policy (cycled).
COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
#: Hatch of the j-th policy's boxes (cycled), so that the boxes differ without colour too.
HATCHES = ("", "//", "..", "xx", "\\\\", "oo")


def policy_colour(j: int) -> str:
    """The colour of the ``j``-th policy."""
    return COLOURS[j % len(COLOURS)]


def save_png(fig: Figure, path) -> Path:
    """Write ``fig`` to ``path`` as a PNG (100 dpi; a whole file or none, see
    :func:`~se3ds_gym.evaluation._files.write_file`) and return the path."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=100, format="png")
    write_file(path, buf.getvalue())
    return path
