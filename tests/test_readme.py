"""Every ``python`` block of the README runs on its own, in a fresh interpreter.

Each block runs as a script in a subprocess, in an empty temporary folder, with this checkout on
``PYTHONPATH`` (so an installed copy of the package is not what is tested). Blocks that read
RoboTasks9 take its folder from ``SE3DS_ROBOTASKS9``, set here to the tests' data folder.
Shell commands are in ``sh`` blocks and are not run.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", README.read_text(), flags=re.M | re.S)


def test_readme_has_python_blocks():
    assert len(python_blocks()) >= 5


@pytest.mark.slow
@pytest.mark.sim
@pytest.mark.parametrize("index", range(len(python_blocks())))
def test_readme_block_runs(index, tmp_path, request):
    code = python_blocks()[index]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    if "SE3DS_ROBOTASKS9" in code:
        env["SE3DS_ROBOTASKS9"] = str(request.getfixturevalue("robotasks9_dir"))
    script = tmp_path / f"readme_block_{index}.py"
    script.write_text(code)
    # A generous limit: in a fresh checkout the first block to fit a policy compiles numba's
    # kernels (cached beside the sources for the blocks after it).
    proc = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, (
        f"README python block {index} failed:\n{code}\n--- stderr ---\n{proc.stderr[-4000:]}"
    )


def test_readme_relative_links_resolve():
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", README.read_text())
    local = [link for link in links if "://" not in link]
    assert "docs/index.rst" in local
    missing = [link for link in local if not (ROOT / link).exists()]
    assert not missing, f"README links to missing files: {missing}"


def _anchors(markdown: str) -> set[str]:
    """GitHub's anchors of a Markdown file's headings (lower case, punctuation but ``-`` and
    ``_`` dropped, spaces as ``-``)."""
    out = set()
    for heading in re.findall(r"^#+ (.+)$", markdown, flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
        out.add(slug)
    return out


@pytest.mark.parametrize("doc", ["README.md", "CONTRIBUTING.md", "BENCHMARKS.md"])
def test_section_links_resolve(doc):
    """Every ``[...](#section)`` and ``[...](FILE.md#section)`` link names a heading there."""
    text = (ROOT / doc).read_text()
    broken = []
    for target, anchor in re.findall(r"\]\(([\w./-]*)#([^)\s]+)\)", text):
        if "://" in target:
            continue
        other = (ROOT / doc).parent / target if target else ROOT / doc
        if not other.is_file() or anchor not in _anchors(other.read_text()):
            broken.append(f"{target}#{anchor}")
    assert not broken, f"{doc}: links to missing sections: {broken}"
