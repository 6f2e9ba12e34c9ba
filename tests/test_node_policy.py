"""NODEPolicy: estimator contract, determinism, persistence, frames, bad input, training."""

from __future__ import annotations

import json
import warnings
import zipfile

import numpy as np
import pytest
import torch
from sklearn.base import clone

import baselines
from baselines import NODE_PRESETS, NODEPolicy
from baselines._node_state import pose_from_state
from baselines._node_torch import VectorField, WindowData
from se3ds_gym import Demonstration, resample, rollout
from se3ds_gym.envs import load_default_demos
from se3ds_gym.errors import ModelFileError, NotFittedError
from se3ds_gym.kinematics import angular_velocity_world
from se3ds_gym.metrics import dtw_distance
from se3ds_gym.model_file import load_model_file
from se3ds_gym.quaternion import quat_normalize

# Small and fast, but a real task: 3 of the shipped BoxOpening demos (98 samples each, m,
# dt 0.05 s).
FAST = {"hidden_sizes": (32, 32), "n_iter": 30, "batch_size": 16, "eval_every": 10,
        "method": "rk4", "progress": False, "random_state": 3, "n_threads": 1}  # fmt: skip


@pytest.fixture(scope="module")
def demos():
    return load_default_demos("se3ds_gym/BoxOpening-v0")[:3]


@pytest.fixture(scope="module")
def fitted(demos):
    return NODEPolicy(**FAST).fit(demos)


def _poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * 10.0, quat_normalize(rng.normal(size=(n, 4)))


# ---------------------------------------------------------------- interface
def test_public_names_exist():
    for name in baselines.__all__:
        assert hasattr(baselines, name)


def test_init_only_stores_hyperparameters():
    p = NODEPolicy((7,), lr=0.5, method="nonsense")  # validated in fit, not here
    assert p.hidden_sizes == (7,) and p.lr == 0.5 and p.method == "nonsense"
    assert not any(k.endswith("_") for k in vars(p))
    assert clone(p).get_params() == p.get_params()


def test_fit_returns_self_and_sets_learned_attributes(demos):
    p = NODEPolicy(**FAST)
    assert p.fit(demos) is p
    n_in, hs = 6, FAST["hidden_sizes"]
    sizes = [n_in, *hs, 6]
    assert p.n_params_ == sum(sizes[i] * sizes[i + 1] + sizes[i + 1] for i in range(len(hs) + 1))
    assert p.n_params_ == sum(w.size + b.size for w, b in p.weights_)
    assert p.loss_curve_.shape == (FAST["n_iter"],)
    np.testing.assert_array_equal(p.eval_iters_, [0, 10, 20, 30])
    assert p.best_loss_ == p.eval_losses_.min()
    assert p.eval_losses_[list(p.eval_iters_).index(p.best_iter_)] == p.best_loss_
    assert p.n_iter_ == FAST["n_iter"] and not p.stopped_by_time_
    assert p.pos_unit_ == "m" and p.frame_ == "world"
    assert p.window_ == 20
    np.testing.assert_allclose(np.linalg.norm(p.quat_att_), 1.0)
    assert p.fit_time_s_ > 0


