"""The policy registry: policies are the entry points of the group ``se3ds_gym.policies``.

The package's own come from its installed metadata (``pip install -e .`` registers them); the
other tests replace the installed entry points by a list of their own. The last test installs
a small third-party package into a throwaway venv and runs ``se3ds-eval`` on its policy.
"""

from __future__ import annotations

import csv
import importlib.util
import os
import re
import subprocess
import sys
import textwrap
import venv
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest
from eval_doubles import synthetic_demos

from se3ds_gym.evaluation import (
    ENTRY_POINT_GROUP,
    POLICY_REGISTRY,
    EvaluationError,
    PolicySpec,
    UnknownNameError,
    check_policies,
    resolve_policy,
    stale_metadata_note,
)
from se3ds_gym.evaluation import registry as registry_module
from se3ds_gym.evaluation.cli import main

ROOT = Path(__file__).resolve().parents[1]
OWN = {
    "se3-lpvds": "policies:SE3LPVDS",
    "decoupled-se3ds": "policies:DecoupledSE3DS",
    "clf-se3ds": "policies:CLFSE3DS",
    "node": "baselines:NODEPolicy",
}


def _pyproject_policies() -> dict[str, str]:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["project"]["entry-points"][ENTRY_POINT_GROUP]


@pytest.fixture
def installed(monkeypatch):
    """``installed(*entry_points)``: make these the installed entry points of the group."""

    def use(*eps: EntryPoint) -> None:
        def entry_points(*, group):
            assert group == ENTRY_POINT_GROUP
            return list(eps)

        monkeypatch.setattr(registry_module, "entry_points", entry_points)
        registry_module._installed.cache_clear()

    yield use
    registry_module._installed.cache_clear()


def _ep(name: str, value: str) -> EntryPoint:
    return EntryPoint(name, value, ENTRY_POINT_GROUP)


def _own() -> list[EntryPoint]:
    return [_ep(n, v) for n, v in OWN.items()]


# ------------------------------------------------------------------ the package's own
def test_pyproject_declares_the_registry_s_own_policies_and_they_are_installed():
    assert _pyproject_policies() == OWN
    assert stale_metadata_note() is None, stale_metadata_note()
    assert list(POLICY_REGISTRY)[: len(OWN)] == list(OWN)
    for name, target in OWN.items():
        spec = POLICY_REGISTRY[name]
        assert spec.target == target and spec.description
        cls = spec.load_class()
        assert f"{cls.__module__.split('.')[0]}:{cls.__name__}" == target
        assert callable(cls.fit) and callable(cls.predict)


def test_the_registry_keeps_the_own_policies_settings(installed):
    installed(*_own())
    node = resolve_policy("node")
    assert dict(node.params) == {"progress": False} and node.cost == 100.0
    assert not node.warmup_fit
    for name in ("se3-lpvds", "decoupled-se3ds", "clf-se3ds"):
        spec = resolve_policy(name)
        assert spec.warmup_fit and spec.cost == 1.0 and dict(spec.params) == {}
    (s,) = check_policies(["node"], {"node": {"n_iter": 7}})
    est = s.make()
    assert est.n_iter == 7 and est.progress is False


def test_make_sets_nested_parameters_with_set_params(installed):
    installed(*_own())
    (s,) = check_policies(["clf-se3ds"], {"clf-se3ds": {"prior__agreement_power": 3.0}})
    assert s.make().get_params()["prior__agreement_power"] == 3.0
    with pytest.raises(EvaluationError, match="bad parameters"):
        check_policies(["clf-se3ds"], {"clf-se3ds": {"prior__nope": 1}})


# ------------------------------------------------------------------ third-party entry points
def test_a_third_party_entry_point_is_a_policy(installed, capsys):
    installed(_ep("zz-linear", "eval_doubles:LinearPoseDS"), *_own())
    assert list(POLICY_REGISTRY) == [*OWN, "zz-linear"]  # the package's own first
    spec = resolve_policy("zz-linear")
    assert spec == PolicySpec("zz-linear", "eval_doubles:LinearPoseDS", {},
                              "(from an installed distribution)")  # fmt: skip
    (checked,) = check_policies(["zz-linear"], {"zz-linear": {"min_gain": 0.5}})
    assert type(checked.make()).__name__ == "LinearPoseDS" and checked.make().min_gain == 0.5
    assert main(["--list-policies"]) == 0
    out, err = capsys.readouterr()
    assert "zz-linear" in out and "eval_doubles:LinearPoseDS" in out and err == ""


def test_a_name_two_distributions_declare_is_refused(installed):
    installed(
        *_own(), _ep("dup", "eval_doubles:LinearPoseDS"), _ep("dup", "eval_doubles:CountingDS")
    )
    with pytest.raises(EvaluationError, match="'dup' is declared by several installed distri"):
        resolve_policy("dup")
    assert resolve_policy("se3-lpvds").target == OWN["se3-lpvds"]


