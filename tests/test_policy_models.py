"""Estimator contract, bad input and model files of the four policies."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
from policy_synthetic import synthetic_demos
from sklearn.base import clone

import policies
from policies import LPVDS, SE3LPVDS, DecoupledSE3DS, QuaternionDS
from se3ds_gym import DataFormatError, Demonstration, ModelFileError, NotFittedError

ALL = [SE3LPVDS, LPVDS, QuaternionDS, DecoupledSE3DS]


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, seed=11)


@pytest.fixture(scope="module")
def fitted(demos):
    return {cls: cls().fit(demos) if cls is DecoupledSE3DS else cls(n_components=(2, 3, 4)).fit(
        demos) for cls in ALL}  # fmt: skip


def test_public_names_exist():
    for name in policies.__all__:
        assert hasattr(policies, name), name


@pytest.mark.parametrize("cls", ALL)
def test_init_only_stores_hyperparameters_and_clone_round_trips(cls):
    est = cls()
    params = est.get_params()
    assert not [a for a in vars(est) if a.endswith("_")]
    assert clone(est).get_params().keys() == params.keys()


@pytest.mark.parametrize("cls", ALL)
def test_fit_returns_self_with_learned_attributes(cls, fitted):
    m = fitted[cls]
    assert isinstance(m, cls)
    assert m.n_params_ > 0
    assert all(s == "optimal" for s in m.solver_status_.values())
    assert m.attractor_pos_.shape == (3,) and m.attractor_quat_.shape == (4,)
    assert m.n_components_ >= 2


def test_hyperparameters_are_not_overwritten_by_validation(demos):
    est = SE3LPVDS(n_components=[4, 2, 2])
    est.fit(demos)
    assert est.n_components == [4, 2, 2]


@pytest.mark.parametrize("cls", ALL)
def test_predict_before_fit_raises_not_fitted(cls):
    with pytest.raises(NotFittedError, match="not fitted"):
        cls().predict(np.zeros(3), np.array([1.0, 0, 0, 0]))
    with pytest.raises(NotFittedError):
        cls().gamma(np.zeros(3), np.array([1.0, 0, 0, 0]))
    with pytest.raises(NotFittedError):
        cls().save("unused")


@pytest.mark.parametrize("cls", ALL)
def test_empty_demo_list_is_rejected(cls):
    with pytest.raises(ValueError, match="at least one Demonstration"):
        cls().fit([])


def test_demos_with_different_units_are_rejected(demos):
    mixed = [demos[0], demos[1].to_unit("m")]
    with pytest.raises(ValueError, match="one position unit"):
        SE3LPVDS().fit(mixed)


def test_short_and_non_finite_demos_are_refused_at_the_boundary():
    q = np.array([[1.0, 0, 0, 0]])
    with pytest.raises(DataFormatError, match="at least 2 samples"):
        Demonstration(t=[0.0], pos=np.zeros((1, 3)), quat=q)
    pos = np.zeros((3, 3))
    pos[1, 2] = np.nan
    with pytest.raises(DataFormatError, match="non-finite"):
        Demonstration(t=[0.0, 1.0, 2.0], pos=pos, quat=np.repeat(q, 3, axis=0))
    with pytest.raises(ValueError, match="expected a Demonstration"):
        SE3LPVDS().fit([np.zeros((10, 7))])


def test_a_single_two_sample_demo_fails_clearly():
    d = Demonstration(
        t=[0.0, 1.0], pos=[[0.0, 0, 0], [1.0, 0, 0]], quat=[[1.0, 0, 0, 0], [1.0, 0, 0, 0]]
    )
    with pytest.raises(ValueError, match="larger than the data supports"):
        SE3LPVDS(n_components=1).fit([d])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"solver": "MOSEK_NOT_HERE"}, 'Invalid solver "MOSEK_NOT_HERE". Must be one of'),
        ({"position_lyapunov": "guess"}, 'Invalid position_lyapunov "guess". Must be one of'),
        ({"orientation_lyapunov": 3}, "Invalid orientation_lyapunov"),
        ({"stability_margin": 0.0}, "stability_margin: expected a number > 0"),
        ({"covariance_floor": -1.0}, "covariance_floor"),
        ({"ridge": float("nan")}, "ridge: expected a finite number"),
        ({"smoothing_window": -0.1}, "smoothing_window"),
        ({"background_weight": 1.0}, r"background_weight: expected a number in \[0, 1\)"),
        ({"orientation_weight": 0}, "orientation_weight"),
        ({"orientation_covariance_floor": 0.0}, "orientation_covariance_floor"),
        ({"random_state": 1.5}, "random_state"),
        ({"align_attractor": "yes"}, "align_attractor: expected a bool"),
    ],
)
def test_invalid_hyperparameters_are_named(demos, kwargs, message):
    with pytest.raises(ValueError, match=message):
        SE3LPVDS(**kwargs).fit(demos)


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize(
    "pos, quat, message",
    [
        (np.zeros(2), np.array([1.0, 0, 0, 0]), r"pos: expected shape \(3\), got \(2,\)"),
        (np.zeros(3), np.zeros(3), r"quat: expected shape \(4\), got \(3,\)"),
        (np.zeros((5, 3)), np.tile([1.0, 0, 0, 0], (4, 1)), "batch sizes differ"),
        (np.array([0.0, np.nan, 0.0]), np.array([1.0, 0, 0, 0]), "non-finite"),
        (np.zeros(3), np.array([np.inf, 0, 0, 0]), "non-finite"),
        (np.zeros(3), np.array([2.0, 0, 0, 0]), "unit quaternions"),
        (np.zeros((2, 2, 3)), np.ones((2, 2, 4)), "expected shape"),
        ("abc", np.array([1.0, 0, 0, 0]), "numeric array"),
    ],
)
def test_predict_rejects_bad_states(cls, fitted, pos, quat, message):
    with pytest.raises(ValueError, match=message):
        fitted[cls].predict(pos, quat)
    with pytest.raises(ValueError, match=message):
        fitted[cls].gamma(pos, quat)


@pytest.mark.parametrize("cls", ALL)
def test_save_load_round_trip_gives_identical_predictions(cls, fitted, tmp_path, rng):
    m = fitted[cls]
    path = m.save(tmp_path / "model")
    assert path.suffix == ".npz"
    m2 = cls.load(path)
    pos = rng.normal(scale=20.0, size=(100, 3))
    quat = rng.normal(size=(100, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    for a, b in zip(m.predict(pos, quat), m2.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(m.gamma(pos, quat), m2.gamma(pos, quat))
    assert m2.n_params_ == m.n_params_ and m2.n_components_ == m.n_components_
    assert m2.get_params(deep=False).keys() == m.get_params(deep=False).keys()


def test_loading_checks_kind_version_and_content(fitted, tmp_path):
    path = fitted[SE3LPVDS].save(tmp_path / "se3")
    with pytest.raises(ModelFileError, match="holds a 'SE3LPVDS' model, expected 'LPVDS'"):
        LPVDS.load(path)
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    header = json.loads(data["__header__"].tobytes().decode())

    def write(name, arrays, hdr):
        out = dict(arrays)
        out["__header__"] = np.frombuffer(json.dumps(hdr).encode(), dtype=np.uint8)
        p = tmp_path / name
        np.savez(p, **out)
        return p

    with pytest.raises(ModelFileError, match="version 99 is not supported"):
        SE3LPVDS.load(write("v99.npz", data, {**header, "version": 99}))
    bad = dict(data)
    bad["A_pos"] = bad["A_pos"][:, :2]
    with pytest.raises(ModelFileError, match="'A_pos' has shape"):
        SE3LPVDS.load(write("shape.npz", bad, header))
    missing = {k: v for k, v in data.items() if k != "covariances"}
    with pytest.raises(ModelFileError, match="missing array 'covariances'"):
        SE3LPVDS.load(write("missing.npz", missing, header))
    nan = dict(data)
    nan["P_quat"] = np.full((3, 3), np.nan)
    with pytest.raises(ModelFileError, match=r"member 'P_quat' holds nan at \[0, 0\], expected a"):
        SE3LPVDS.load(write("nan.npz", nan, header))
    weights = dict(data)
    weights["weights"] = -weights["weights"]
    with pytest.raises(ModelFileError, match=r"'weights' holds -[0-9.e-]+ at \[0\], .* \(0, 1\]"):
        SE3LPVDS.load(write("weights.npz", weights, header))
    no_meta = {**header, "meta": {}}
    with pytest.raises(ModelFileError, match="header field 'params' is missing"):
        SE3LPVDS.load(write("meta.npz", data, no_meta))


def test_corrupt_and_foreign_files_raise_model_file_errors(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip archive at all")
    with pytest.raises(ModelFileError, match="not a readable model file"):
        SE3LPVDS.load(junk)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.ones(3))
    with pytest.raises(ModelFileError, match="no __header__"):
        QuaternionDS.load(foreign)
    trunc = tmp_path / "trunc.npz"
    with zipfile.ZipFile(trunc, "w") as z:
        z.writestr("__header__.npy", b"\x93NUMPY garbage")
    with pytest.raises(ModelFileError):
        DecoupledSE3DS.load(trunc)
    with pytest.raises(FileNotFoundError):
        LPVDS.load(tmp_path / "absent.npz")


def test_decoupled_uses_each_models_own_output(fitted, demos):
    m = fitted[DecoupledSE3DS]
    p = np.concatenate([d.pos for d in demos])[::7]
    q = np.concatenate([d.quat for d in demos])[::7]
    lin, ang = m.predict(p, q)
    np.testing.assert_array_equal(lin, m.position_model_.predict(p, q)[0])
    np.testing.assert_array_equal(ang, m.orientation_model_.predict(p, q)[1])
    g = m.gamma(p, q)
    assert g.shape == (len(p), m.n_components_)
    kp = m.n_components_position_
    np.testing.assert_allclose(g[:, :kp].sum(axis=1), 1.0)
    np.testing.assert_allclose(g[:, kp:].sum(axis=1), 1.0)
    assert m.n_params_ == m.position_model_.n_params_ + m.orientation_model_.n_params_
    with pytest.raises(ValueError, match="must be an LPVDS"):
        DecoupledSE3DS(position_model=QuaternionDS()).fit(demos)


def test_n_params_counts_the_learned_degrees_of_freedom(fitted, demos):
    m = fitted[SE3LPVDS]
    k = m.n_components_
    assert not m.background_  # the default
    lyap = 6 if not np.array_equal(m.P_pos_, np.eye(3)) else 0
    assert m.n_params_ == k + 6 * k + 21 * k + 2 * 9 * k + 3 + 3 + lyap
    m = SE3LPVDS(n_components=3, background_weight=0.05).fit(demos)
    k = m.n_components_
    assert m.background_ and k == 4
    mixture = k + 6 * k + 21 * k
    systems = 2 * 9 * (k - 1) + 3 + 3  # the background's systems are fixed
    lyap = 6 if not np.array_equal(m.P_pos_, np.eye(3)) else 0
    assert m.n_params_ == mixture + systems + lyap
