import numpy as np
import pytest
from strategies import random_unit_quats

from se3ds_gym import (
    Demonstration,
    align_attractors,
    finite_difference_twist,
    resample,
    smooth_savgol,
    trim_stationary,
    with_velocities,
)
from se3ds_gym.quaternion import quat_from_rotvec, quat_multiply
from se3ds_gym.s3 import s3_distance, s3_frechet_mean


def smooth_demo(rng, n=300, dt=0.01, q_end=None, p_end=None):
    t = np.arange(n) * dt
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])  # 0 -> 1, at rest at both ends
    p0 = rng.normal(size=3)
    p1 = p0 + rng.normal(size=3) if p_end is None else p_end
    pos = p0 + np.outer(s, p1 - p0)
    axis = rng.normal(size=3)
    q1 = random_unit_quats(rng, 1)[0] if q_end is None else q_end
    quat = quat_multiply(quat_from_rotvec(np.outer(1 - s, axis)), q1)
    return Demonstration(t=t, pos=pos, quat=quat)


def test_velocities_of_a_linear_motion():
    t = np.linspace(0, 1, 11)
    pos = np.outer(t, [1.0, 2.0, 3.0])
    quat = quat_from_rotvec(np.outer(t, [0.0, 0.0, 0.5]))
    for scheme in ("forward", "central"):
        tw = finite_difference_twist(t, pos, quat, scheme)
        rows = slice(0, 10) if scheme == "forward" else slice(None)
        assert np.allclose(tw[rows, :3], [1, 2, 3])
        assert np.allclose(tw[rows, 3:], [0, 0, 0.5])
    assert np.allclose(finite_difference_twist(t, pos, quat, "forward")[-1], 0)
    with pytest.raises(ValueError, match="Must be one of"):
        finite_difference_twist(t, pos, quat, "backward")


def test_with_velocities_sets_twist(rng):
    d = with_velocities(smooth_demo(rng))
    assert d.twist.shape == (300, 6)


def test_savgol_reduces_noise_and_keeps_shape(rng):
    clean = smooth_demo(rng)
    noisy = clean.replace(
        pos=clean.pos + rng.normal(scale=0.01, size=clean.pos.shape),
        quat=quat_multiply(quat_from_rotvec(rng.normal(scale=0.01, size=(300, 3))), clean.quat),
    )
    sm = smooth_savgol(noisy)
    err_noisy = np.abs(noisy.pos - clean.pos).mean()
    err_sm = np.abs(sm.pos - clean.pos).mean()
    assert err_sm < 0.5 * err_noisy
    ang_sm = s3_distance(sm.quat, clean.quat).mean()
    assert ang_sm < 0.5 * s3_distance(noisy.quat, clean.quat).mean()
    assert np.allclose(np.linalg.norm(sm.quat, axis=1), 1.0)
    # A polynomial path of degree <= polyorder is left unchanged.
    assert np.allclose(smooth_savgol(clean, window_length=5, polyorder=3).pos, clean.pos, atol=1e-4)
    with pytest.raises(ValueError, match="polyorder"):
        smooth_savgol(clean, window_length=3, polyorder=3)


def test_trim_stationary(rng):
    d = smooth_demo(rng)
    still_head = np.repeat(d.pos[:1], 50, 0)
    still_tail = np.repeat(d.pos[-1:], 40, 0)
    padded = Demonstration(
        t=np.arange(390) * 0.01,
        pos=np.concatenate([still_head, d.pos, still_tail]),
        quat=np.concatenate([np.repeat(d.quat[:1], 50, 0), d.quat, np.repeat(d.quat[-1:], 40, 0)]),
    )
    tr = trim_stationary(padded)
    assert 290 <= tr.n_samples <= 300 + 2
    assert np.linalg.norm(tr.pos[-1] - d.pos[-1]) < 1e-3
    assert np.linalg.norm(tr.pos[0] - d.pos[0]) < 1e-3


def test_resample_preserves_endpoints_and_interpolates(rng):
    d = smooth_demo(rng)
    r = resample(d, n_samples=50)
    assert r.n_samples == 50
    assert np.allclose(r.pos[[0, -1]], d.pos[[0, -1]])
    assert np.allclose(r.quat[[0, -1]], d.quat[[0, -1]])
    r2 = resample(d, dt=0.02)
    assert np.allclose(np.diff(r2.t), 0.02)
    assert np.allclose(r2.pos, d.pos[::2][: r2.n_samples], atol=1e-12)
    assert np.allclose(r2.quat, d.quat[::2][: r2.n_samples], atol=1e-9)
    with pytest.raises(ValueError, match="exactly one"):
        resample(d)


def test_align_attractors(rng):
    q_end = random_unit_quats(rng, 1)[0]
    demos = []
    for _ in range(4):
        dq = quat_from_rotvec(rng.normal(scale=0.05, size=3))
        demos.append(smooth_demo(rng, q_end=quat_multiply(dq, q_end), p_end=rng.normal(size=3)))
    demos[1] = demos[1].replace(quat=-demos[1].quat)  # other cover: same rotation
    ends_q = np.stack([d.quat[-1] for d in demos])
    ends_q[1] *= -1
    q_att = s3_frechet_mean(ends_q).mean
    p_att = np.mean([d.pos[-1] for d in demos], axis=0)
    for ramp in (False, True):
        out = align_attractors(demos, ramp=ramp)
        for d, o in zip(demos, out, strict=True):
            assert np.allclose(o.pos[-1], p_att)
            assert min(np.abs(o.quat[-1] - q_att).max(), np.abs(o.quat[-1] + q_att).max()) < 1e-9
            if ramp:
                assert np.allclose(o.pos[0], d.pos[0]) and np.allclose(o.quat[0], d.quat[0])
            else:
                assert np.allclose(o.pos - d.pos, o.pos[-1] - d.pos[-1])
