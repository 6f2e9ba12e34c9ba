import warnings

import numpy as np
import pytest
from strategies import random_unit_quats

from se3ds_gym import DataFormatError, Demonstration, DemonstrationWarning


def make(n=10, **kw):
    rng = np.random.default_rng(0)
    args = dict(
        t=np.arange(n) * 0.1,
        pos=rng.normal(size=(n, 3)),
        quat=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
    )
    args.update(kw)
    return Demonstration(**args)


def test_valid_demo_is_read_only_float64():
    d = make(pos_unit="cm", frame="robot_base", name="x")
    assert d.n_samples == 10 and d.duration == pytest.approx(0.9)
    assert d.pos.dtype == np.float64 and not d.pos.flags.writeable
    with pytest.raises(ValueError):
        d.pos[0, 0] = 1.0
    assert d.corrections == ()
    assert d.lin_vel is None


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        (dict(pos=np.zeros((10, 2))), r"pos: expected shape \(10, 3\), got \(10, 2\)"),
        (dict(quat=np.zeros((9, 4))), r"quat: expected shape \(10, 4\), got \(9, 4\)"),
        (dict(t=np.zeros((10, 1))), r"t: expected shape \(N\)"),
        (dict(pos=np.full((10, 3), np.nan)), "non-finite"),
        (dict(t=np.r_[np.arange(9) * 0.1, np.inf]), "non-finite"),
        (dict(quat=np.tile([2.0, 0, 0, 0], (10, 1))), "unit quaternions"),
        (dict(quat=np.zeros((10, 4))), "unit quaternions"),
        (dict(t=np.r_[0.0, 0.2, 0.1, np.arange(3, 10) * 0.1]), "strictly increasing"),
        (dict(t=np.r_[0.0, 0.0, np.arange(2, 10) * 0.1]), "strictly increasing"),
        (dict(pos_unit="inch"), "pos_unit"),
        (dict(twist=np.zeros((10, 3))), r"twist: expected shape \(10, 6\)"),
    ],
)
def test_bad_input_is_named(kw, match):
    with pytest.raises(DataFormatError, match=match):
        make(**kw)


@pytest.mark.parametrize("n", [0, 1])
def test_too_few_samples(n):
    with pytest.raises(DataFormatError, match="at least 2 samples"):
        Demonstration(t=np.arange(n), pos=np.zeros((n, 3)), quat=np.tile([1.0, 0, 0, 0], (n, 1)))


def test_sign_flips_fixed_and_reported(rng):
    q = np.tile(random_unit_quats(rng, 1), (10, 1))
    q[4:7] *= -1
    with pytest.warns(DemonstrationWarning, match="2 quaternion sign flip"):
        d = make(quat=q)
    assert np.allclose(d.quat, q[0])
    assert any("sign flip" in c for c in d.corrections)


def test_renormalisation_within_tolerance_is_reported():
    q = np.tile([1.0 + 5e-4, 0.0, 0.0, 0.0], (10, 1))
    with pytest.warns(DemonstrationWarning, match="renormalised"):
        d = make(quat=q)
    assert np.allclose(np.linalg.norm(d.quat, axis=1), 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make(quat=np.tile([1.0 + 1e-14, 0, 0, 0], (10, 1)))  # float noise: silent


def test_unit_conversion_scales_positions_and_linear_twist():
    tw = np.ones((10, 6))
    d = make(pos_unit="cm", twist=tw)
    m = d.to_unit("m")
    assert m.pos_unit == "m"
    assert np.allclose(m.pos, d.pos / 100)
    assert np.allclose(m.twist[:, :3], 0.01) and np.allclose(m.twist[:, 3:], 1.0)
    assert np.allclose(m.to_unit("cm").pos, d.pos)


def test_replace_revalidates():
    d = make()
    with pytest.raises(DataFormatError):
        d.replace(pos=np.zeros((3, 3)))
