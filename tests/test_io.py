"""RoboTasks9 loader, HDF5 demo datasets and model files."""

import h5py
import numpy as np
import pytest
from conftest import SHARED_TASKS

from se3ds_gym import (
    DataFormatError,
    Demonstration,
    ModelFileError,
    load_demos_hdf5,
    load_robotasks9,
    robotasks9_tasks,
    save_demos_hdf5,
)
from se3ds_gym.model_file import load_model_file, save_model_file


def test_openbox_as_documented(robotasks9_dir):
    demos = load_robotasks9(robotasks9_dir, "openbox")
    assert len(demos) == 9
    for d in demos:
        assert d.n_samples == 1000 and d.pos_unit == "cm" and d.frame == "robot_base"
        assert np.allclose(np.linalg.norm(d.quat, axis=1), 1.0)
        assert np.allclose(d.t, np.arange(1000) / 100.0)  # default time base: 100 Hz
        assert d.corrections == ()
    raw = np.load(robotasks9_dir / "openbox.npy")
    assert np.array_equal(demos[3].pos, raw[3, :, :3])
    assert np.array_equal(demos[3].quat, raw[3, :, 3:])


def test_time_base_parameter(robotasks9_dir):
    d = load_robotasks9(robotasks9_dir, "pouring", sample_rate_hz=60.0)[0]
    assert d.duration == pytest.approx(999 / 60.0)


def test_all_tasks_in_benchmark_order(robotasks9_dir):
    all_demos = load_robotasks9(robotasks9_dir)
    assert list(all_demos) == list(SHARED_TASKS)
    assert robotasks9_tasks(robotasks9_dir) == list(SHARED_TASKS)
    one = load_robotasks9(robotasks9_dir / "pouring.npy")
    assert np.array_equal(one[0].pos, all_demos["pouring"][0].pos)


def test_missing_task_lists_tasks(robotasks9_dir):
    with pytest.raises(FileNotFoundError, match=r"tasks there: .*openbox"):
        load_robotasks9(robotasks9_dir, "scoop")


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_robotasks9(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no RoboTasks9"):
        load_robotasks9(tmp_path)
    np.save(tmp_path / "bad.npy", np.zeros((9, 1000, 6)))
    with pytest.raises(
        DataFormatError,
        match=r"expected shape \(n_demos, n_samples >= 2, 7\).*"
        r"got \(9, 1000, 6\)",
    ):
        load_robotasks9(tmp_path, "bad")
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object))
    with pytest.raises(DataFormatError, match="not a plain numeric"):
        load_robotasks9(tmp_path / "obj.npy")


def _demos(rng, n_demos=3):
    out = []
    for i in range(n_demos):
        n = 20 + i
        q = rng.normal(size=(1, 4))
        q = np.repeat(q / np.linalg.norm(q), n, 0)
        out.append(
            Demonstration(
                t=np.arange(n) * 0.05,
                pos=rng.normal(size=(n, 3)),
                quat=q,
                twist=rng.normal(size=(n, 6)),
                name=f"d{i}",
                success=bool(i % 2),
            )
        )
    return out


def test_hdf5_round_trip(tmp_path, rng):
    demos = _demos(rng)
    extra = [{"lid_angle": np.arange(d.n_samples, dtype=float)} for d in demos]
    path = save_demos_hdf5(
        tmp_path / "x.hdf5",
        demos,
        extra_obs=extra,
        env_id="ns/Env-v0",
        env_args={"control_freq": 20},
    )
    back, ex = load_demos_hdf5(path, with_extra_obs=True)
    assert len(back) == 3
    for a, b, e in zip(demos, back, ex, strict=True):
        for f in ("t", "pos", "quat", "twist"):
            assert np.array_equal(getattr(a, f), getattr(b, f))
        assert (a.name, a.success, a.pos_unit, a.frame) == (b.name, b.success, b.pos_unit, b.frame)
        assert np.array_equal(e["lid_angle"], np.arange(a.n_samples))
    with h5py.File(path) as f:
        assert f["data"].attrs["quat_order"] == "wxyz"
        assert f["data"].attrs["total"] == sum(d.n_samples for d in demos)
        assert f["data"].attrs["env_id"] == "ns/Env-v0"


