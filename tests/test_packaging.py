"""The built wheel: installed on its own (not the checkout), it ships the datasets, the commands
and the entry points of its policies.

The wheel is built offline from a copy of the sources (so the checkout gets no ``build/`` or
``*.egg-info``), installed with ``pip install --no-deps --target`` into a temporary folder, and
checked in a fresh interpreter that has that folder first on ``sys.path`` and the checkout not at
all; the dependencies come from the running environment.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import se3ds_gym

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "se3ds_gym", "policies", "baselines")

# Runs in the installed copy; prints one JSON line.
_CHECK = r"""
import importlib.metadata as md
import inspect
import json
import os
import sys
from pathlib import Path

target, checkout = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
# An editable install of the checkout may have put it on sys.path: take it off.
sys.path[:] = [str(target)] + [p for p in sys.path if Path(p or ".").resolve() != checkout]

import baselines
import policies
import se3ds_gym
from se3ds_gym.envs import ENV_IDS, default_dataset_path, load_default_demos

out = {"modules": {}, "datasets": {}, "entry_points": {}}
for mod in (se3ds_gym, policies, baselines):
    out["modules"][mod.__name__] = str(Path(mod.__file__).resolve())
for env_id in ENV_IDS:
    demos = load_default_demos(env_id)
    out["datasets"][env_id] = {
        "file": str(default_dataset_path(env_id).resolve()),
        "n_demos": len(demos),
        "pos_unit": demos[0].pos_unit,
    }
dist = md.distribution("se3ds-gym")
out["dist_dir"] = str(Path(dist.locate_file("se3ds_gym")).resolve().parent)
out["version"] = dist.version
out["package_version"] = se3ds_gym.__version__
for ep in dist.entry_points.select(group="console_scripts"):
    func = ep.load()
    out["entry_points"][ep.name] = {"callable": callable(func), "file": inspect.getfile(func)}
out["policies"] = {
    ep.name: {"value": ep.value, "file": inspect.getfile(ep.load())}
    for ep in dist.entry_points.select(group="se3ds_gym.policies")
}
from se3ds_gym.evaluation import POLICY_REGISTRY, stale_metadata_note

out["registry"] = {name: spec.load_class().__name__ for name, spec in POLICY_REGISTRY.items()}
out["stale"] = stale_metadata_note()
print(json.dumps(out))
"""


@pytest.mark.slow
def test_wheel_installs_alone_with_datasets_and_commands(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    built = subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-w", "dist", "./src"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    (wheel,) = (tmp_path / "dist").glob("se3ds_gym-*.whl")
    target = tmp_path / "site"
    installed = subprocess.run(
        [*pip, "install", "--no-deps", "--no-index", "--target", str(target), str(wheel)],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert installed.returncode == 0, installed.stderr

    # -I: no PYTHONPATH, no user site, no script folder; cwd is not the checkout either.
    r = subprocess.run(
        [sys.executable, "-I", "-c", _CHECK, str(target), str(ROOT)],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    site = target.resolve()

    for name, file in got["modules"].items():
        assert Path(file).is_relative_to(site), (name, file)
    from se3ds_gym.envs import ENV_IDS

    assert set(got["datasets"]) == set(ENV_IDS)
    for env_id, info in got["datasets"].items():
        assert Path(info["file"]).is_relative_to(site / "se3ds_gym" / "data"), env_id
        assert info["n_demos"] > 0 and info["pos_unit"] == "m", env_id

    # One version: the metadata of the installed wheel is se3ds_gym.__version__.
    assert Path(got["dist_dir"]) == site
    assert got["version"] == got["package_version"] == se3ds_gym.__version__
    assert set(got["entry_points"]) == {"se3ds-eval", "se3ds-collect-demos"}
    for name, info in got["entry_points"].items():
        assert info["callable"] and Path(info["file"]).resolve().is_relative_to(site), name
    assert (site / f"se3ds_gym-{got['version']}.dist-info" / "licenses" / "LICENSE").is_file()
    # The policies se3ds-eval knows are the wheel's entry points, loaded from the wheel.
    assert got["stale"] is None
    assert got["registry"] == {"se3-lpvds": "SE3LPVDS", "decoupled-se3ds": "DecoupledSE3DS",
                               "clf-se3ds": "CLFSE3DS", "node": "NODEPolicy"}  # fmt: skip
    assert set(got["policies"]) == set(got["registry"])
    for name, info in got["policies"].items():
        assert Path(info["file"]).resolve().is_relative_to(site), name


def test_collect_demos_script_wrapper_runs(tmp_path):
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "collect_demos.py"), "--help"],
        capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
        cwd=tmp_path, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0 and "se3ds-collect-demos" in r.stdout and "--env" in r.stdout


def test_collect_demos_rejects_an_unknown_env(tmp_path, capsys):
    from se3ds_gym.envs.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--env", "se3ds_gym/Nope-v0", "--n", "1", "--out", str(tmp_path / "d.hdf5")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'se3ds_gym/Nope-v0'" in err and "se3ds_gym/BoxOpening-v0" in err
    assert not (tmp_path / "d.hdf5").exists()