def test_predict_single_and_batch_agree(fitted):
    pos, quat = _poses(5)
    v, w = fitted.predict(pos, quat)
    assert v.shape == (5, 3) and w.shape == (5, 3)
    for i in range(5):
        vi, wi = fitted.predict(pos[i], quat[i])
        assert vi.shape == (3,) and wi.shape == (3,)
        np.testing.assert_allclose(vi, v[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(wi, w[i], rtol=1e-12, atol=1e-12)


def test_predict_is_sign_invariant_in_the_quaternion(fitted):
    pos, quat = _poses(8, seed=1)
    v1, w1 = fitted.predict(pos, quat)
    v2, w2 = fitted.predict(pos, -quat)
    np.testing.assert_allclose(v1, v2, atol=1e-12)
    np.testing.assert_allclose(w1, w2, atol=1e-12)


def test_numpy_predict_matches_the_trained_torch_field(fitted):
    field = VectorField(fitted.hidden_sizes, fitted.activation, fitted.time_input)
    for m, (w, b) in zip(field.linear_layers(), fitted.weights_, strict=True):
        m.weight.data = torch.from_numpy(w)
        m.bias.data = torch.from_numpy(b)
    x = np.random.default_rng(4).normal(size=(10, 6))
    want = field(torch.from_numpy(x.astype(np.float32))).detach().numpy()
    np.testing.assert_allclose(fitted._state_velocity(x, None), want, rtol=1e-4, atol=1e-5)


def test_predicted_twist_is_the_state_derivative_in_the_world_frame(fitted):
    """Finite differences of the pose along the state flow x + eps f(x) give predict's twist."""
    pos, quat = _poses(6, seed=2)
    norm = fitted._norm()
    from baselines._node_state import state_from_pose

    x = state_from_pose(pos, quat, **norm)
    xdot = fitted._state_velocity(x, None)
    eps = 1e-6
    p0, q0 = pose_from_state(x - eps * xdot, **norm)
    p1, q1 = pose_from_state(x + eps * xdot, **norm)
    v, w = fitted.predict(pos, quat)
    np.testing.assert_allclose(v, (p1 - p0) / (2 * eps), rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(w, angular_velocity_world(q0, q1, 2 * eps), rtol=1e-5, atol=1e-7)


def test_works_in_the_rollout_harness(fitted, demos):
    d = demos[0]
    ro = rollout(fitted, d.pos[0], d.quat[0], dt=d.dt[0], n_steps=d.n_samples)
    assert ro.pos.shape == (1, d.n_samples, 3) and np.all(np.isfinite(ro.pos))


def test_not_fitted_errors():
    p = NODEPolicy()
    with pytest.raises(NotFittedError, match="not fitted"):
        p.predict(np.zeros(3), np.array([1.0, 0, 0, 0]))
    with pytest.raises(NotFittedError, match="not fitted"):
        p.save("unused.npz")


def test_thread_count_is_respected_and_restored(demos):
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        p = NODEPolicy(**{**FAST, "n_iter": 0, "n_threads": 2}).fit(demos)
        assert p.n_threads_ == 2
        assert torch.get_num_threads() == 1
        q = NODEPolicy(**{**FAST, "n_iter": 2, "n_threads": None}).fit(demos)
        assert q.n_threads_ == 1
    finally:
        torch.set_num_threads(before)


def test_time_budget_stops_training(demos):
    p = NODEPolicy(**{**FAST, "n_iter": 10_000, "max_time_s": 1e-3}).fit(demos)
    assert p.stopped_by_time_ and p.n_iter_ < 10_000
    assert p.eval_iters_[-1] == p.n_iter_


def test_authors_minibatch_one_window_per_demo(demos):
    p = NODEPolicy(**{**FAST, "batch_size": None, "n_iter": 5}).fit(demos)
    assert np.all(np.isfinite(p.loss_curve_))


def test_time_input_needs_t_in_predict(demos):
    p = NODEPolicy(**{**FAST, "time_input": True, "n_iter": 5}).fit(demos)
    assert p.weights_[0][0].shape == (FAST["hidden_sizes"][0], 7)
    pos, quat = _poses(4)
    with pytest.raises(ValueError, match="needs t"):
        p.predict(pos, quat)
    v1, w1 = p.predict(pos, quat, t=2.0)
    v2, w2 = p.predict(pos, quat, t=np.full(4, 2.0))
    np.testing.assert_array_equal(v1, v2)
    np.testing.assert_array_equal(w1, w2)
    v3, _ = p.predict(pos, quat, t=5.0)
    assert not np.allclose(v1, v3)
    with pytest.raises(ValueError, match="t: expected shape"):
        p.predict(pos, quat, t=np.zeros(3))


def test_t_is_refused_without_time_input(fitted):
    with pytest.raises(ValueError, match="only used"):
        fitted.predict(np.zeros(3), np.array([1.0, 0, 0, 0]), t=1.0)


def test_presets():
    assert NODEPolicy.from_preset().get_params() == NODEPolicy().get_params()
    paper = NODEPolicy.from_preset("paper", n_iter=7)
    assert paper.hidden_sizes == (1500, 1500, 1500) and paper.n_iter == 7
    assert paper.method == "dopri5" and (paper.rtol, paper.atol) == (1e-6, 1e-7)
    assert paper.lr == 1e-4 and paper.time_input and paper.activation == "elu"
    assert set(NODE_PRESETS) == {"default", "paper"}
    with pytest.raises(ValueError, match=r'Invalid preset "x"\. Must be one of'):
        NODEPolicy.from_preset("x")


def test_default_preset_is_what_the_readme_states(demos):
    p = NODEPolicy()
    assert (p.hidden_sizes, p.activation, p.time_input) == ((128, 128, 128), "elu", False)
    assert (p.method, p.rtol, p.atol, p.window) == ("dopri5", 1e-6, 1e-7, 20)
    assert (p.batch_size, p.n_iter, p.lr, p.lr_final) == (64, 2000, 3e-3, 3e-5)
    assert p.n_threads == 1
    assert NODEPolicy(n_iter=0, progress=False).fit(demos).n_params_ == 34_694


def test_paper_preset_size(demos):
    short = [resample(d, n_samples=25) for d in demos]
    p = NODEPolicy.from_preset("paper", n_iter=1, eval_every=1, progress=False).fit(short)
    # 7 -> 1500 -> 1500 -> 1500 -> 6 (time input): about 4.5 M parameters.
    assert p.n_params_ == 7 * 1500 + 1500 + 2 * (1500 * 1500 + 1500) + 1500 * 6 + 6


# ---------------------------------------------------------------- determinism
def test_same_seed_same_loss_curve_and_predictions(demos, fitted):
    again = NODEPolicy(**FAST).fit(demos)
    np.testing.assert_array_equal(again.loss_curve_, fitted.loss_curve_)
    np.testing.assert_array_equal(again.eval_losses_, fitted.eval_losses_)
    pos, quat = _poses(7)
    for a, b in zip(again.predict(pos, quat), fitted.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)


def test_other_seed_other_loss_curve(demos, fitted):
    other = NODEPolicy(**{**FAST, "random_state": FAST["random_state"] + 1}).fit(demos)
    assert not np.array_equal(other.loss_curve_, fitted.loss_curve_)


def test_seed_is_the_deprecated_name_of_random_state(demos, fitted, tmp_path):
    old = {k: v for k, v in FAST.items() if k != "random_state"}
    with pytest.warns(FutureWarning, match=r"NODEPolicy\(seed=...\) is deprecated.*random_state"):
        p = NODEPolicy(**old, seed=FAST["random_state"]).fit(demos)
    np.testing.assert_array_equal(p.loss_curve_, fitted.loss_curve_)
    for a, b in zip(p.predict(*_poses(5)), fitted.predict(*_poses(5)), strict=True):
        np.testing.assert_array_equal(a, b)
    assert clone(p).get_params()["seed"] == FAST["random_state"]
    with pytest.warns(FutureWarning):
        NODEPolicy(seed=2, random_state=2).check_params()
    with pytest.warns(FutureWarning), pytest.raises(ValueError, match="give only random_state"):
        NODEPolicy(seed=2, random_state=5).check_params()
    with pytest.warns(FutureWarning), pytest.raises(ValueError, match="seed: expected an int"):
        NODEPolicy(seed=True).check_params()
    # The file holds random_state, and loading it is silent.
    path = p.save(tmp_path / "old_name")
    _, meta, version = load_model_file(path, kind="NODEPolicy", versions=(2,))
    assert version == 2 and meta["params"]["random_state"] == FAST["random_state"]
    assert "seed" not in meta["params"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = NODEPolicy.load(path)
        NODEPolicy(**FAST).check_params()
    assert back.random_state == FAST["random_state"] and back.seed == "deprecated"


def test_fit_does_not_touch_the_global_torch_rng(demos):
    torch.manual_seed(123)
    want = torch.rand(3)
    torch.manual_seed(123)
    NODEPolicy(**{**FAST, "n_iter": 2}).fit(demos)
    np.testing.assert_array_equal(torch.rand(3), want)


# ---------------------------------------------------------------- persistence
def test_save_load_round_trip_is_identical(fitted, tmp_path):
    path = fitted.save(tmp_path / "node")
    assert path.suffix == ".npz"
    loaded = NODEPolicy.load(path)
    assert loaded.get_params() == fitted.get_params()
    for name in ("n_params_", "time_scale_", "window_", "best_iter_", "best_loss_",
                 "n_iter_", "stopped_by_time_", "n_threads_", "fit_time_s_", "pos_unit_",
                 "frame_"):  # fmt: skip
        assert getattr(loaded, name) == getattr(fitted, name), name
    for name in ("pos_mean_", "pos_scale_", "quat_att_", "ori_mean_", "ori_std_", "loss_curve_",
                 "eval_iters_", "eval_losses_"):  # fmt: skip
        np.testing.assert_array_equal(getattr(loaded, name), getattr(fitted, name))
    pos, quat = _poses(9)
    for a, b in zip(loaded.predict(pos, quat), fitted.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)


def test_save_load_time_input_model(demos, tmp_path):
    p = NODEPolicy(**{**FAST, "time_input": True, "n_iter": 3}).fit(demos)
    loaded = NODEPolicy.load(p.save(tmp_path / "t.npz"))
    pos, quat = _poses(3)
    np.testing.assert_array_equal(
        loaded.predict(pos, quat, t=1.5)[1], p.predict(pos, quat, t=1.5)[1]
    )


def _rewrite(path, out, *, drop=None, replace=None, header=None):
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    if header is not None:
        h = json.loads(data["__header__"].tobytes().decode())
        header(h)
        data["__header__"] = np.frombuffer(json.dumps(h).encode(), dtype=np.uint8)
    if drop:
        del data[drop]
    if replace:
        data.update(replace)
    np.savez(out, **data)
    return out


def test_load_rejects_bad_files(fitted, tmp_path):
    good = fitted.save(tmp_path / "good.npz")
    with pytest.raises(FileNotFoundError):
        NODEPolicy.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ModelFileError, match="not a readable model file"):
        NODEPolicy.load(tmp_path / "junk.npz")
    bad = _rewrite(good, tmp_path / "kind.npz", header=lambda h: h.update(kind="SE3LPVDS"))
    with pytest.raises(ModelFileError, match="holds a 'SE3LPVDS' model"):
        NODEPolicy.load(bad)
    bad = _rewrite(good, tmp_path / "ver.npz", header=lambda h: h.update(version=99))
    with pytest.raises(ModelFileError, match="version 99 is not supported"):
        NODEPolicy.load(bad)
    bad = _rewrite(good, tmp_path / "drop.npz", drop="W1")
    with pytest.raises(ModelFileError, match=r"missing array 'W1' \(expected shape \(s2, s1\) = "):
        NODEPolicy.load(bad)
    bad = _rewrite(good, tmp_path / "shape.npz", replace={"W0": np.zeros((32, 5), np.float32)})
    with pytest.raises(ModelFileError, match=r"'W0' has shape \(32, 5\), expected shape \(s1, s0"):
        NODEPolicy.load(bad)
    bad = _rewrite(good, tmp_path / "nan.npz", replace={"b0": np.full(32, np.nan, np.float32)})
    with pytest.raises(ModelFileError, match=r"member 'b0' holds nan at \[0\], expected a finite"):
        NODEPolicy.load(bad)

    def wreck(h):
        h["meta"]["params"]["method"] = "magic"

    bad = _rewrite(good, tmp_path / "param.npz", header=wreck)
    with pytest.raises(ModelFileError, match='Invalid method "magic"'):
        NODEPolicy.load(bad)

    def no_meta(h):
        del h["meta"]["time_scale"]

    bad = _rewrite(good, tmp_path / "meta.npz", header=no_meta)
    with pytest.raises(ModelFileError, match="header field 'time_scale' is missing"):
        NODEPolicy.load(bad)
    with zipfile.ZipFile(good) as z:  # the file holds numeric arrays only
        assert all(n.endswith(".npy") for n in z.namelist())


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("pos", "quat", "match"),
    [
        (np.zeros(2), np.array([1.0, 0, 0, 0]), r"pos: expected shape \(3\), got \(2,\)"),
        (np.zeros((2, 3)), np.array([1.0, 0, 0, 0]), r"quat: expected shape \(N, 4\)"),
        (np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (3, 1)), "batch sizes differ"),
        (np.array([0.0, np.nan, 0]), np.array([1.0, 0, 0, 0]), "non-finite"),
        (np.zeros(3), np.array([1.0, 0, 0, np.inf]), "non-finite"),
        (np.zeros(3), np.array([2.0, 0, 0, 0]), "unit quaternions"),
        (np.zeros(3), np.array([0.0, 0, 0, 0]), "unit quaternions"),
        (np.zeros((1, 1, 3)), np.zeros((1, 1, 4)), "expected shape"),
        ("abc", np.array([1.0, 0, 0, 0]), "numeric array"),
    ],
)
def test_predict_bad_input(fitted, pos, quat, match):
    with pytest.raises(ValueError, match=match):
        fitted.predict(pos, quat)


def test_fit_bad_demos(demos):
    p = NODEPolicy(**FAST)
    with pytest.raises(ValueError, match="at least one Demonstration"):
        p.fit([])
    with pytest.raises(ValueError, match=r"demos\[1\]: expected a Demonstration"):
        p.fit([demos[0], np.zeros((10, 7))])
    with pytest.raises(ValueError, match="share one position unit"):
        p.fit([demos[0], demos[1].to_unit("cm")])
    with pytest.raises(ValueError, match="share one frame"):
        p.fit([demos[0], demos[1].replace(frame="robot_base")])
    d = demos[0]
    t = d.t.copy()
    t[50:] += 0.5  # a pause in the time stamps
    with pytest.raises(ValueError, match=r"demos\[0\].*uniformly sampled.*resample"):
        p.fit([d.replace(t=t)])


def test_short_demos_shorten_the_window(demos):
    short = [resample(d, n_samples=8) for d in demos]
    with pytest.warns(UserWarning, match="window shortened from 20 to 8"):
        p = NODEPolicy(**{**FAST, "n_iter": 2}).fit(short)
    assert p.window_ == 8


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"hidden_sizes": ()}, "hidden_sizes: expected a non-empty tuple"),
        ({"hidden_sizes": 64}, "hidden_sizes: expected a non-empty tuple"),
        ({"hidden_sizes": (64, 0)}, "hidden_sizes: expected a non-empty tuple"),
        ({"activation": "gelu"}, 'Invalid activation "gelu". Must be one of'),
        ({"method": "rk45"}, 'Invalid method "rk45". Must be one of'),
        ({"window": 1}, "window: expected an int >= 2"),
        ({"batch_size": 0}, "batch_size: expected an int >= 1 or None"),
        ({"n_iter": -1}, "n_iter: expected an int >= 0"),
        ({"n_iter": 2.5}, "n_iter: expected an int >= 0"),
        ({"lr": 0.0}, "lr: expected a finite number > 0"),
        ({"rtol": float("nan")}, "rtol: expected a finite number > 0"),
        ({"ori_scale": "big"}, r'ori_scale: expected "auto" or a number in \[1e-06, 1e\+06\]'),
        ({"ori_scale": -1.0}, r'ori_scale: expected "auto" or a number in \[1e-06, 1e\+06\]'),
        ({"ori_scale": 1e300}, r"ori_scale: .* got 1e\+300"),
        ({"eval_every": 0}, "eval_every: expected an int >= 1"),
        ({"select": "minibatch"}, 'Invalid select "minibatch". Must be one of'),
        ({"max_time_s": 0}, "max_time_s: expected a number > 0 or None"),
        ({"n_threads": 0}, "n_threads: expected an int >= 1 or None"),
        ({"random_state": True}, "random_state: expected an int >= 0"),
        ({"random_state": -1}, "random_state: expected an int >= 0"),
        ({"time_input": 1e300}, "time_input: expected a bool, got 1e"),
        ({"progress": "yes"}, "progress: expected a bool, got 'yes'"),
    ],
)
def test_fit_bad_hyperparameters(demos, params, match):
    p = NODEPolicy(**{**FAST, **params})
    with pytest.raises(ValueError, match=match):
        p.fit(demos)
    assert not hasattr(p, "weights_")


