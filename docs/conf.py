"""Sphinx configuration of the se3ds-gym API reference (built by ``make docs``)."""

import sys
from pathlib import Path

# The checkout's packages, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import se3ds_gym

project = "se3ds-gym"
author = "se3ds-gym developers"
release = se3ds_gym.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.doctest",
    "numpydoc",
]

exclude_patterns = ["_build"]
html_theme = "alabaster"
html_static_path: list[str] = []

# API pages list their members explicitly in source order; numpydoc renders the numpy-style
# sections (Parameters, Returns, Attributes, ...). Class members are documented by autodoc,
# so numpydoc's own member tables are off.
autodoc_default_options = {
    "members": True,
    "member-order": "bysource",
    "show-inheritance": True,
}
numpydoc_show_class_members = False
numpydoc_attributes_as_param_list = False

# The examples in the docstrings are doctests (``make docs`` runs the doctest builder).
doctest_global_setup = """
import numpy as np
np.set_printoptions(precision=4, suppress=True)
"""


def _skip_foreign_members(app, what, name, obj, skip, options):
    """Leave out what other libraries add to every class: scikit-learn's metadata routing
    (``set_fit_request``, ``get_metadata_routing``) and the methods of ``Exception``."""
    owner = getattr(obj, "__objclass__", None)
    module = getattr(obj, "__module__", None) or getattr(owner, "__module__", None) or ""
    if module.split(".")[0] in {"sklearn", "builtins"}:
        return True
    if name.startswith("set_") and name.endswith("_request"):
        return True
    return None


def setup(app):
    app.connect("autodoc-skip-member", _skip_foreign_members)
