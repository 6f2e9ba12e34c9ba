"""Env package pieces that need no simulator: registration, the twist-to-goal law,
the expert's SE(3) path, dataset look-up."""

import sys

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import se3ds_gym.envs as envs
from se3ds_gym.envs.experts import Keyframe, SE3Path
from se3ds_gym.envs.reference import ReferenceTracker, quat_rotvec_world
from se3ds_gym.quaternion import quat_wxyz_from_xyzw, quat_xyzw_from_wxyz


def _rot(q_wxyz):
    return Rotation.from_quat(quat_xyzw_from_wxyz(q_wxyz))


@pytest.mark.parametrize("env_id", envs.ENV_IDS)
def test_registered_with_time_limit(env_id):
    spec = gym.spec(env_id)
    assert spec.max_episode_steps == 200
    assert spec.entry_point.startswith("se3ds_gym.envs.")
    assert isinstance(spec.entry_point, str)


def test_all_names_exist():
    for name in envs.__all__:
        assert getattr(envs, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        envs.Nope  # noqa: B018


def test_default_dataset_lookup_errors():
    with pytest.raises(ValueError, match="no default dataset for 'se3ds_gym/Nope-v0'"):
        envs.default_dataset_path("se3ds_gym/Nope-v0")


def test_shipped_datasets_are_small_and_metric():
    for env_id in envs.ENV_IDS:
        path = envs.default_dataset_path(env_id)
        assert path.stat().st_size < 1024**2
        demos = envs.load_default_demos(env_id)
        assert len(demos) == envs.DEFAULT_DATASETS[env_id][1]
        for d in demos:
            assert d.pos_unit == "m" and d.frame == "world" and d.success is True
            assert np.allclose(np.diff(d.t), 0.05)  # the envs' control period (20 Hz)
            assert d.twist is not None and d.twist.shape == (d.n_samples, 6)
            assert 2.0 < d.duration < 8.0
            # Demos end at rest at their final pose.
            assert np.linalg.norm(d.twist[-1, :3]) < 0.01
            assert np.linalg.norm(d.twist[-1, 3:]) < 0.05


# ---------------------------------------------------------------- reference tracker
def _tracker(**kw):
    args = dict(dt=0.05, lead_s=0.16, max_pos_error_m=0.03, max_rot_error_rad=0.3)
    args.update(kw)
    return ReferenceTracker(**args)


def test_tracker_goal_leads_the_integrated_reference(rng):
    tr = _tracker()
    p0 = rng.normal(size=3)
    q0 = quat_wxyz_from_xyzw(Rotation.random(random_state=1).as_quat())
    tr.reset(p0, q0)
    v = np.array([0.05, -0.02, 0.01])
    w = np.array([0.3, -0.2, 0.5])
    goal_p, goal_q = tr.step(v, w, p0, q0)
    # Reference: one step of the world-frame twist kinematics.
    assert np.allclose(tr.pos_ref, p0 + v * 0.05)
    ref = Rotation.from_rotvec(w * 0.05) * _rot(q0)
    assert (ref.inv() * _rot(tr.quat_ref)).magnitude() < 1e-12
    # Goal: the reference advanced by lead - dt / 2 along the same twist.
    lead = 0.16 - 0.025
    assert np.allclose(goal_p, tr.pos_ref + v * lead)
    want = Rotation.from_rotvec(w * lead) * _rot(tr.quat_ref)
    assert (want.inv() * _rot(goal_q)).magnitude() < 1e-12
    assert not tr.clamped


def test_tracker_clamps_the_reference_near_the_measured_pose():
    tr = _tracker()
    q = np.array([1.0, 0.0, 0.0, 0.0])
    tr.reset(np.zeros(3), q)
    # The hand does not move: the reference runs ahead until the clamp holds it.
    for _ in range(20):
        tr.step(np.array([0.2, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), np.zeros(3), q)
    assert tr.clamped
    assert np.linalg.norm(tr.pos_ref) == pytest.approx(0.03)
    assert np.allclose(tr.pos_ref, [0.03, 0.0, 0.0])
    assert _rot(tr.quat_ref).magnitude() == pytest.approx(0.3)
    assert np.allclose(_rot(tr.quat_ref).as_rotvec(), [0.0, 0.0, 0.3])


def test_quat_rotvec_world_matches_scipy(rng):
    for seed in range(20):
        a, b = Rotation.random(2, random_state=seed)
        got = quat_rotvec_world(quat_wxyz_from_xyzw(a.as_quat()), quat_wxyz_from_xyzw(b.as_quat()))
        assert np.allclose(got, (a * b.inv()).as_rotvec(), atol=1e-12)


# ---------------------------------------------------------------- expert path
def _keyframes():
    q1 = quat_wxyz_from_xyzw(Rotation.from_rotvec([0.0, 0.0, 1.2]).as_quat())
    q2 = quat_wxyz_from_xyzw(Rotation.from_rotvec([0.6, 0.0, 1.5]).as_quat())
    return [
        Keyframe(1.0, np.array([0.1, 0.0, 0.0]), q1),
        Keyframe(2.5, np.array([0.2, 0.1, -0.05]), q2),
    ]


def test_path_passes_through_keyframes_at_rest_at_ends():
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    path = SE3Path(np.zeros(3), q0, _keyframes())
    assert path.duration_s == 2.5
    for k in _keyframes():
        p, q = path.pose(k.time_s)
        assert np.allclose(p, k.pos, atol=1e-12)
        assert (_rot(k.quat).inv() * _rot(q)).magnitude() < 1e-9
    h = 1e-4
    for t in (0.0, 2.5 - h):
        (pa, qa), (pb, qb) = path.pose(t), path.pose(t + h)
        assert np.linalg.norm(pb - pa) / h < 1e-3
        assert (_rot(qa).inv() * _rot(qb)).magnitude() / h < 1e-3
    # Not at rest at the interior keyframe.
    (pa, _), (pb, _) = path.pose(1.0), path.pose(1.0 + h)
    assert np.linalg.norm(pb - pa) / h > 0.01


def test_path_velocity_is_continuous():
    path = SE3Path(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), _keyframes())
    t = np.linspace(0.0, 2.5, 2001)
    pos = np.array([path.pose(s)[0] for s in t])
    vel = np.diff(pos, axis=0) / np.diff(t)[:, None]
    assert np.max(np.abs(np.diff(vel, axis=0))) < 1e-3  # no jumps between samples


def test_path_rejects_bad_keyframe_times():
    k = _keyframes()
    with pytest.raises(ValueError, match="strictly increasing"):
        SE3Path(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), [k[1], k[0]])
    with pytest.raises(ValueError, match="quat0"):
        SE3Path(np.zeros(3), np.array([2.0, 0.0, 0.0, 0.0]), k)


def test_gl_backend_is_chosen_only_when_nobody_chose_one(monkeypatch):
    from mujoco.rendering.classic import gl_context

    from se3ds_gym.envs import _rendering

    monkeypatch.setattr(gl_context, "_MUJOCO_GL", "osmesa")  # MUJOCO_GL at MuJoCo's import
    monkeypatch.delenv("DISPLAY", raising=False)
    assert _rendering._headless_gl_context() is None
    monkeypatch.setattr(gl_context, "_MUJOCO_GL", "")
    monkeypatch.setenv("DISPLAY", ":0")
    assert _rendering._headless_gl_context() is None
    if sys.platform.startswith("linux"):
        monkeypatch.delenv("DISPLAY")
        assert _rendering._headless_gl_context().__module__.startswith("mujoco.egl")