# ---------------------------------------------------------------- training
def test_window_tiling_covers_every_sample():
    states = [np.zeros((n, 6), np.float32) for n in (20, 21, 57, 100)]
    data = WindowData(states, np.ones(4), [np.zeros(len(s)) for s in states], np.ones(4), 20)
    demo, start = data.tiling()
    for d, s in enumerate(states):
        covered = np.zeros(len(s), bool)
        for st in start[demo == d]:
            covered[st : st + 20] = True
        assert covered.all()
    all_demo, _ = data.starts()
    assert all_demo.shape[0] == sum(len(s) - 19 for s in states)


class _LinearField(torch.nn.Module):
    def __init__(self, a, time_input=False):
        super().__init__()
        self.a = a
        self.time_input = time_input

    def forward(self, x, tau=None):
        if self.time_input:
            return tau * torch.ones_like(x)
        return x @ self.a.T


@pytest.mark.parametrize("method", ["dopri5", "rk4"])
def test_windows_integrate_in_each_demos_own_time(method):
    """Windows of demos with different sample periods, solved in one call, match the exact
    solution ``expm(A h k) x0`` of the linear ODE at each window's own sample times."""
    from scipy.linalg import expm

    from baselines._node_torch import _integrate

    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6)) - 2 * np.eye(6)
    x0 = rng.normal(size=(3, 6))
    h = np.array([[0.01], [0.05], [0.2]])
    t = torch.from_numpy
    pred = _integrate(_LinearField(t(a)), t(x0), t(h), t(np.zeros((3, 1))), t(np.zeros((3, 1))),
                      20, method=method, rtol=1e-10, atol=1e-12, step_size=0.25)  # fmt: skip
    want = np.stack([[expm(a * hb[0] * k) @ xb for xb, hb in zip(x0, h, strict=True)]
                     for k in range(20)])  # fmt: skip
    tol = 1e-9 if method == "dopri5" else 1e-5  # rk4: fixed steps of a quarter sample
    np.testing.assert_allclose(pred.numpy(), want, rtol=tol, atol=tol)
    # With time input, tau advances by `rate` per sample from each window's tau0:
    # dx/ds = h (tau0 + rate s)  =>  x(s) = x0 + h (tau0 s + rate s^2 / 2).
    tau0, rate = np.array([[0.0], [1.0], [3.0]]), np.array([[0.1], [0.5], [0.01]])
    pred = _integrate(_LinearField(None, True), t(x0), t(h), t(tau0), t(rate), 20,
                      method=method, rtol=1e-10, atol=1e-12, step_size=0.25)  # fmt: skip
    s = np.arange(20.0)[:, None, None]
    np.testing.assert_allclose(pred.numpy(), x0 + h * (tau0 * s + rate * s**2 / 2), atol=1e-9)


