import re
from pathlib import Path

import numpy as np
import pytest

import baselines
import policies
import se3ds_gym
from se3ds_gym.demonstration import check_demos
from se3ds_gym.validation import (
    check_array,
    check_is_fitted,
    check_pose_batch,
    check_quat_wxyz,
    real_array,
)


@pytest.mark.parametrize("mod", [se3ds_gym, policies, baselines])
def test_all_names_exist(mod):
    for name in mod.__all__:
        assert hasattr(mod, name), f"{mod.__name__}.{name} listed in __all__ but missing"


def test_check_array_messages():
    assert check_array([1, 2, 3], "x", (3,)).dtype == np.float64
    with pytest.raises(ValueError, match=r"x: expected shape \(3\), got \(4,\)"):
        check_array(np.zeros(4), "x", (3,))
    with pytest.raises(ValueError, match=r"x: expected shape \(\.\.\., 3\), got \(2, 4\)"):
        check_array(np.zeros((2, 4)), "x", (3,), allow_batch=True)
    with pytest.raises(ValueError, match="1 non-finite"):
        check_array([1.0, np.nan, 2.0], "x", (3,))
    with pytest.raises(ValueError, match="numeric array"):
        check_array(["a"], "x", (1,))


def test_check_quat():
    assert np.allclose(check_quat_wxyz([1.0005, 0, 0, 0]), [1, 0, 0, 0])
    with pytest.raises(ValueError, match=r"unit quaternions \(w, x, y, z\).*norm of 2"):
        check_quat_wxyz([2.0, 0, 0, 0])


def test_check_pose_batch():
    p, q, single = check_pose_batch(np.zeros(3), [1, 0, 0, 0])
    assert single and p.shape == (1, 3) and q.shape == (1, 4)
    p, q, single = check_pose_batch(np.zeros((5, 3)), np.tile([1.0, 0, 0, 0], (5, 1)))
    assert not single and p.shape == (5, 3)
    with pytest.raises(ValueError, match="batch sizes differ"):
        check_pose_batch(np.zeros((5, 3)), np.tile([1.0, 0, 0, 0], (4, 1)))
    with pytest.raises(ValueError, match=r"quat: expected shape \(N, 4\)"):
        check_pose_batch(np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"pos: expected shape \(3\)"):
        check_pose_batch(np.zeros(4), [1, 0, 0, 0])


def test_check_demos():
    with pytest.raises(ValueError, match="empty list"):
        check_demos([])
    with pytest.raises(ValueError, match=r"demos\[0\]: expected a Demonstration"):
        check_demos([np.zeros(3)])
    d = se3ds_gym.Demonstration(t=[0, 1], pos=np.zeros((2, 3)), quat=[[1, 0, 0, 0]] * 2)
    assert check_demos(d) == [d]
    with pytest.raises(ValueError, match=r"one position unit, got \['cm', 'm'\]"):
        check_demos([d, d.to_unit("cm")])


# ------------------------------------------------------------------ fitted-ness
def test_check_is_fitted():
    import sklearn.exceptions

    class Plain:
        pass

    class Loadable:
        @classmethod
        def load(cls, path):
            return cls()

    est = Plain()
    with pytest.raises(se3ds_gym.NotFittedError, match=r"^This Plain instance is not fitted yet; "
                       r"call fit\(demos\) first$"):  # fmt: skip
        check_is_fitted(est, ("a_", "b_"))
    est.a_ = 1
    with pytest.raises(sklearn.exceptions.NotFittedError, match="Plain"):
        check_is_fitted(est, ("a_", "b_"))
    est.b_ = None  # present, whatever its value
    check_is_fitted(est, ("a_", "b_"))
    with pytest.raises(se3ds_gym.NotFittedError, match=r"fit\(demos\) or Loadable\.load\(path\)"):
        check_is_fitted(Loadable(), ("a_",))


@pytest.mark.parametrize("cls", [policies.SE3LPVDS, policies.CLFSE3DS, policies.DecoupledSE3DS,
                                 baselines.NODEPolicy], ids=lambda c: c.__name__)  # fmt: skip
def test_every_estimator_checks_fitted_ness_through_the_shared_check(cls):
    est = cls()
    name = cls.__name__
    want = rf"^This {name} instance is not fitted yet; call fit\(demos\) or {name}\.load\(path\)"
    for call in (lambda: est.predict(np.zeros(3), [1.0, 0, 0, 0]), lambda: est.save("x.npz")):
        with pytest.raises(se3ds_gym.NotFittedError, match=want):
            call()


def test_the_shared_check_is_the_only_place_that_raises_not_fitted():
    root = Path(__file__).resolve().parents[1]
    raising = sorted(
        str(path.relative_to(root))
        for pkg in ("se3ds_gym", "policies", "baselines")
        for path in (root / pkg).rglob("*.py")
        if re.search(r"raise\s+[\w.]*NotFittedError\b", path.read_text())
    )
    assert raising == ["se3ds_gym/validation.py"], raising


