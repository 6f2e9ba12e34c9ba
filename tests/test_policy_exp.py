"""The kernel weights' ``exp(-u)`` (policies._exp) against numpy's ``exp``."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from policies._exp import U_MAX, exp_neg_inplace


def _ulps(got, u):
    ref = np.exp(-u)
    return np.abs(got - ref) / np.spacing(ref)


def test_dense_grid_within_two_ulps():
    # the kernels' range [0, 18] densely, the rest of the range coarsely; the ends of the
    # reduction intervals (u = (k + 1/2) ln 2) and tiny arguments explicitly
    k = np.arange(0, 1000)
    u = np.concatenate([
        np.linspace(0.0, 18.0, 400_001),
        np.linspace(18.0, U_MAX, 50_001),
        (k + 0.5) * np.log(2.0),
        np.nextafter((k + 0.5) * np.log(2.0), 0.0),
        [0.0, 5e-324, 1e-300, 1e-17, 1e-9],
    ])  # fmt: skip
    u = u[u <= U_MAX]
    a = u.copy()
    exp_neg_inplace(a, a.size, 1.0)
    assert _ulps(a, u).max() <= 2.0


@settings(max_examples=200, deadline=None)
@given(
    u=st.floats(0.0, 50.0, allow_nan=False),
    scale=st.floats(1e-3, 1e3, allow_nan=False),
)
def test_scaled_argument_within_two_ulps(u, scale):
    # the kernels pass squared distances and 1 / (2 h^2): the product is the argument
    a = np.array([u])
    exp_neg_inplace(a, 1, scale)
    v = scale * u
    if v <= U_MAX:
        assert _ulps(a, np.array([v]))[0] <= 2.0
    else:
        assert a[0] == 0.0


def test_only_the_first_n_change_and_special_values():
    a = np.array([1.0, 2.0, 3.0, 4.0])
    exp_neg_inplace(a, 2, 1.0)
    np.testing.assert_allclose(a[:2], np.exp([-1.0, -2.0]), rtol=1e-15)
    np.testing.assert_array_equal(a[2:], [3.0, 4.0])
    b = np.array([np.inf, U_MAX * 1.01, 1e300, np.nan, 0.0])
    exp_neg_inplace(b, b.size, 1.0)
    np.testing.assert_array_equal(b[:3], 0.0)
    assert np.isnan(b[3]) and b[4] == 1.0
