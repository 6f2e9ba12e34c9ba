"""CLFSE3DS with and without its prior flow: the residual regression, the model file (version 3,
and the version 1 and 2 files of earlier releases)."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
from policy_synthetic import synthetic_demos
from test_policy_clf import independent_regression

from policies import CLFSE3DS, SE3LPVDS
from policies._chart import (
    chart,
    chart_velocity,
    chart_velocity_from_angular_velocity,
    quat_from_chart,
)
from se3ds_gym import ModelFileError, prepare_demos
from se3ds_gym.model_file import load_model_file
from se3ds_gym.quaternion import quat_normalize

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, seed=11)


#: The settings BENCHMARKS.md measures with the prior (a low guaranteed rate, a firmer one
#: where the regressor climbs, the far pull).
WITH_PRIOR = dict(prior="se3lpvds", rate=0.1, far_rate=0.1, uphill_rate=0.25, far_pull=20.0)


@pytest.fixture(scope="module", params=["se3lpvds", "none"])
def fitted(request, demos):
    if request.param == "none":
        return CLFSE3DS(prior="none").fit(demos)
    return CLFSE3DS(**WITH_PRIOR).fit(demos)


def _off_data_poses(model, rng, n=200):
    lo, hi = model.pos_bounds_
    pos = lo + rng.uniform(-0.5, 1.5, size=(n, 3)) * (hi - lo)
    return pos, quat_normalize(rng.normal(size=(n, 4)))


def test_the_regression_targets_are_the_demo_velocities_minus_the_prior(fitted, demos):
    prep = prepare_demos(demos, smoothing_window=0.3, align_attractor=True)
    w = fitted.params_[0]
    q_att = fitted.attractor_quat_
    xd = np.concatenate([chart_velocity(q_att, d.quat, d.t) for d in prep.demos])
    zd = np.concatenate([prep.lin_vel, w * xd], axis=1)
    assert len(fitted.samples_) == len(zd)  # every sample kept (fewer than max_samples)
    target = fitted.velocities_.copy()
    if fitted.prior_ is not None:
        assert isinstance(fitted.prior_, SE3LPVDS)
        lin, ang = fitted.prior_.predict(prep.pos, prep.quat)
        xdot = chart_velocity_from_angular_velocity(q_att, chart(q_att, prep.quat), ang)
        target += np.concatenate([lin, w * xdot], axis=1)
    np.testing.assert_allclose(target, zd, rtol=1e-9, atol=1e-9 * np.abs(zd).max())


def _poses_near_the_data(model, rng, n=300):
    # the samples displaced by 1-8 bandwidths: where the residual fades into the prior
    w, h = model.params_[0], model.params_[1]
    z = model.samples_[rng.integers(len(model.samples_), size=n)]
    u = rng.normal(size=z.shape)
    z = z + u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(1, 8, size=(n, 1)) * h
    return z[:, :3] + model.attractor_pos_, quat_from_chart(model.attractor_quat_, z[:, 3:] / w)


def test_near_the_data_the_twist_is_the_regression_where_no_correction_acts(fitted, rng):
    # the prior's flow plus the faded residual (numpy, independent of the kernel); the
    # correction acts only where f would let V fall too slowly, so most states get f itself
    pos, quat = _poses_near_the_data(fitted, rng)
    lin, _ = fitted.predict(pos, quat)
    f = independent_regression(fitted, pos, quat)[:, :3]
    unclipped = np.linalg.norm(f, axis=1) < fitted.params_[4]
    close = np.linalg.norm(lin - f, axis=1) < 1e-6 * (1 + np.linalg.norm(f, axis=1))
    assert unclipped.mean() > 0.5
    assert close[unclipped].mean() >= 0.5


def test_the_prior_model_round_trips_through_a_version_3_file(fitted, tmp_path, rng):
    path = fitted.save(tmp_path / "clf")
    arrays, _, version = load_model_file(path, kind="CLFSE3DS", versions=(3,))
    assert version == 3
    assert not {"wide_samples", "wide_values", "spacing"} & set(arrays)
    assert any(k.startswith("prior_") for k in arrays) == (fitted.prior_ is not None)
    loaded = CLFSE3DS.load(path)
    assert loaded.get_params() == fitted.get_params()
    pos, quat = _off_data_poses(fitted, rng, 50)
    for a, b in zip(fitted.predict(pos, quat), loaded.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)
    assert loaded.certificate_.passed


def _rewrite(path, out, drop=(), replace=None):
    with zipfile.ZipFile(path) as z:
        files = {n: z.read(n) for n in z.namelist() if n not in drop}
    for name, arr in (replace or {}).items():
        buf = io.BytesIO()
        np.save(buf, arr)
        files[name] = buf.getvalue()
    with zipfile.ZipFile(out, "w") as z:
        for n, b in files.items():
            z.writestr(n, b)
    return out


def test_a_file_whose_prior_does_not_match_is_refused(demos, tmp_path):
    model = CLFSE3DS(**WITH_PRIOR).fit(demos)
    path = model.save(tmp_path / "clf")
    moved = _rewrite(
        path,
        tmp_path / "moved.npz",
        replace={"prior_attractor_pos.npy": model.attractor_pos_ + 1.0},
    )
    with pytest.raises(ModelFileError, match="attractor differs"):
        CLFSE3DS.load(moved)
    names = zipfile.ZipFile(path).namelist()
    gone = _rewrite(path, tmp_path / "gone.npz", drop=[n for n in names if n.startswith("prior_")])
    with pytest.raises(ModelFileError, match="missing array"):
        CLFSE3DS.load(gone)


def test_version_1_files_of_the_first_release_load_and_predict_the_same():
    ref = np.load(DATA / "model_v1_CLFSE3DS_predictions.npz")
    model = CLFSE3DS.load(DATA / "model_v1_CLFSE3DS.npz")
    assert model.prior == "none" and model.prior_ is None
    assert model.certificate_.passed
    lin, ang = model.predict(ref["pos"], ref["quat"])
    np.testing.assert_allclose(lin, ref["lin_vel"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ang, ref["ang_vel"], rtol=0, atol=1e-12)


def test_version_2_files_load_with_the_blockwise_correction_and_predict_the_same():
    # written by the release before the joint correction: CLFSE3DS(prior="se3lpvds", rate=0.1,
    # far_rate=0.1, uphill_rate=0.25, far_pull=20.0, max_samples=120) fitted on
    # synthetic_demos(n_demos=3, n_samples=120, seed=11), with its twists at 70 poses
    ref = np.load(DATA / "model_v2_CLFSE3DS_predictions.npz")
    model = CLFSE3DS.load(DATA / "model_v2_CLFSE3DS.npz")
    assert model.correction == "blockwise" and model.prior == "se3lpvds"
    assert model.certificate_.passed
    lin, ang = model.predict(ref["pos"], ref["quat"])
    np.testing.assert_allclose(lin, ref["lin_vel"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ang, ref["ang_vel"], rtol=0, atol=1e-12)


def test_a_file_whose_correction_does_not_match_its_params_is_refused(tmp_path):
    import json

    path = DATA / "model_v2_CLFSE3DS.npz"
    arrays = dict(np.load(path, allow_pickle=False))
    header = json.loads(arrays.pop("__header__").tobytes())
    header["meta"]["params"]["correction"] = "joint"
    buf = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    out = tmp_path / "mismatch.npz"
    np.savez(out, __header__=buf, **arrays)
    with pytest.raises(ModelFileError, match="correction"):
        CLFSE3DS.load(out)