def test_module_class_strings_still_work_and_bad_ones_are_named(installed):
    installed(*_own())
    assert resolve_policy("eval_doubles:LinearPoseDS").name == "LinearPoseDS"
    for target, match in [
        ("no_such_module:X", "cannot import module 'no_such_module'"),
        ("eval_doubles:Nope", "module 'eval_doubles' has no attribute 'Nope'"),
        ("eval doubles:X", "is not a 'module:Class' string"),
        ("eval_doubles:", "is not a 'module:Class' string"),
    ]:
        with pytest.raises(EvaluationError, match=match):
            PolicySpec("p", target).load_class()
    listed = "registered policies: se3-lpvds, decoupled-se3ds, clf-se3ds, node (or give"
    with pytest.raises(UnknownNameError, match=re.escape(f"unknown policy 'lpvds++'; {listed}")):
        resolve_policy("lpvds++")


# ------------------------------------------------------------------ stale metadata
def test_stale_metadata_gives_a_clear_error(installed, capsys, tmp_path):
    installed()  # a source tree used without installing it
    note = stale_metadata_note()
    assert "'se3-lpvds', 'decoupled-se3ds', 'clf-se3ds', 'node'" in note
    assert "reinstall the package" in note
    with pytest.raises(EvaluationError, match=r"policy 'node': no entry point of se3ds-gym's "
                       r"own 'node' is installed.*reinstall the package"):  # fmt: skip
        resolve_policy("node")
    with pytest.raises(UnknownNameError, match="registered policies: none \\(no entry point"):
        resolve_policy("nope")
    # A class given as module:Class needs no metadata.
    (s,) = check_policies(["eval_doubles:LinearPoseDS"])
    assert s.make().min_gain == 1e-3
    assert main(["--list-policies"]) == 0
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("se3ds-eval: note: no entry point of se3ds-gym's own")
    code = main(["--robotasks9", str(tmp_path), "--policies", "se3-lpvds", "--out",
                 str(tmp_path / "o")])  # fmt: skip
    _, err = capsys.readouterr()
    assert code == 2 and "se3ds-eval: error: policy 'se3-lpvds': no entry point" in err


def test_an_install_older_than_one_entry_point_names_that_one(installed):
    installed(*[ep for ep in _own() if ep.name != "decoupled-se3ds"])
    assert resolve_policy("se3-lpvds").target == OWN["se3-lpvds"]
    assert "own 'decoupled-se3ds' is installed" in stale_metadata_note()
    with pytest.raises(EvaluationError, match="own 'decoupled-se3ds' is installed"):
        check_policies(["se3-lpvds", "decoupled-se3ds"])


# ------------------------------------------------------------------ a third-party package
_PLUGIN_PYPROJECT = """\
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "tiny-pose-policy"
version = "0.3"

[project.entry-points."se3ds_gym.policies"]
tiny-linear = "tiny_pose_policy.linear:TinyLinearDS"
"""

# An estimator with the contract of CONTRIBUTING.md, "Adding a policy": a linear pose DS,
# ``v = -a (p - p_att)``, ``omega = b rotvec(q_att conj(q))``, gains fitted by least squares.
_PLUGIN_MODULE = '''\
"""A pose policy from outside se3ds-gym."""

import numpy as np
from sklearn.base import BaseEstimator

from se3ds_gym import prepare_demos
from se3ds_gym.demonstration import check_demos, check_motion
from se3ds_gym.quaternion import quat_conjugate, quat_multiply, rotvec_from_quat
from se3ds_gym.validation import check_is_fitted, check_pose_batch


class TinyLinearDS(BaseEstimator):
    """Linear pose DS with one gain for position and one for orientation."""

    def __init__(self, *, min_gain=1e-3, smoothing_window=0.0, align_attractor=False):
        self.min_gain = min_gain
        self.smoothing_window = smoothing_window
        self.align_attractor = align_attractor

    def check_params(self):
        if not (isinstance(self.min_gain, (int, float)) and self.min_gain > 0):
            raise ValueError(f"min_gain: expected a number > 0, got {self.min_gain!r}")

    def fit(self, demos):
        demos = check_demos(demos)
        self.check_params()
        check_motion(demos)
        prep = prepare_demos(demos, smoothing_window=self.smoothing_window,
                             align_attractor=self.align_attractor)
        e = prep.pos - prep.attractor_pos
        r = rotvec_from_quat(quat_multiply(prep.attractor_quat, quat_conjugate(prep.quat)))
        a = max(self.min_gain, -float(np.sum(e * prep.lin_vel)) / float(np.sum(e * e)))
        b = max(self.min_gain, float(np.sum(r * prep.ang_vel)) / max(float(np.sum(r * r)), 1e-12))
        self.pos_att_, self.quat_att_ = prep.attractor_pos, prep.attractor_quat
        self.a_, self.b_ = a, b
        self.n_params_ = 2 + 3 + 4
        return self

    def predict(self, pos, quat):
        check_is_fitted(self, ("a_", "b_"))
        p, q, single = check_pose_batch(pos, quat)
        v = -self.a_ * (p - self.pos_att_)
        w = self.b_ * rotvec_from_quat(quat_multiply(self.quat_att_, quat_conjugate(q)))
        return (v[0], w[0]) if single else (v, w)
'''


