"""HDF5 demo files from an untrusted source: nothing outside the file is read, declared sizes
are checked before reading, and every malformed layout is a DataFormatError naming the file."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from memory_probe import peak_mib

from se3ds_gym import DataFormatError, Demonstration, load_demos_hdf5, save_demos_hdf5

N = 20


def _valid(tmp_path, name="demos.hdf5", n_demos=2):
    q = np.array([1.0, 0.0, 0.0, 0.0])
    demos = [
        Demonstration(
            t=np.arange(N) * 0.05,
            pos=np.linspace([0.0, 0.0, 0.0], [0.1, 0.2, 0.3], N) + i,
            quat=np.repeat(q[None], N, 0),
            twist=np.zeros((N, 6)),
            name=f"d{i}",
            success=True,
        )
        for i in range(n_demos)
    ]
    return save_demos_hdf5(tmp_path / name, demos)


def _secret(tmp_path) -> tuple:
    """A local file a crafted demo file must not be able to read."""
    secret = np.arange(N * 3, dtype=np.float64)
    path = tmp_path / "secret.bin"
    path.write_bytes(secret.tobytes())
    return path, secret


# ---------------------------------------------------------------------------- outside the file
def test_external_raw_storage_is_refused(tmp_path):
    secret_path, secret = _secret(tmp_path)
    path = _valid(tmp_path)
    with h5py.File(path, "r+") as f:
        obs = f["data/demo_0/obs"]
        del obs["eef_pos"]
        obs.create_dataset(
            "eef_pos", shape=(N, 3), dtype="f8", external=[(str(secret_path), 0, secret.nbytes)]
        )
        assert np.array_equal(obs["eef_pos"][()].ravel(), secret)  # HDF5 would read it
    with pytest.raises(DataFormatError, match=r"demos\.hdf5.*eef_pos.*external file.*secret"):
        load_demos_hdf5(path)


def test_external_link_is_refused(tmp_path):
    other = tmp_path / "other.hdf5"
    with h5py.File(other, "w") as f:
        f.create_dataset("pos", data=np.full((N, 3), 7.0))
    path = _valid(tmp_path)
    with h5py.File(path, "r+") as f:
        obs = f["data/demo_0/obs"]
        del obs["eef_pos"]
        obs["eef_pos"] = h5py.ExternalLink(str(other), "/pos")
    with pytest.raises(DataFormatError, match=r"eef_pos is a ExternalLink.*other\.hdf5.*refused"):
        load_demos_hdf5(path)


def test_external_link_to_the_data_group_is_refused(tmp_path):
    real = _valid(tmp_path, "real.hdf5")
    path = tmp_path / "wrapper.hdf5"
    with h5py.File(path, "w") as f:
        f["data"] = h5py.ExternalLink(str(real), "/data")
    with pytest.raises(DataFormatError, match=r"wrapper\.hdf5: /data is a ExternalLink"):
        load_demos_hdf5(path)


def test_soft_link_is_refused(tmp_path):
    path = _valid(tmp_path)
    with h5py.File(path, "r+") as f:
        f.create_dataset("hidden/pos", data=np.full((N, 3), 3.0))
        obs = f["data/demo_0/obs"]
        del obs["eef_pos"]
        obs["eef_pos"] = h5py.SoftLink("/hidden/pos")
    with pytest.raises(DataFormatError, match=r"eef_pos is a SoftLink to '/hidden/pos'"):
        load_demos_hdf5(path)


def test_soft_link_loop_is_refused(tmp_path):
    path = _valid(tmp_path)
    with h5py.File(path, "r+") as f:
        f["data/demo_2"] = h5py.SoftLink("/data/demo_3")
        f["data/demo_3"] = h5py.SoftLink("/data/demo_2")
    with pytest.raises(DataFormatError, match=r"/data/demo_2 is a SoftLink"):
        load_demos_hdf5(path)


def test_virtual_dataset_is_refused(tmp_path):
    other = tmp_path / "source.hdf5"
    with h5py.File(other, "w") as f:
        f.create_dataset("pos", data=np.full((N, 3), 5.0))
    path = _valid(tmp_path)
    layout = h5py.VirtualLayout(shape=(N, 3), dtype="f8")
    layout[:] = h5py.VirtualSource(str(other), "pos", shape=(N, 3))
    with h5py.File(path, "r+") as f:
        obs = f["data/demo_0/obs"]
        del obs["eef_pos"]
        obs.create_virtual_dataset("eef_pos", layout)
    with pytest.raises(DataFormatError, match=r"eef_pos is a virtual dataset"):
        load_demos_hdf5(path)


# ---------------------------------------------------------------------------- size bombs
@pytest.mark.parametrize("n", [int(1e11), int(3e7)])
def test_declared_huge_dataset_is_refused_before_reading(tmp_path, n):
    path = _valid(tmp_path)
    with h5py.File(path, "r+") as f:
        dg = f["data/demo_0"]
        del dg["t"]
        # Chunked and never written: a few kB on disk, n float64 declared.
        dg.create_dataset("t", shape=(n,), dtype="f8", chunks=(1024,))
    assert path.stat().st_size < 100_000

    def load():
        with pytest.raises(DataFormatError, match=rf"demo_0/t declares shape \({n},\)"):
            load_demos_hdf5(path)

    assert peak_mib(load) < 16


def test_declared_size_must_be_stored(tmp_path):
    path = _valid(tmp_path)
    with h5py.File(path, "r+") as f:
        dg = f["data/demo_0"]
        t = dg["t"][()]
        del dg["t"]
        ds = dg.create_dataset("t", shape=(N,), dtype="f8", chunks=(4,))
        ds[:4] = t[:4]  # the rest is never written: fill values
    with pytest.raises(DataFormatError, match=r"demo_0/t declares shape \(20,\).*but stores"):
        load_demos_hdf5(path)


def test_compressed_dataset_still_loads(tmp_path):
    path = _valid(tmp_path)
    with h5py.File(path, "r+") as f:
        obs = f["data/demo_0/obs"]
        pos = obs["eef_pos"][()]
        del obs["eef_pos"]
        obs.create_dataset("eef_pos", data=pos, compression="gzip")
    demos = load_demos_hdf5(path)
    assert np.array_equal(demos[0].pos, pos)


# ---------------------------------------------------------------------------- layout and types
def _edit(path, fn):
    with h5py.File(path, "r+") as f:
        fn(f)
    return path


def _replace(f, name, **kw):
    del f[name]
    if kw:
        f.create_dataset(name, **kw)
    else:
        f.create_group(name)


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda f: f["data"].create_dataset("demo_2", data=np.zeros(3)),
            r"/data/demo_2 must be a group, got a dataset",
        ),
        (lambda f: _replace(f, "data/demo_0/t"), r"/data/demo_0/t must be a dataset, got a group"),
        (
            lambda f: _replace(f, "data/demo_1/actions"),
            r"/data/demo_1/actions must be a dataset, got a group",
        ),
        (lambda f: _replace(f, "data/demo_0/obs", data=np.zeros(3)), r"obs must be a group"),
        (
            lambda f: f["data"].attrs.__setitem__("format_version", 1.5),
            r"format_version' must be an integer, got 1\.5",
        ),
        (
            lambda f: f["data"].attrs.__setitem__("format_version", "1"),
            r"format_version' must be an integer, got '1'",
        ),
        (
            lambda f: f["data"].attrs.__setitem__("format_version", np.array([1, 1])),
            r"format_version' must be a scalar",
        ),
        (
            lambda f: f["data/demo_0"].attrs.__setitem__("success", "maybe"),
            r"success' must be a boolean",
        ),
        (
            lambda f: f["data/demo_0"].attrs.__setitem__("num_samples", 7),
            r"num_samples is 7 but t has 20 samples",
        ),
        (
            lambda f: _replace(f, "data/demo_0/t", data=np.array([b"a"] * N)),
            r"demo_0/t must hold numbers",
        ),
    ],
    ids=[
        "demo-as-dataset",
        "t-as-group",
        "actions-as-group",
        "obs-as-dataset",
        "version-float",
        "version-string",
        "version-array",
        "success-word",
        "num-samples",
        "t-strings",
    ],
)
def test_malformed_layout_names_the_file(tmp_path, edit, message):
    path = _edit(_valid(tmp_path), edit)
    with pytest.raises(DataFormatError, match=r"demos\.hdf5: .*" + message):
        load_demos_hdf5(path)


def _copy_latest(src: h5py.Group, dst: h5py.Group) -> None:
    for key, val in src.attrs.items():
        dst.attrs[key] = val
    for name, obj in src.items():
        if isinstance(obj, h5py.Group):
            _copy_latest(obj, dst.create_group(name))
        else:
            dst.create_dataset(name, data=obj[()])


def test_huge_attribute_is_refused_before_reading(tmp_path):
    # Only the newest object headers store attributes above 64 kB (in dense storage).
    path = tmp_path / "latest.hdf5"
    with h5py.File(_valid(tmp_path), "r") as src, h5py.File(path, "w", libver="latest") as dst:
        _copy_latest(src["data"], dst.create_group("data"))
        dst["data"].attrs["pos_unit"] = np.zeros(1_000_000, np.uint8)
    assert load_demos_hdf5(tmp_path / "demos.hdf5")  # the copy's source is valid
    with pytest.raises(DataFormatError, match=r"latest\.hdf5: /data attribute 'pos_unit' stores"):
        load_demos_hdf5(path)


@pytest.mark.parametrize(
    "value, expected",
    [("False", False), ("false", False), ("True", True), (b"true", True), (0, False), (1, True)],
)
def test_success_attribute_is_parsed_not_truth_tested(tmp_path, value, expected):
    path = _edit(_valid(tmp_path), lambda f: f["data/demo_0"].attrs.__setitem__("success", value))
    assert load_demos_hdf5(path)[0].success is expected


def test_corrupt_bytes_are_a_data_format_error(tmp_path):
    path = _valid(tmp_path)
    raw = bytearray(path.read_bytes())
    # Overwrite everything after the superblock: object headers and B-trees are garbage.
    raw[96:] = bytes(len(raw) - 96)
    path.write_bytes(bytes(raw))
    with pytest.raises(DataFormatError, match=r"demos\.hdf5"):
        load_demos_hdf5(path)
