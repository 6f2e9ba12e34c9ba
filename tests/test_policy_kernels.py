"""The compiled predict/gamma kernel against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from policy_reference import gamma_reference, twist_reference
from policy_synthetic import synthetic_demos

from policies import LPVDS, SE3LPVDS, QuaternionDS, _kernels
from se3ds_gym import quat_normalize


@pytest.fixture(scope="module", params=[SE3LPVDS, LPVDS, QuaternionDS])
def model(request):
    return request.param(n_components=4).fit(synthetic_demos(n_demos=3, n_samples=120, seed=5))


def _states(model, rng, n):
    lo, hi = model.pos_bounds_
    pos = lo + (hi - lo) * rng.uniform(-0.2, 1.2, size=(n, 3))
    quat = quat_normalize(rng.normal(size=(n, 4)))
    quat[: n // 2] = quat_normalize(model.attractor_quat_ + 0.3 * rng.normal(size=(n // 2, 4)))
    return pos, quat


def test_predict_matches_the_reference_formula(model, rng):
    pos, quat = _states(model, rng, 300)
    lin, ang = model.predict(pos, quat)
    lin_r, ang_r = twist_reference(model, pos, quat)
    scale_v = max(1.0, np.abs(lin_r).max())
    np.testing.assert_allclose(lin, lin_r, atol=1e-9 * scale_v)
    np.testing.assert_allclose(ang, ang_r, atol=1e-6 * max(1.0, np.abs(ang_r).max()))
    np.testing.assert_allclose(model.gamma(pos, quat), gamma_reference(model, pos, quat), atol=1e-9)


def test_one_sided_models_return_zero_for_the_part_they_do_not_model(model, rng):
    pos, quat = _states(model, rng, 50)
    lin, ang = model.predict(pos, quat)
    if isinstance(model, LPVDS):
        np.testing.assert_array_equal(ang, 0.0)
        assert np.abs(lin).max() > 0
    elif isinstance(model, QuaternionDS):
        np.testing.assert_array_equal(lin, 0.0)
        assert np.abs(ang).max() > 0


def test_single_state_equals_batch_row_and_parallel_equals_serial(model, rng):
    pos, quat = _states(model, rng, 3000)  # above the parallel threshold
    assert len(pos) >= _kernels._PARALLEL_MIN_BATCH
    lin, ang = model.predict(pos, quat)
    lin_s, ang_s = model.predict(pos[:100], quat[:100])  # serial path
    np.testing.assert_array_equal(lin[:100], lin_s)
    np.testing.assert_array_equal(ang[:100], ang_s)
    for i in (0, 7, 99):
        v, w = model.predict(pos[i], quat[i])
        assert v.shape == (3,) and w.shape == (3,)
        np.testing.assert_array_equal(v, lin[i])
        np.testing.assert_array_equal(w, ang[i])
        g = model.gamma(pos[i], quat[i])
        assert g.shape == (model.n_components_,)


def test_inputs_that_are_not_float64_arrays_take_the_checked_path(model):
    p = [1.0, 2.0, 3.0]
    q = [1.0, 0.0, 0.0, 0.0]
    v1, w1 = model.predict(p, q)
    v2, w2 = model.predict(np.array(p), np.array(q))
    np.testing.assert_array_equal(v1, v2)
    np.testing.assert_array_equal(w1, w2)
    v3, _ = model.predict(np.array(p, dtype=np.float32), np.array(q, dtype=np.float32))
    np.testing.assert_allclose(v3, v2, rtol=1e-6)
    # slightly non-unit quaternions are renormalised on both paths
    v4, w4 = model.predict(np.array(p), np.array([1.0005, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(w4, w2, atol=1e-12)
    np.testing.assert_allclose(v4, v2, atol=1e-12)


def test_exact_attractor_and_exact_mean_orientations_are_finite(model):
    p = model.attractor_pos_
    q = model.attractor_quat_
    v, w = model.predict(p, q)
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    np.testing.assert_allclose(w, 0.0, atol=1e-12)
    mix = model.mixture_
    if mix.has_quat:
        for mu in mix.means_quat:
            for s in (1.0, -1.0):
                v, w = model.predict(p + 3.0, s * mu)
                assert np.all(np.isfinite(v)) and np.all(np.isfinite(w))