def _throwaway_venv(path: Path) -> Path:
    """A venv at ``path`` that sees this interpreter's packages; its python.

    ``--system-site-packages`` makes a venv see the base interpreter's packages, not those of
    a venv the tests run in, so a ``.pth`` file adds this interpreter's site folders.
    """
    try:
        venv.EnvBuilder(system_site_packages=True, with_pip=False).create(path)
    except Exception as exc:  # no venv module, no write access, no symlinks, ...
        pytest.skip(f"cannot create a venv: {type(exc).__name__}: {exc}")
    python = path / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        capture_output=True, text=True, check=True, timeout=120,
    ).stdout.strip()  # fmt: skip
    # Every site folder this interpreter reads, those a .pth file of a nested venv adds too.
    folders = [p for p in sys.path if p and Path(p).name in ("site-packages", "dist-packages")]
    Path(purelib, "parent-environment.pth").write_text(
        "".join(f"{f}\n" for f in folders if Path(f).is_dir())
    )
    return python


@pytest.mark.slow
def test_a_third_party_package_adds_a_policy_to_se3ds_eval(tmp_path):
    for module in ("pip", "setuptools"):  # looked for, not imported (setuptools patches)
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{module} is needed to install a package offline")
    pkg = tmp_path / "plugin"
    (pkg / "src" / "tiny_pose_policy").mkdir(parents=True)
    (pkg / "pyproject.toml").write_text(_PLUGIN_PYPROJECT)
    (pkg / "src" / "tiny_pose_policy" / "__init__.py").write_text("")
    (pkg / "src" / "tiny_pose_policy" / "linear.py").write_text(textwrap.dedent(_PLUGIN_MODULE))
    python = _throwaway_venv(tmp_path / "venv")
    # The checkout under test, not an installed copy; no network.
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PIP_NO_INDEX": "1", "PIP_NO_INPUT": "1"}
    pip = subprocess.run(
        [str(python), "-m", "pip", "install", "--no-deps", "--no-build-isolation",
         "--disable-pip-version-check", "-q", str(pkg)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600,
    )  # fmt: skip
    assert pip.returncode == 0, pip.stdout + pip.stderr

    data = tmp_path / "rt9"
    data.mkdir()
    demos = synthetic_demos(n_demos=3, n_samples=40, unit="cm")
    np.save(data / "openbox.npy", np.stack([np.hstack([d.pos, d.quat]) for d in demos]))
    eval_cmd = [str(python), "-m", "se3ds_gym.evaluation.cli"]  # se3ds-eval of the checkout
    listed = subprocess.run([*eval_cmd, "--list-policies"], capture_output=True, text=True,
                            env=env, cwd=tmp_path, timeout=600)  # fmt: skip
    assert listed.returncode == 0, listed.stderr
    (line,) = [ln for ln in listed.stdout.splitlines() if ln.startswith("tiny-linear ")]
    assert line.split() == ["tiny-linear", "tiny_pose_policy.linear:TinyLinearDS", "(from",
                            "tiny-pose-policy", "0.3)"]  # fmt: skip

    # The entry point's name and the class given as module:Class give the same results.
    out = tmp_path / "out"
    run = subprocess.run(
        [*eval_cmd, "--robotasks9", str(data), "--policies",
         "tiny-linear,tiny_pose_policy.linear:TinyLinearDS", "--param", "tiny-linear.min_gain=0.01",
         "--param", "TinyLinearDS.min_gain=0.01", "--scenarios", "initial,perturbed",
         "--out", str(out), "--no-progress"],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=1200,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    by_policy: dict[str, list[dict]] = {}
    for row in rows:
        by_policy.setdefault(row["policy"], []).append(row)
    assert set(by_policy) == {"tiny-linear", "TinyLinearDS"}
    mine, theirs = by_policy["tiny-linear"], by_policy["TinyLinearDS"]
    assert len(mine) == len(theirs) > 0
    assert {r["scenario"] for r in mine} == {"initial", "perturbed"}
    for a, b in zip(mine, theirs, strict=True):
        assert {k: v for k, v in a.items() if k != "policy"} == {
            k: v for k, v in b.items() if k != "policy"
        }
        assert np.isfinite(float(a["dtw"]))
    # Not a refusal in disguise: the policy's unfitted use and bad parameters are caught.
    bad = subprocess.run(
        [*eval_cmd, "--robotasks9", str(data), "--policies", "tiny-linear", "--param",
         "tiny-linear.min_gain=-1", "--out", str(tmp_path / "bad")],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600,
    )  # fmt: skip
    assert bad.returncode == 2 and "policy 'tiny-linear': bad parameter: min_gain" in bad.stderr
    assert sys.executable != str(python)