# ------------------------------------------------------------------ not real numbers
NOT_REAL = [
    (np.array(["0.9"], dtype=object), "Python objects"),
    (np.array([0.9], dtype=object), "Python objects"),
    ([None, 1.0], "Python objects"),
    (np.array([b"0.9"]), "bytes"),
    (b"0.9", "bytes"),
    (bytearray(8), "bytes"),
    (np.array(["0.9"]), "strings"),
    (["0.9", 1.0], "strings"),
    (np.array([True]), "booleans"),
    (np.array([1j]), "complex numbers"),
    (np.array(["2020-01-01"], dtype="datetime64[D]"), "datetimes"),
    (np.zeros(1, dtype=[("a", "f8")]), "raw or structured records"),
]
NOT_REAL_IDS = [f"{type(x).__name__}-{what.split()[0]}-{i}" for i, (x, what) in enumerate(NOT_REAL)]


@pytest.mark.parametrize("x, what", NOT_REAL, ids=NOT_REAL_IDS)
def test_what_is_not_real_numbers_is_refused_by_the_checks(x, what):
    message = rf"^x: expected a numeric array of real numbers, got {re.escape(what)}"
    with pytest.raises(ValueError, match=message):
        check_array(x, "x", (None,))
    with pytest.raises(ValueError, match=message):
        real_array(x, "x")


def _obj(a) -> np.ndarray:
    """``a`` as an object array of numeric strings: what numpy would parse as float64."""
    return np.array([str(v) for v in np.ravel(a)], dtype=object).reshape(np.shape(a))


Q = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
P = np.array([[0.1, 0.2, 0.3], [0.2, 0.1, 0.0]])
BOUNDARIES = {
    "quat_multiply": lambda: se3ds_gym.quat_multiply(_obj(Q), Q),
    "quat_normalize": lambda: se3ds_gym.quat_normalize(_obj(Q)),
    "rotvec_from_quat": lambda: se3ds_gym.rotvec_from_quat(_obj(Q)),
    "matrix_from_quat": lambda: se3ds_gym.matrix_from_quat(_obj(Q)),
    "s3_log": lambda: se3ds_gym.s3_log(Q[0], _obj(Q)),
    "s3_distance": lambda: se3ds_gym.s3_distance(_obj(Q), Q),
    "integrate_pose": lambda: se3ds_gym.integrate_pose(P, Q, _obj(P), P, 0.1),
    "angular_velocity_world": lambda: se3ds_gym.angular_velocity_world(Q, _obj(Q), 0.1),
    "dtw_distance": lambda: se3ds_gym.dtw_distance(P, _obj(P)),
    "quat_error": lambda: se3ds_gym.quat_error(Q, _obj(Q)),
    "final_pos_error": lambda: se3ds_gym.final_pos_error(P, _obj(P[0])),
    "time_to_converge": lambda: se3ds_gym.time_to_converge(
        _obj([0.0, 0.1]), P, Q, P[0], Q[0], pos_tol=0.1, quat_tol=0.1
    ),
    "Demonstration": lambda: se3ds_gym.Demonstration(t=[0.0, 0.1], pos=_obj(P), quat=Q),
    "check_pose_batch": lambda: check_pose_batch(P, _obj(Q)),
}


@pytest.mark.parametrize("name", sorted(BOUNDARIES))
def test_object_arrays_are_refused_at_the_public_functions(name):
    with pytest.raises(ValueError, match="expected a numeric array of real numbers, got Python"):
        BOUNDARIES[name]()


def test_object_arrays_are_refused_by_the_rollout():
    class Still:
        def predict(self, pos, quat):
            return np.zeros_like(pos), np.zeros_like(pos)

    with pytest.raises(ValueError, match=r"pos0: expected a numeric array of real numbers"):
        se3ds_gym.rollout(Still(), _obj(P), Q, dt=0.1, n_steps=3)
    with pytest.raises(ValueError, match=r"dt must be a finite number > 0, got '0.1'"):
        se3ds_gym.rollout(Still(), P, Q, dt="0.1", n_steps=3)
    push = se3ds_gym.Displacement(np.array([1, 1]), _obj(P), Q)
    with pytest.raises(ValueError, match=r"displacement.pos: expected a numeric array of real"):
        se3ds_gym.rollout(Still(), P, Q, dt=0.1, n_steps=3, displacement=push)
    push = se3ds_gym.Displacement(_obj([1, 1]), P, Q)
    with pytest.raises(ValueError, match=r"displacement.step: expected 2 integers, got object"):
        se3ds_gym.rollout(Still(), P, Q, dt=0.1, n_steps=3, displacement=push)


@pytest.mark.parametrize("name", ["SE3LPVDS", "QuaternionDS", "DecoupledSE3DS", "NODEPolicy"])
def test_object_arrays_are_refused_by_predict(model_files, name):
    from model_kinds import KINDS

    model = KINDS[name].cls.load(model_files[name])
    for pos, quat, what in [(_obj(P), Q, "pos"), (P, _obj(Q), "quat"),
                            (_obj(P[0]), Q[0], "pos")]:  # fmt: skip
        with pytest.raises(ValueError, match=rf"^{what}: expected a numeric array of real"):
            model.predict(pos, quat)
    timed = KINDS["NODEPolicy-time"].cls.load(model_files["NODEPolicy-time"])
    with pytest.raises(ValueError, match=r"^t: expected a numeric array of real numbers, got Py"):
        timed.predict(P, Q, t=_obj([0.0, 1.0]))
