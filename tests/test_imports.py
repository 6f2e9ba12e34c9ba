"""Importing the packages registers names and does nothing else: no simulator, no HDF5, no
deep-learning or plotting library is loaded, and ``MUJOCO_GL`` is left as the user set it.

Each check runs in a fresh interpreter (this process has long imported everything).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("robosuite", "mujoco", "gymnasium_robotics", "h5py", "torch", "matplotlib")

_PROBE = """
import json, os, sys
{statement}
print(json.dumps({{
    "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
    "loaded": sorted(m for m in {heavy!r} if m in sys.modules),
}}))
"""


def _run(statement: str, **env_overrides: str | None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("MUJOCO_GL", None)
    for key, value in env_overrides.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    code = _PROBE.format(statement=statement, heavy=HEAVY)
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "statement",
    [
        "import policies",
        "import se3ds_gym",
        "import se3ds_gym.envs",
        "from se3ds_gym.envs import ENV_IDS",
    ],
)
def test_import_has_no_side_effects(statement):
    result = _run(statement, DISPLAY=None)
    assert result["MUJOCO_GL"] is None, f"{statement} set MUJOCO_GL={result['MUJOCO_GL']!r}"
    assert result["loaded"] == [], f"{statement} imported {result['loaded']}"


def test_se3ds_gym_loads_its_slow_modules_on_first_use():
    # The policies need these (scikit-learn's estimators, numba kernels); the data package
    # loads them with the names that use them.
    result = _run(
        "import sys, se3ds_gym\n"
        "slow = ('sklearn', 'numba', 'scipy.signal')\n"
        "assert not [m for m in slow if m in sys.modules], [m for m in slow if m in sys.modules]\n"
        "from se3ds_gym import NotFittedError, dtw_distance, smooth_savgol\n"
        "import sklearn.exceptions\n"
        "assert issubclass(NotFittedError, sklearn.exceptions.NotFittedError)\n"
        "assert dtw_distance.__module__ == 'se3ds_gym.metrics'\n"
        "assert smooth_savgol.__module__ == 'se3ds_gym.preprocessing'"
    )
    assert result["loaded"] == []


def test_import_registers_the_ids():
    result = _run(
        "import gymnasium as gym\n"
        "import se3ds_gym\n"
        "ids = sorted(k for k in gym.registry if k.startswith('se3ds_gym/'))\n"
        "tasks = ['BookShelving', 'BoxOpening', 'PlateMoving', 'Pouring']\n"
        "assert ids == sorted(f'se3ds_gym/{t}{g}-v0' for t in tasks for g in ('', 'Goal')), ids"
    )
    assert result["loaded"] == []


def test_import_leaves_a_user_choice_of_gl_backend_alone():
    assert _run("import policies", MUJOCO_GL="osmesa")["MUJOCO_GL"] == "osmesa"


def test_lazy_names_load_their_module_on_first_use():
    result = _run(
        "import se3ds_gym, se3ds_gym.envs\n"
        "from se3ds_gym import load_demos_hdf5\n"
        "assert se3ds_gym.save_demos_hdf5.__module__ == 'se3ds_gym.hdf5_io'\n"
        "assert se3ds_gym.envs.collect_demos.__module__ == 'se3ds_gym.envs.datasets'\n"
        "assert set(se3ds_gym.__all__) <= set(dir(se3ds_gym))\n"
        "assert set(se3ds_gym.envs.__all__) <= set(dir(se3ds_gym.envs))"
    )
    assert result["loaded"] == ["h5py"]


def test_unknown_attribute_raises_attribute_error():
    import se3ds_gym
    import se3ds_gym.envs

    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        se3ds_gym.nope  # noqa: B018
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        se3ds_gym.envs.nope  # noqa: B018


@pytest.mark.sim
@pytest.mark.slow
def test_gym_make_works_after_a_bare_import():
    result = _run(
        "import gymnasium as gym\n"
        "import se3ds_gym\n"
        "env = gym.make('se3ds_gym/BoxOpening-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "assert obs['eef_pos'].shape == (3,)\n"
        "env.close()"
    )
    assert "robosuite" in result["loaded"] and "mujoco" in result["loaded"]


# ------------------------------------------------------------------ import graph
def _module_imports() -> dict[str, set[str]]:
    """Every import (module-level or inside a function) from one module of the three
    packages to another, by module name; package ``__init__`` modules, which only re-export
    names (lazily), are left out as sources and as targets."""
    modules: dict[str, Path] = {}
    packages: set[str] = set()
    for pkg in ("se3ds_gym", "policies", "baselines"):
        for path in (ROOT / pkg).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                packages.add(".".join(parts[:-1]))
            else:
                modules[".".join(parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join([*name.split(".")[: -node.level], *filter(None, [base])])
                targets = [base, *(f"{base}.{a.name}" for a in node.names)]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in modules and t != name}
        graph[name] = deps
    assert "se3ds_gym.validation" in graph and "se3ds_gym" in packages
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (its modules in order), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return [*path[path.index(w) :], w]
            if w not in state and (found := visit(w)):
                return found
        path.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state and (found := visit(v)):
            return found
    return None


def test_no_import_cycles_between_modules():
    assert _cycle(_module_imports()) is None, " -> ".join(_cycle(_module_imports()))


def test_the_cycle_finder_finds_cycles():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
    graph = _module_imports()
    assert "se3ds_gym.quaternion" in graph["se3ds_gym.demonstration"]
    assert "se3ds_gym.validation" in graph["se3ds_gym.quaternion"]
    # The edge the layering forbids closes a cycle.
    graph["se3ds_gym.validation"] = {"se3ds_gym.demonstration"}
    assert _cycle(graph) is not None


# ------------------------------------------------------------------ robosuite's messages
def _stderr_of(code: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return out.stderr


@pytest.mark.sim
def test_the_envs_drop_robosuite_s_gr1_ik_message_and_only_it():
    from se3ds_gym.envs._robosuite import GR1_IK_MESSAGE

    if GR1_IK_MESSAGE not in _stderr_of("import robosuite"):
        pytest.skip("this robosuite loads its GR1 whole-body IK: no message to drop")
    probe = (
        "import logging\n"
        "import se3ds_gym.envs._scene, se3ds_gym.envs._controller\n"
        "log = logging.getLogger('robosuite_logs')\n"
        f"log.warning({GR1_IK_MESSAGE!r} + ', again')\n"
        "log.warning('another robosuite warning')\n"
        "logging.getLogger('elsewhere').warning(" + repr(GR1_IK_MESSAGE) + ")\n"
    )
    err = _stderr_of(probe)
    assert "another robosuite warning" in err
    # The one from another logger passes; robosuite's own, at import and later, do not.
    assert err.count(GR1_IK_MESSAGE) == 1 and f"{GR1_IK_MESSAGE}, again" not in err


@pytest.mark.sim
def test_the_goal_envs_drop_gymnasium_robotics_adroit_notice_and_only_it():
    from se3ds_gym.envs._gymnasium_robotics import ADROIT_NOTICE

    if ADROIT_NOTICE not in _stderr_of("import gymnasium_robotics"):
        pytest.skip("this gymnasium-robotics prints no Adroit notice: nothing to drop")
    # A notice of another version of the table, and of another package, are kept.
    probe = (
        "from farama_notifications import notifications\n"
        "notifications['gymnasium_robotics']['0.0.0'] = 'another notice'\n"
        "notifications.setdefault('other_package', {})['1.0'] = " + repr(ADROIT_NOTICE) + "\n"
        "import se3ds_gym.envs.goal\n"
        "import sys\n"
        "table = notifications['gymnasium_robotics']\n"
        "assert table.get('0.0.0') == 'another notice', table\n"
        "assert notifications['other_package'] == {'1.0': " + repr(ADROIT_NOTICE) + "}\n"
        "assert not any(str(m).startswith(" + repr(ADROIT_NOTICE) + ") for m in table.values())\n"
    )
    assert ADROIT_NOTICE not in _stderr_of(probe)
