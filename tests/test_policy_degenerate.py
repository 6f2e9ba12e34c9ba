"""Degenerate data and diagnostics: no-motion demos are refused, and the diagnostics' tolerances
and sampling boxes never collapse to nothing."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from policy_synthetic import synthetic_demos

from policies import SE3LPVDS, DecoupledSE3DS, check_convergence, check_stability
from policies.stability import MIN_POS_TOL_M, MIN_SAMPLE_HALF_WIDTH_M, random_poses
from se3ds_gym import Demonstration
from se3ds_gym.demonstration import POS_UNITS, check_motion


@pytest.fixture(scope="module")
def fitted():
    return SE3LPVDS().fit(synthetic_demos(n_demos=2, n_samples=60, seed=4))


def _collapsed(model):
    """The model with a zero-size demo box at its attractor (as a demo that never moves)."""
    m = copy.deepcopy(model)
    m.pos_bounds_ = np.stack([m.attractor_pos_, m.attractor_pos_])
    return m


def _still(n=50, unit="m", pos=(0.5, 0.0, 0.3), quat=(1.0, 0.0, 0.0, 0.0)):
    return Demonstration(
        t=0.02 * np.arange(n),
        pos=np.tile(pos, (n, 1)),
        quat=np.tile(quat, (n, 1)),
        pos_unit=unit,
        name="still",
    )


def test_stability_check_is_never_vacuous(fitted):
    rep = check_stability(_collapsed(fitted), n_states=500)
    # positions are sampled off the attractor, so the position block is really tested
    assert np.isfinite(rep.position.worst_rate) and rep.position.worst_rate < 0
    assert rep.passed


def test_sampling_box_has_a_floor(fitted):
    m = _collapsed(fitted)
    pos, _ = random_poses(m, 2000, scale=2.0, rng=np.random.default_rng(0))
    spread = pos.max(axis=0) - pos.min(axis=0)
    assert np.all(spread > 1.5 * MIN_SAMPLE_HALF_WIDTH_M / POS_UNITS[m.pos_unit_])


def test_convergence_tolerance_has_a_floor(fitted):
    m = _collapsed(fitted)
    rep = check_convergence(m, n_starts=20, horizon_factor=5.0)
    assert rep.pos_tol == pytest.approx(MIN_POS_TOL_M / POS_UNITS[m.pos_unit_])
    # a normal model keeps its relative tolerance
    lo, hi = fitted.pos_bounds_
    assert check_convergence(fitted, n_starts=5, horizon_factor=1.0).pos_tol == pytest.approx(
        0.005 * float(np.max(hi - lo))
    )


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda m: check_stability(m, n_states=0), r"n_states: expected a number > 0, got 0"),
        (lambda m: check_stability(m, dt=float("nan")), r"dt: expected a finite number > 0"),
        (lambda m: check_convergence(m, quat_tol=0.0), r"quat_tol: expected a number > 0"),
        (lambda m: check_convergence(m, n_starts=2.5), r"n_starts: expected an int > 0"),
    ],
)
def test_diagnostic_arguments_are_checked(fitted, call, message):
    with pytest.raises(ValueError, match=message):
        call(fitted)


def test_check_motion():
    moving = synthetic_demos(n_demos=1, n_samples=40, seed=1)[0]
    check_motion([moving])
    with pytest.raises(ValueError, match=r"demos\[1\] \('still'\) does not move in the learned"):
        check_motion([moving, _still()])
    # a demo that only rotates moves for an orientation model, not for a position model
    t = 0.02 * np.arange(50)
    half = 0.2 * t[:, None]
    turning = _still().replace(
        quat=np.concatenate([np.cos(half), np.sin(half), 0 * half, 0 * half], axis=1)
    )
    check_motion([turning])
    check_motion([turning], position=False)
    with pytest.raises(ValueError, match=r"learned position: its position stays within 0 m"):
        check_motion([turning], orientation=False)
    # the floor is in metres: 0.5 mm of motion is motion, in any unit
    creeping = _still(unit="mm").replace(pos=np.linspace([0, 0, 0], [0.5, 0, 0], 50))
    check_motion([creeping], orientation=False)


def test_decoupled_model_has_unit_and_frame():
    m = DecoupledSE3DS().fit(synthetic_demos(n_demos=2, n_samples=60, seed=4))
    assert m.pos_unit_ == "cm" and m.frame_ == m.position_model_.frame_
    assert check_convergence(m, n_starts=5, horizon_factor=1.0).pos_tol > 0
