"""A loaded model file must describe a valid, stable model; fitting refuses what it cannot learn
from and leaves a previous fit intact when it fails."""

from __future__ import annotations

import json

import numpy as np
import pytest
from policy_synthetic import synthetic_demos

from baselines import NODEPolicy
from policies import LPVDS, SE3LPVDS, DecoupledSE3DS, QuaternionDS
from se3ds_gym import Demonstration, ModelFileError, SolverError

FAST_NODE = {"hidden_sizes": (8,), "n_iter": 3, "eval_every": 1, "progress": False}


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=2, n_samples=60, seed=4)


@pytest.fixture(scope="module")
def files(demos, tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    return {
        "lpv": SE3LPVDS().fit(demos).save(d / "lpv"),
        "node": NODEPolicy(**FAST_NODE).fit(demos).save(d / "node"),
    }


def _rewrite(src, dst, *, arrays=None, meta=None, params=None, drop=()):
    with np.load(src) as z:
        data = {k: z[k] for k in z.files}
    header = json.loads(data.pop("__header__").tobytes())
    for k in drop:
        data.pop(k)
    data.update(arrays or {})
    header["meta"].update(meta or {})
    if params:
        header["meta"]["params"].update(params)
    data["__header__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(dst, **data)
    return dst


def _arr(path, name):
    with np.load(path) as z:
        return z[name]


# ---------------------------------------------------------------------------- LPV-DS files
LPV_CASES = {
    "negative-covariances": (
        lambda f: {"arrays": {"covariances": -_arr(f, "covariances")}},
        r"member 'covariances'\[0\] is not positive definite \(Cholesky failed\)",
    ),
    "asymmetric-covariance": (
        lambda f: {"arrays": {"covariances": _arr(f, "covariances") + np.triu(np.ones(6), 1)}},
        r"member 'covariances'\[0\] is not symmetric",
    ),
    "zero-attractor": (
        lambda f: {"arrays": {"attractor_quat": np.zeros(4)}},
        r"member 'attractor_quat' must hold unit quaternions .* norm of 0$",
    ),
    "long-attractor": (
        lambda f: {"arrays": {"attractor_quat": 2.0 * _arr(f, "attractor_quat")}},
        r"member 'attractor_quat' must hold unit quaternions .* norm of 2$",
    ),
    "unstable-A": (
        lambda f: {"arrays": {"A_pos": np.tile(5.0 * np.eye(3), (len(_arr(f, "weights")), 1, 1))}},
        r"A_pos\[0\] fails the stability certificate A\^T P \+ P A <= -r P",
    ),
    "slow-A": (
        # stable, but slower than the certified margin
        lambda f: {"arrays": {"A_quat": 1e-6 * _arr(f, "A_quat")}},
        r"A_quat\[\d\] fails the stability certificate",
    ),
    "indefinite-P": (
        lambda f: {"arrays": {"P_pos": np.diag([1.0, 1.0, -1.0])}},
        r"member 'P_pos' is not positive definite",
    ),
    "nan-dt": (
        lambda f: {"meta": {"dt": float("nan")}},
        r"header field 'dt' must be a finite number in \[1e-09, 1e\+09\], got nan",
    ),
    "negative-time-scale": (
        lambda f: {"meta": {"time_scale": -2.0}},
        r"header field 'time_scale' must be a finite number in \[1e-09, 1e\+09\], got -2",
    ),
    "unknown-unit": (
        lambda f: {"meta": {"pos_unit": "furlong"}},
        r"header field 'pos_unit' must be one of \['cm', 'm', 'mm'\], got 'furlong'",
    ),
    "bad-hyperparameter": (
        lambda f: {"params": {"stability_margin": -1.0}},
        r"header field 'params' is not valid SE3LPVDS hyperparameters \(stability_margin: "
        r"expected a number > 0",
    ),
    "unordered-bounds": (
        lambda f: {"arrays": {"pos_bounds": _arr(f, "pos_bounds")[::-1].copy()}},
        r"member 'pos_bounds' must hold the lower corner first \(row 0 <= row 1\)",
    ),
    "extra-member": (
        lambda f: {"arrays": {"evil": np.zeros(3)}},
        r"unexpected member 'evil' for a SE3LPVDS model file",
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(LPV_CASES))
def test_invalid_lpvds_files_are_refused(files, tmp_path, case):
    edit, message = LPV_CASES[case]
    path = _rewrite(files["lpv"], tmp_path / "bad.npz", **edit(files["lpv"]))
    with pytest.raises(ModelFileError, match=r"bad\.npz: " + message):
        SE3LPVDS.load(path)


def test_decoupled_files_are_checked_per_model(demos, tmp_path):
    path = DecoupledSE3DS().fit(demos).save(tmp_path / "dec")
    a = np.tile(5.0 * np.eye(3), (len(_arr(path, "position/weights")), 1, 1))
    bad = _rewrite(path, tmp_path / "bad.npz", arrays={"position/A_pos": a})
    with pytest.raises(ModelFileError, match=r"A_pos\[0\] fails the stability certificate"):
        DecoupledSE3DS.load(bad)
    extra = _rewrite(path, tmp_path / "extra.npz", arrays={"notes": np.zeros(1)})
    with pytest.raises(ModelFileError, match=r"unexpected member 'notes'"):
        DecoupledSE3DS.load(extra)


# ---------------------------------------------------------------------------- NODE files
NODE_CASES = {
    "zero-pos-scale": (
        {"arrays": {"pos_scale": np.array([1.0, 0.0, 1.0])}},
        r"member 'pos_scale' holds 0.0 at \[1\], expected a finite number in \[1e-06, 1e\+09\]",
    ),
    "negative-ori-std": (
        {"arrays": {"ori_std": -np.ones(3)}},
        r"member 'ori_std' holds -1.0 at \[0\], expected a finite number in",
    ),
    "zero-attractor": (
        {"arrays": {"quat_att": np.zeros(4)}},
        r"member 'quat_att' must hold unit quaternions",
    ),
    "zero-time-scale": (
        {"meta": {"time_scale": 0.0}},
        r"header field 'time_scale' must be a finite number in \[1e-09, 1e\+09\], got 0.0",
    ),
    "unknown-unit": (
        {"meta": {"pos_unit": "inch"}},
        r"header field 'pos_unit' must be one of \['cm', 'm', 'mm'\], got 'inch'",
    ),
    "extra-member": ({"arrays": {"W9": np.zeros((2, 2))}}, r"unexpected member 'W9'"),
    "foreign-member": ({"arrays": {"x": np.zeros(2)}}, r"unexpected member 'x'"),
}


@pytest.mark.parametrize("case", sorted(NODE_CASES))
def test_invalid_node_files_are_refused(files, tmp_path, case):
    edit, message = NODE_CASES[case]
    path = _rewrite(files["node"], tmp_path / "bad.npz", **edit)
    with pytest.raises(ModelFileError, match=r"bad\.npz: " + message):
        NODEPolicy.load(path)


# ---------------------------------------------------------------------------- file names
@pytest.mark.parametrize("cls, key", [(SE3LPVDS, "lpv"), (NODEPolicy, "node")])
def test_load_finds_what_save_wrote_and_refuses_a_plain_npy(cls, key, files, tmp_path):
    src = files[key]
    model = cls.load(src)
    written = model.save(tmp_path / "m")
    assert written.name == "m.npz"
    again = cls.load(tmp_path / "m")
    pos, quat = np.array([0.1, 0.2, 0.3]), np.array([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(model.predict(pos, quat)[0], again.predict(pos, quat)[0])
    np.save(tmp_path / "plain.npy", np.zeros(3))
    with pytest.raises(ModelFileError, match=r"plain\.npy: not a readable model file"):
        cls.load(tmp_path / "plain.npy")


# ---------------------------------------------------------------------------- fitting
def _still(demo, *, move=False, turn=False):
    n = demo.n_samples
    pos = demo.pos if move else np.tile(demo.pos[0], (n, 1))
    quat = demo.quat if turn else np.tile(demo.quat[0], (n, 1))
    return Demonstration(t=demo.t, pos=pos, quat=quat, pos_unit=demo.pos_unit, name="still")


@pytest.mark.parametrize(
    "cls, kw, message",
    [
        (SE3LPVDS, {}, r"demos\[1\] \('still'\) does not move in the learned position or orient"),
        (LPVDS, {"turn": True}, r"does not move in the learned position: its position stays"),
        (QuaternionDS, {"move": True}, r"does not move in the learned orientation: its orient"),
        (DecoupledSE3DS, {}, r"does not move"),
    ],
)
def test_demos_that_do_not_move_are_refused(demos, cls, kw, message):
    with pytest.raises(ValueError, match=message):
        cls().fit([demos[0], _still(demos[0], **kw)])


@pytest.mark.parametrize(
    "params, message",
    [
        ({"random_state": -1}, r"random_state: expected None or a seed, an int in \[0, 2\*\*32"),
        ({"random_state": 2**32}, r"random_state: expected None or a seed"),
        ({"random_state": True}, r"random_state: expected None or a seed"),
        (
            {"stability_margin": 1e6},
            r"stability_margin: 1e\+06 asks every system to decay at .* 1/s .* faster than one "
            r"explicit Euler step .* allow stability_margin < 1\.333 T / dt = 78\.67",
        ),
    ],
)
def test_parameter_errors_name_the_parameter_and_the_reason(demos, params, message):
    with pytest.raises(ValueError, match=message):
        SE3LPVDS(**params).fit(demos)


def test_the_largest_allowed_margin_still_fits(demos):
    SE3LPVDS(stability_margin=78.0).fit(demos)


def test_a_failed_decoupled_refit_leaves_the_previous_fit(demos, monkeypatch):
    import policies._base as base

    model = DecoupledSE3DS().fit(demos)
    pos, quat = demos[0].pos[:5], demos[0].quat[:5]
    before = model.predict(pos, quat)
    first_pm = model.position_model_
    real = base.solve_linear_systems_joint
    calls = {"n": 0}

    def fail_second(*args, **kw):
        # the position model's program succeeds, the orientation model's fails
        calls["n"] += 1
        if calls["n"] == 2:
            raise SolverError("linear systems", "infeasible")
        return real(*args, **kw)

    monkeypatch.setattr(base, "solve_linear_systems_joint", fail_second)
    with pytest.raises(SolverError, match="infeasible"):
        model.fit(demos[:1])
    assert model.position_model_ is first_pm
    for a, b in zip(before, model.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_failed_node_refit_leaves_the_previous_fit(demos, monkeypatch):
    import baselines.node as node

    model = NODEPolicy(**FAST_NODE).fit(demos)
    before = model.predict(demos[0].pos[:5], demos[0].quat[:5])
    n_iter = model.n_iter_

    def fail(*args, **kw):
        raise RuntimeError("injected training failure")

    monkeypatch.setattr(node, "train_vector_field", fail)
    with pytest.raises(RuntimeError, match="injected"):
        model.set_params(n_iter=7).fit(demos[:1])
    assert model.n_iter_ == n_iter
    for a, b in zip(before, model.predict(demos[0].pos[:5], demos[0].quat[:5]), strict=True):
        np.testing.assert_array_equal(a, b)
