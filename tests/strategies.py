"""Hypothesis strategies for quaternions, tangent vectors and rotations."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False, width=64)


@st.composite
def unit_quats(draw):
    """Unit quaternions wxyz, including the edge cases: identity, angles near 0 and near pi
    (w ~ 0), both signs."""
    kind = draw(st.sampled_from(["generic", "generic", "near_identity", "near_pi", "axis"]))
    if kind == "generic":
        v = draw(arrays(np.float64, 4, elements=finite))
        if np.linalg.norm(v) < 1e-3:
            v = np.array([1.0, 0.0, 0.0, 0.0])
    else:
        axis = draw(arrays(np.float64, 3, elements=finite))
        n = np.linalg.norm(axis)
        axis = np.array([0.0, 0.0, 1.0]) if n < 1e-3 else axis / n
        eps = draw(st.sampled_from([0.0, 1e-12, 1e-9, 1e-6, 1e-3]))
        if kind == "near_identity":
            angle = eps
        elif kind == "near_pi":
            angle = np.pi - eps
        else:
            angle = draw(st.floats(0.0, np.pi, allow_nan=False))
        v = np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]
    if draw(st.booleans()):
        v = -v
    return v / np.linalg.norm(v)


@st.composite
def tangent_vectors(draw, p, max_norm=np.pi):
    """A tangent vector at ``p`` with norm in [0, max_norm)."""
    v = draw(arrays(np.float64, 4, elements=finite))
    v = v - (v @ p) * p
    n = np.linalg.norm(v)
    scale = draw(st.floats(0.0, max_norm * 0.999, allow_nan=False))
    if n < 1e-9:
        return np.zeros(4)
    return v / n * scale


def random_unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)