def test_short_training_reduces_the_loss_on_a_real_task(demos):
    p = NODEPolicy(**{**FAST, "n_iter": 60, "eval_every": 20}).fit(demos)
    assert p.best_loss_ < 0.5 * p.eval_losses_[0]
    assert p.best_iter_ > 0
    # The kept weights are the best ones, and they are those predict uses.
    assert p.best_loss_ == p.eval_losses_.min()


def test_demos_selection_loss_is_the_state_dtw_of_euler_rollouts(demos, fitted):
    """Recompute the kept weights' loss independently: explicit Euler in state space with the
    numpy field, one step per sample period, from each demo's first state; DTW in 6-D."""
    from baselines._node_state import state_from_pose

    assert fitted.select == "demos"
    dists = []
    for d in demos:
        target = state_from_pose(d.pos, d.quat, **fitted._norm())
        x = np.empty_like(target)
        x[0] = target[0].astype(np.float32)
        for k in range(d.n_samples - 1):
            x[k + 1] = x[k] + d.dt[k] * fitted._state_velocity(x[k : k + 1], None)[0]
        dists.append(dtw_distance(target, x))
    np.testing.assert_allclose(np.mean(dists), fitted.best_loss_, rtol=1e-3)


def test_windows_selection_rule(demos, fitted):
    p = NODEPolicy(**{**FAST, "select": "windows"}).fit(demos)
    # Same training (same seed), another selection loss.
    np.testing.assert_array_equal(p.loss_curve_, fitted.loss_curve_)
    assert not np.array_equal(p.eval_losses_, fitted.eval_losses_)
    assert p.best_loss_ == p.eval_losses_.min()


