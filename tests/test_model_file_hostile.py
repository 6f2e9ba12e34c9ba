"""Model files from an untrusted source: sizes and members are checked before any array is read,
and every bad file is a ModelFileError naming the file and the member."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from memory_probe import peak_mib

from se3ds_gym import ModelFileError
from se3ds_gym.model_file import check_model_arrays, load_model_file, save_model_file

ARRAYS = {"A": np.arange(6.0).reshape(2, 3), "k": np.array([3])}


def _valid(tmp_path, name="m"):
    return save_model_file(tmp_path / name, kind="Toy", version=1, arrays=ARRAYS, meta={"x": 1})


def _npy(arr=None, *, header=None, data=b"") -> bytes:
    buf = io.BytesIO()
    if arr is not None:
        np.lib.format.write_array(buf, np.asarray(arr), allow_pickle=False)
        return buf.getvalue()
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue() + data


def _header() -> bytes:
    text = json.dumps({"format": "se3ds-gym-model", "kind": "Toy", "version": 1, "meta": {}})
    return _npy(np.frombuffer(text.encode(), dtype=np.uint8))


def _zip(path, members, compression=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression=compression) as zf:
        for name, raw in members:
            zf.writestr(name, raw)
    return path


def _load(path, **kw):
    return load_model_file(path, kind="Toy", versions=(1,), **kw)


def test_compressed_zero_member_is_refused_before_inflating(tmp_path):
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("__header__.npy", _header(), compress_type=zipfile.ZIP_STORED)
        n = 64 * 2**20 // 8
        with zf.open("A.npy", "w") as fp:
            fp.write(_npy(header={"descr": "<f8", "fortran_order": False, "shape": (n,)}))
            chunk = bytes(2**20)
            for _ in range(64):
                fp.write(chunk)
    assert path.stat().st_size < 2**20

    def load():
        with pytest.raises(ModelFileError, match=r"bomb\.npz: member 'A' is compressed"):
            _load(path)

    assert peak_mib(load) < 8


@pytest.mark.parametrize("shape", [(10**11,), (3 * 10**7,), (4, 10**9)])
def test_declared_huge_member_is_refused_before_reading(tmp_path, shape):
    raw = _npy(header={"descr": "<f8", "fortran_order": False, "shape": shape}, data=bytes(64))
    path = _zip(tmp_path / "huge.npz", [("__header__.npy", _header()), ("A.npy", raw)])

    def load():
        with pytest.raises(ModelFileError, match=r"huge\.npz: member 'A' declares shape"):
            _load(path)

    assert peak_mib(load) < 8


def test_member_shorter_than_declared_is_refused(tmp_path):
    raw = _npy(header={"descr": "<f8", "fortran_order": False, "shape": (100,)}, data=bytes(80))
    path = _zip(tmp_path / "short.npz", [("__header__.npy", _header()), ("A.npy", raw)])
    with pytest.raises(ModelFileError, match=r"member 'A' declares shape \(100,\).*stores 80"):
        _load(path)


def test_only_the_members_of_the_kind_are_accepted(tmp_path):
    path = _valid(tmp_path)
    got, _, _ = _load(path, members={"A", "k"})
    assert set(got) == {"A", "k"}
    with pytest.raises(ModelFileError, match=r"m\.npz: unexpected member 'k' for a Toy model file"):
        _load(path, members={"A"})
    import re

    assert set(_load(path, members=re.compile(r"A|k"))[0]) == {"A", "k"}
    with pytest.raises(ModelFileError, match="unexpected member 'A'"):
        _load(path, members=re.compile(r"k"))


def test_arrays_the_model_does_not_define_are_refused(tmp_path):
    got, _, _ = _load(_valid(tmp_path))
    with pytest.raises(ModelFileError, match=r"unexpected array\(s\) \['k'\]"):
        check_model_arrays("m.npz", got, {"A": (2, 3)})


def test_duplicate_member_is_refused(tmp_path):
    with pytest.warns(UserWarning, match="Duplicate name"):
        path = _zip(
            tmp_path / "dup.npz",
            [
                ("__header__.npy", _header()),
                ("A.npy", _npy(np.zeros(2))),
                ("A.npy", _npy(np.ones(3))),
            ],
        )
    with pytest.raises(ModelFileError, match=r"member 'A\.npy' appears twice"):
        _load(path)


@pytest.mark.parametrize(
    "members, message",
    [
        ([("__header__.npy", _header()), ("notes.txt", b"hello")], "'notes.txt' is not a .npy"),
        (
            [("__header__.npy", _header()), ("s.npy", _npy(np.array(["abc"])))],
            "member 's' has non-numeric dtype <U3",
        ),
        (
            [("__header__.npy", _header()), ("c.npy", _npy(np.zeros(2, complex)))],
            "member 'c' has non-numeric dtype complex128",
        ),
        ([("__header__.npy", b"\x93NUMPY\x01\x00garbage")], "'__header__' has a corrupt .npy"),
        (
            [("__header__.npy", _npy(np.frombuffer(b"[" * 200_000, np.uint8)))],
            "corrupt header",
        ),
        ([("__header__.npy", _npy(np.zeros((2, 2), np.uint8)))], "corrupt header.*1-D uint8"),
    ],
    ids=["not-npy", "strings", "complex", "bad-npy-header", "json-nesting", "header-2d"],
)
def test_malformed_members_name_the_member(tmp_path, members, message):
    path = _zip(tmp_path / "bad.npz", members)
    with pytest.raises(ModelFileError, match=r"bad\.npz: .*" + message):
        _load(path)


def test_load_finds_the_file_save_wrote(tmp_path):
    written = _valid(tmp_path, "model")
    assert written.name == "model.npz"
    got, meta, _ = _load(tmp_path / "model")
    assert meta == {"x": 1} and np.array_equal(got["A"], ARRAYS["A"])
    with pytest.raises(FileNotFoundError, match="model file not found"):
        _load(tmp_path / "other")


def test_plain_npy_is_not_a_model_file(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros(3))
    with pytest.raises(ModelFileError, match=r"a\.npy: not a readable model file"):
        _load(tmp_path / "a.npy")
