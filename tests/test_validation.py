import numpy as np
import pytest

import baselines
import policies
import se3ds_gym
from se3ds_gym.validation import check_array, check_demos, check_pose_batch, check_quat_wxyz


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