def test_overflowing_selection_loss_is_inf_and_never_kept():
    from baselines._node_torch import _finite_or_inf

    assert _finite_or_inf(torch.tensor(float("nan"))) == float("inf")
    assert _finite_or_inf(torch.tensor(float("inf"))) == float("inf")
    assert _finite_or_inf(torch.tensor(2.5)) == 2.5


def test_demo_without_motion_is_refused(demos):
    d = demos[0]
    still = Demonstration(t=d.t, pos=np.tile(d.pos[0], (d.n_samples, 1)),
                          quat=np.tile(d.quat[0], (d.n_samples, 1)), pos_unit="cm",
                          frame=d.frame)  # fmt: skip
    with pytest.raises(ValueError, match=r"demos\[0\].*does not move in the learned position"):
        NODEPolicy(**{**FAST, "n_iter": 3}).fit([still])


def test_demo_with_little_motion_is_handled(demos):
    d = demos[0]
    # 0.05 cm along x and no rotation: every scale is at its floor
    creep = np.linspace(0.0, 0.05, d.n_samples)[:, None] * np.array([[1.0, 0.0, 0.0]])
    still = Demonstration(t=d.t, pos=d.pos[0] + creep,
                          quat=np.tile(d.quat[0], (d.n_samples, 1)), pos_unit="cm",
                          frame=d.frame)  # fmt: skip
    p = NODEPolicy(**{**FAST, "n_iter": 3}).fit([still])
    np.testing.assert_allclose(p.pos_scale_, 0.1)  # the 1 mm floor, in cm
    p_m = NODEPolicy(**{**FAST, "n_iter": 0}).fit([still.to_unit("m")])
    np.testing.assert_allclose(p_m.pos_scale_, 1e-3)  # the same floor, in m
    np.testing.assert_allclose(p.ori_std_, 0.01)  # the floor, in rad
    v, w = p.predict(d.pos[0], d.quat[0])
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(w))


