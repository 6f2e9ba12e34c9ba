"""prepare_demos and demo_attractor: the one preprocessing step of every estimator's fit."""

from __future__ import annotations

import numpy as np
import pytest
from policy_synthetic import synthetic_demos

from baselines import NODEPolicy
from policies import LPVDS, SE3LPVDS, QuaternionDS
from se3ds_gym import (
    PreparedDemos,
    align_attractors,
    demo_attractor,
    finite_difference_twist,
    prepare_demos,
    smooth_savgol,
)
from se3ds_gym.s3 import s3_distance


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos(n_demos=3, n_samples=120, dt=0.01, seed=2, flip_sign=True)


def test_demo_attractor_is_the_common_end_pose_up_to_sign(demos):
    q_end = demos[0].quat[-1]
    moved = [d.replace(pos=d.pos + (i - 1.0), quat=d.quat * (-1) ** i) for i, d in
             enumerate(align_attractors(demos))]  # fmt: skip
    p_att, q_att = demo_attractor(moved)
    np.testing.assert_allclose(p_att, np.mean([d.pos[-1] for d in moved], axis=0))
    np.testing.assert_allclose(p_att, moved[1].pos[-1], atol=1e-12)  # offsets -1, 0, +1
    assert s3_distance(q_att, moved[0].quat[-1]) < 1e-9  # on the first demo's hemisphere
    assert np.abs(q_att @ q_end) > 0.9


def test_defaults_change_nothing(demos):
    prep = prepare_demos(demos)
    assert isinstance(prep, PreparedDemos)
    assert prep.demos == tuple(demos)
    np.testing.assert_array_equal(prep.pos, np.concatenate([d.pos for d in demos]))
    np.testing.assert_array_equal(prep.quat, np.concatenate([d.quat for d in demos]))
    twist = np.concatenate([finite_difference_twist(d.t, d.pos, d.quat) for d in demos])
    np.testing.assert_array_equal(prep.lin_vel, twist[:, :3])
    np.testing.assert_array_equal(prep.ang_vel, twist[:, 3:])
    assert prep.n_samples == (120, 120, 120)
    ends = np.cumsum(prep.n_samples) - 1
    np.testing.assert_array_equal(prep.lin_vel[ends], 0.0)  # demos end at rest
    p_att, q_att = demo_attractor(demos)
    np.testing.assert_array_equal(prep.attractor_pos, p_att)
    np.testing.assert_array_equal(prep.attractor_quat, q_att)
    assert prep.time_scale == pytest.approx(1.19)
    assert prep.dt == pytest.approx(0.01)
    assert (prep.pos_unit, prep.frame) == ("cm", "world")


def test_smoothing_and_alignment_are_the_named_steps(demos):
    prep = prepare_demos(demos, smoothing_window=0.21, align_attractor=True)
    expected = align_attractors([smooth_savgol(d, window_length=21) for d in demos], ramp=True)
    for got, exp in zip(prep.demos, expected, strict=True):
        np.testing.assert_array_equal(got.pos, exp.pos)
        np.testing.assert_array_equal(got.quat, exp.quat)
    p_att, q_att = demo_attractor(expected)
    np.testing.assert_array_equal(prep.attractor_quat, q_att)
    for d in prep.demos:  # every demo ends at the attractor (up to the quaternion's sign)
        np.testing.assert_allclose(d.pos[-1], p_att, atol=1e-9)
        assert abs(abs(d.quat[-1] @ q_att) - 1.0) < 1e-9
    # a window of 3 samples or fewer leaves the demos unsmoothed
    short = prepare_demos(demos, smoothing_window=0.03)
    np.testing.assert_array_equal(short.pos, prepare_demos(demos).pos)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"smoothing_window": -0.1}, "smoothing_window: expected a number >= 0"),
        ({"smoothing_window": np.nan}, "smoothing_window: expected a finite number"),
        ({"smoothing_window": True}, "smoothing_window: expected a finite number"),
        ({"align_attractor": 1}, "align_attractor: expected a bool"),
    ],
)
def test_bad_options(demos, kwargs, match):
    with pytest.raises(ValueError, match=match):
        prepare_demos(demos, **kwargs)
    with pytest.raises(ValueError, match="at least one Demonstration"):
        prepare_demos([])


@pytest.mark.parametrize("cls", [SE3LPVDS, LPVDS, QuaternionDS])
def test_fit_sees_exactly_the_prepared_demos(demos, cls):
    """fit(raw) with smoothing and alignment == fit(prepare_demos(raw)) with neither."""
    kw = {"n_components": 3}
    prep = prepare_demos(demos, smoothing_window=0.3, align_attractor=True)
    a = cls(**kw, smoothing_window=0.3, align_attractor=True).fit(demos)
    b = cls(**kw, smoothing_window=0.0, align_attractor=False).fit(list(prep.demos))
    np.testing.assert_array_equal(a.attractor_pos_, prep.attractor_pos)
    np.testing.assert_array_equal(a.attractor_quat_, prep.attractor_quat)
    pos, quat = prep.pos[::7], prep.quat[::7]
    for x, y in zip(a.predict(pos, quat), b.predict(pos, quat), strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12)


def test_node_uses_the_same_preparation(demos):
    kw = {"hidden_sizes": (8,), "n_iter": 2, "eval_every": 1, "method": "rk4", "batch_size": 4,
          "progress": False}  # fmt: skip
    node = NODEPolicy(**kw).fit(demos)
    np.testing.assert_array_equal(node.quat_att_, demo_attractor(demos)[1])
    aligned = NODEPolicy(**kw, smoothing_window=0.3, align_attractor=True).fit(demos)
    prep = prepare_demos(demos, smoothing_window=0.3, align_attractor=True)
    np.testing.assert_array_equal(aligned.quat_att_, prep.attractor_quat)
    np.testing.assert_array_equal(aligned.pos_mean_, prep.pos.mean(axis=0))
    with pytest.raises(ValueError, match="smoothing_window"):
        NODEPolicy(**kw, smoothing_window=-1.0).fit(demos)


def test_a_failed_refit_leaves_the_previous_fit_intact(demos, monkeypatch):
    import policies._base as base
    from se3ds_gym.errors import SolverError

    model = SE3LPVDS(n_components=3).fit(demos)
    pos, quat = model.attractor_pos_ + 0.5, model.attractor_quat_
    before = model.predict(pos, quat)
    att, mixture = model.attractor_pos_.copy(), model.mixture_

    def fail(*args, **kwargs):
        raise SolverError("linear systems", "infeasible")

    monkeypatch.setattr(base, "solve_linear_systems_joint", fail)
    other = [d.replace(pos=d.pos + 10.0) for d in demos]
    with pytest.raises(SolverError, match="infeasible"):
        model.fit(other)
    assert model.mixture_ is mixture
    np.testing.assert_array_equal(model.attractor_pos_, att)
    for x, y in zip(model.predict(pos, quat), before, strict=True):
        np.testing.assert_array_equal(x, y)
