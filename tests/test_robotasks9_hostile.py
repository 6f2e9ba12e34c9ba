"""RoboTasks9 task files from an untrusted source: the .npy header is checked before the data is
read, and every bad file is a DataFormatError naming it."""

from __future__ import annotations

import io

import numpy as np
import pytest
from memory_probe import peak_mib

from se3ds_gym import DataFormatError, load_robotasks9


def _task(n_demos=2, n_samples=30):
    t = np.linspace(0.0, 1.0, n_samples)
    pos = np.stack([10 * t, 5 * t, np.zeros_like(t)], axis=1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n_samples, 1))
    return np.stack([np.concatenate([pos + i, quat], axis=1) for i in range(n_demos)])


def _header_only(path, shape, descr="<f8", data=b""):
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": descr, "fortran_order": False, "shape": shape}
    )
    path.write_bytes(buf.getvalue() + data)
    return path


def test_valid_file_loads(tmp_path):
    np.save(tmp_path / "toy.npy", _task())
    demos = load_robotasks9(tmp_path / "toy.npy")
    assert len(demos) == 2 and demos[1].pos[0, 0] == pytest.approx(1.0)


def test_empty_file(tmp_path):
    (tmp_path / "empty.npy").write_bytes(b"")
    with pytest.raises(DataFormatError, match=r"empty\.npy: not a plain numeric \.npy array"):
        load_robotasks9(tmp_path / "empty.npy")


def test_folder_named_like_a_task(tmp_path):
    (tmp_path / "x.npy").mkdir()
    np.save(tmp_path / "toy.npy", _task())
    with pytest.raises(DataFormatError, match=r"x\.npy: is a folder, not a <task>\.npy"):
        load_robotasks9(tmp_path, "x")


@pytest.mark.parametrize("rate", [float("inf"), float("nan"), "100", True, 0.0, -5.0])
def test_sample_rate_must_be_a_finite_positive_number(tmp_path, rate):
    np.save(tmp_path / "toy.npy", _task())
    with pytest.raises(ValueError, match=r"sample_rate_hz: expected a finite number > 0"):
        load_robotasks9(tmp_path / "toy.npy", sample_rate_hz=rate)


@pytest.mark.parametrize("shape", [(10**11, 1000, 7), (1, 4_000_000, 7)])
def test_declared_huge_shape_is_refused_before_reading(tmp_path, shape):
    path = _header_only(tmp_path / "bomb.npy", shape, data=bytes(15_000))

    def load():
        with pytest.raises(DataFormatError, match=r"bomb\.npy: declares shape"):
            load_robotasks9(path)

    assert peak_mib(load) < 16


def test_truncated_data_is_refused(tmp_path):
    path = _header_only(tmp_path / "short.npy", (2, 30, 7), data=bytes(100))
    with pytest.raises(DataFormatError, match=r"short\.npy: declares shape \(2, 30, 7\) \(3360"):
        load_robotasks9(path)


@pytest.mark.parametrize(
    "arr, message",
    [
        (_task().astype(np.complex128), r"expected a float or integer dtype, got complex128"),
        (np.zeros((2, 30), dtype=[("a", "f8", 7)]), r"expected a float or integer dtype"),
        (np.zeros((0, 30, 7)), r"holds no demonstrations"),
    ],
    ids=["complex", "structured", "no-demos"],
)
def test_wrong_dtype_or_shape(tmp_path, arr, message):
    np.save(tmp_path / "toy.npy", arr)
    with pytest.raises(DataFormatError, match=r"toy\.npy: .*" + message):
        load_robotasks9(tmp_path / "toy.npy")


def test_bad_samples_name_the_file(tmp_path):
    arr = _task()
    arr[1, 5, 0] = np.nan
    np.save(tmp_path / "toy.npy", arr)
    with pytest.raises(DataFormatError, match=r"toy\.npy: Demonstration 'toy/1'.*non-finite"):
        load_robotasks9(tmp_path / "toy.npy")