def test_state_standardisation(demos, fitted):
    from baselines._node_state import state_from_pose

    x = np.concatenate([state_from_pose(d.pos, d.quat, **fitted._norm()) for d in demos])
    np.testing.assert_allclose(x[:, :3].mean(axis=0), 0.0, atol=1e-9)
    # Per axis the demos' standard deviation, floored at a tenth of the largest one (and 1 mm).
    # On these demos the lid's hinge axis (x) barely moves: floored; y and z are not.
    std = np.concatenate([d.pos for d in demos]).std(axis=0)
    assert std[0] < 0.1 * std.max() and std[0] > 1e-3 and np.all(std[1:] >= 0.1 * std.max())
    np.testing.assert_allclose(fitted.pos_scale_[1:], std[1:], rtol=1e-9)
    np.testing.assert_allclose(fitted.pos_scale_[0], 0.1 * std.max(), rtol=1e-9)
    np.testing.assert_allclose(x[:, 1:3].std(axis=0), 1.0, rtol=1e-9)
    np.testing.assert_allclose(x[:, 0].std(), std[0] / (0.1 * std.max()), rtol=1e-9)
    # Orientation: not centred (the goal orientation is 0), one scale for the three axes
    # (isotropic), mean square 1 per coordinate.
    np.testing.assert_array_equal(fitted.ori_mean_, 0.0)
    assert np.all(fitted.ori_std_ == fitted.ori_std_[0])
    np.testing.assert_allclose(np.mean(x[:, 3:] ** 2), 1.0, rtol=1e-9)
    authors = NODEPolicy(**{**FAST, "n_iter": 0, "ori_scale": 100.0}).fit(demos)
    np.testing.assert_array_equal(authors.ori_mean_, 0.0)
    np.testing.assert_allclose(authors.ori_std_, 0.01)
