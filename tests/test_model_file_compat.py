"""Model files written by the first release (file version 1) still load and predict the same.

``tests/data/model_v1_*.npz`` were written by the first release's ``save`` from
``synthetic_demos(n_demos=3, n_samples=60, seed=1)``; ``model_v1_predictions.npz`` holds the
states and the predictions the fitted models gave.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from baselines import NODEPolicy
from policies import LPVDS, SE3LPVDS, DecoupledSE3DS, QuaternionDS
from policies._persistence import LEARNED_ARRAYS
from se3ds_gym.model_file import load_model_file

DATA = Path(__file__).parent / "data"
CLASSES = [SE3LPVDS, LPVDS, QuaternionDS, DecoupledSE3DS, NODEPolicy]


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_version_1_files_load_and_predict_the_same(cls, tmp_path):
    ref = np.load(DATA / "model_v1_predictions.npz")
    model = cls.load(DATA / f"model_v1_{cls.__name__}.npz")
    lin, ang = model.predict(ref["pos"], ref["quat"])
    np.testing.assert_allclose(lin, ref[f"{cls.__name__}/lin_vel"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ang, ref[f"{cls.__name__}/ang_vel"], rtol=0, atol=1e-12)
    # and a re-save writes the same arrays and the same learned header entries (NODEPolicy's
    # file version 2 calls the hyperparameter seed random_state)
    resaved = model.save(tmp_path / "m.npz")
    again = load_model_file(resaved, kind=cls.__name__, versions=(1, 2))
    old = load_model_file(DATA / f"model_v1_{cls.__name__}.npz", kind=cls.__name__, versions=(1,))
    assert again[2] == (2 if cls is NODEPolicy else 1)
    if cls is NODEPolicy:
        params = dict(old[1]["params"])
        params["random_state"] = params.pop("seed")
        old = (old[0], {**old[1], "params": params}, old[2])
    assert sorted(again[0]) == sorted(old[0])
    for name, arr in old[0].items():
        np.testing.assert_array_equal(again[0][name], arr)
    meta_new, meta_old = again[1], old[1]
    if cls is not DecoupledSE3DS:
        meta_new, meta_old = {"m": meta_new}, {"m": meta_old}
    for part, m in meta_old.items():
        assert {k: v for k, v in meta_new[part].items() if k != "params"} == {
            k: v for k, v in m.items() if k != "params"
        }
        assert meta_new[part]["params"].items() >= m["params"].items()


@pytest.mark.parametrize("cls", [SE3LPVDS, LPVDS, QuaternionDS], ids=lambda c: c.__name__)
def test_the_state_table_is_the_file_layout(cls):
    arrays, _, _ = load_model_file(DATA / f"model_v1_{cls.__name__}.npz", kind=cls.__name__,
                                   versions=(1,))  # fmt: skip
    blocks = cls._blocks()
    assert set(arrays) == {s.name for s in LEARNED_ARRAYS if s.block in (None, *blocks)}
