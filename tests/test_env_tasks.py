"""The success rules of BookShelving and PlateMoving, checked on placed objects (not only
through the expert): upright / flat means the right side up, in the slot / on the target
means inside the stated bounds."""

import numpy as np
import pytest

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs._scene import TABLE_TOP_Z

pytestmark = pytest.mark.sim

_UPSIDE_DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # half-turn about x
_LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _place_and_settle(env, body_id, pos, quat, n_steps=4):
    env.unwrapped.set_free_body_pose(body_id, pos, quat)
    for _ in range(n_steps):
        obs, _, terminated, _, info = env.step(np.zeros(6))
    return obs, terminated, info


def _book_slot(pos_offset=(0.0, 0.0, 0.0)):
    from se3ds_gym.envs import book_shelving as bs

    centre = np.array([bs._SHELF_X, bs._SLOT_Y, bs._FLOOR_Z + bs._BOOK_HALF[2] + 0.001])
    return centre + np.asarray(pos_offset)


@pytest.mark.parametrize(
    ("offset", "quat", "in_slot", "success"),
    [
        ((0.0, 0.0, 0.0), _LEVEL, True, True),
        ((0.025, 0.0, 0.0), _LEVEL, True, True),  # 2.5 cm along the slot: footprint inside
        ((0.0, 0.0, 0.0), _UPSIDE_DOWN, True, False),  # standing, spine down
        ((0.0, 0.0, 0.05), _LEVEL, False, False),  # held 5 cm up: centre above the dividers
    ],
)
def test_book_success_rule(book_env, offset, quat, in_slot, success):
    u = book_env.unwrapped
    book_env.reset(seed=0)
    u.release_held_body()
    _, terminated, info = _place_and_settle(book_env, u._book_id, _book_slot(offset), quat, 1)
    assert info["in_slot"] is in_slot
    assert info["is_success"] is success and terminated is success
    assert info["upright_deg"] == pytest.approx(0.0 if quat is _LEVEL else 180.0, abs=2.0)


def test_book_outside_the_slot_along_x_fails(book_env):
    u = book_env.unwrapped
    book_env.reset(seed=0)
    u.release_held_body()
    # 4 cm along the slot: the book's end sticks out past the dividers (3 cm allowed).
    _, _, info = _place_and_settle(book_env, u._book_id, _book_slot((0.04, 0, 0)), _LEVEL, 1)
    assert not info["in_slot"] and not info["is_success"]


def _plate_on_table(dx=0.0):
    from se3ds_gym.envs import plate_moving as pm

    centre = np.array([*pm._TARGET_XY, TABLE_TOP_Z + pm._FLOOR_HALF_THICK + 0.0005])
    return centre + np.array([dx, 0.0, 0.0])


@pytest.mark.parametrize(
    ("dx", "quat", "success"),
    [
        (0.0, _LEVEL, True),
        (0.025, _LEVEL, True),
        (0.035, _LEVEL, False),  # 3.5 cm from the mark
    ],
)
def test_plate_success_rule(plate_env, dx, quat, success):
    u = plate_env.unwrapped
    plate_env.reset(seed=0)
    u._release()
    _, terminated, info = _place_and_settle(plate_env, u._plate_id, _plate_on_table(dx), quat)
    assert info["released"] and info["on_table"]
    assert info["is_success"] is success and terminated is success
    assert info["target_dist_m"] == pytest.approx(abs(dx), abs=0.005)


def test_plate_upside_down_is_no_success(plate_env):
    u = plate_env.unwrapped
    plate_env.reset(seed=0)
    u._release()
    from se3ds_gym.envs import plate_moving as pm

    rim_down = _plate_on_table() + np.array([0.0, 0.0, pm._RIM_H])  # resting on its rim
    _, _, info = _place_and_settle(plate_env, u._plate_id, rim_down, _UPSIDE_DOWN)
    assert info["tilt_deg"] == pytest.approx(180.0, abs=2.0)
    assert info["on_table"] and not info["is_success"]
