"""The API reference (docs/, built by ``make docs``) covers every public name.

Sphinx itself (warnings as errors, the docstrings' examples as doctests) runs in ``make docs``;
this checks, without Sphinx, that no public name is left out of the pages: every name in the
``__all__`` of a public package is documented, through its package's page or its module's.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"
PACKAGES = ("se3ds_gym", "se3ds_gym.envs", "se3ds_gym.evaluation", "policies", "baselines")


def _pages() -> str:
    return "\n".join(p.read_text() for p in sorted(API.glob("*.rst")))


def documented_modules() -> set[str]:
    """Modules documented with their members (the names in their ``__all__``)."""
    pages = re.findall(r"^\.\. automodule:: (\S+)\n((?:   :.*\n)*)", _pages(), flags=re.M)
    return {name for name, options in pages if ":no-members:" not in options}


def test_pages_name_real_modules():
    modules = documented_modules()
    assert "policies" in modules and "se3ds_gym.evaluation" in modules
    for name in modules:
        importlib.import_module(name)


@pytest.mark.parametrize("package", PACKAGES)
def test_every_public_name_is_documented(package):
    documented = set()  # ids of the objects that some documented module lists in __all__
    for module_name in documented_modules():
        module = importlib.import_module(module_name)
        documented.update(id(getattr(module, name)) for name in module.__all__)
    pkg = importlib.import_module(package)
    missing = []
    for name in pkg.__all__:
        obj = getattr(pkg, name)
        defined_in = getattr(obj, "__module__", None)
        if not isinstance(defined_in, str) or not defined_in.startswith(package.split(".")[0]):
            continue  # data (ids, tables, presets): documented with the module's text
        if id(obj) not in documented:
            missing.append(f"{name} ({defined_in})")
    assert not missing, f"{package}: not in docs/api/*.rst: {missing}"