def test_hdf5_xyzw_declared_is_converted(tmp_path, rng):
    demos = _demos(rng, 1)
    path = save_demos_hdf5(tmp_path / "x.hdf5", demos)
    with h5py.File(path, "r+") as f:
        f["data"].attrs["quat_order"] = "xyzw"
        q = f["data/demo_0/obs/eef_quat"][()]
        f["data/demo_0/obs/eef_quat"][...] = q[:, [1, 2, 3, 0]]
    assert np.allclose(load_demos_hdf5(path)[0].quat, demos[0].quat)


def test_hdf5_bad_files(tmp_path, rng):
    with pytest.raises(FileNotFoundError):
        load_demos_hdf5(tmp_path / "missing.hdf5")
    (tmp_path / "text.hdf5").write_text("not hdf5")
    with pytest.raises(DataFormatError, match="not a readable HDF5"):
        load_demos_hdf5(tmp_path / "text.hdf5")
    with h5py.File(tmp_path / "foreign.hdf5", "w") as f:
        f.create_group("data")
    with pytest.raises(DataFormatError, match="format"):
        load_demos_hdf5(tmp_path / "foreign.hdf5")
    path = save_demos_hdf5(tmp_path / "v.hdf5", _demos(rng, 1))
    with h5py.File(path, "r+") as f:
        f["data"].attrs["format_version"] = 99
    with pytest.raises(DataFormatError, match="format_version 99"):
        load_demos_hdf5(path)
    path = save_demos_hdf5(tmp_path / "s.hdf5", _demos(rng, 1))
    with h5py.File(path, "r+") as f:
        del f["data/demo_0/obs/eef_pos"]
        f["data/demo_0/obs"].create_dataset("eef_pos", data=np.zeros((20, 2)))
    with pytest.raises(DataFormatError, match=r"demo_0.*pos: expected shape \(20, 3\)"):
        load_demos_hdf5(path)


def test_hdf5_rejects_mixed_units(tmp_path, rng):
    a, b = _demos(rng, 2)
    with pytest.raises(ValueError, match="one position unit"):
        save_demos_hdf5(tmp_path / "x.hdf5", [a, b.to_unit("cm")])


def test_model_file_round_trip_and_errors(tmp_path):
    arrays = {"A": np.arange(6.0).reshape(2, 3), "k": np.array([3])}
    path = save_model_file(tmp_path / "m", kind="Toy", version=1, arrays=arrays, meta={"x": 1})
    assert path.suffix == ".npz"
    got, meta, version = load_model_file(path, kind="Toy", versions=(1,))
    assert meta == {"x": 1} and version == 1
    assert np.array_equal(got["A"], arrays["A"])
    with pytest.raises(ModelFileError, match="holds a 'Toy' model, expected 'Other'"):
        load_model_file(path, kind="Other", versions=(1,))
    with pytest.raises(ModelFileError, match=r"version 1 is not supported \(supported: \[2\]\)"):
        load_model_file(path, kind="Toy", versions=(2,))
    with pytest.raises(ModelFileError, match=r"m\.npz: the first Toy; refit it$"):
        load_model_file(path, kind="Toy", versions=(2,), retired={1: "the first Toy; refit it"})
    assert load_model_file(path, kind="Toy", versions=(1,), retired={0: "no"})[2] == 1
    bad = tmp_path / "bad.npz"
    bad.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="not a readable model file"):
        load_model_file(bad, kind="Toy", versions=(1,))
    np.savez(tmp_path / "plain.npz", a=np.zeros(2))
    with pytest.raises(ModelFileError, match="no __header__"):
        load_model_file(tmp_path / "plain.npz", kind="Toy", versions=(1,))
    with pytest.raises(TypeError, match="non-numeric"):
        save_model_file(
            tmp_path / "o", kind="Toy", version=1, arrays={"o": np.array([None])}, meta={}
        )
