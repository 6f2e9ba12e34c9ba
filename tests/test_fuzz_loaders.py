"""Property test of every file loader: a mutated valid file either loads as a valid object or is
refused with one of the package's own errors, never another exception, and never costs more
than a bounded amount of memory.

Mutations: structural edits (shapes, dtypes, attributes, links, external storage, members and
header fields; for model files also extreme values in one element of any member and in any
existing header entry), then byte-level damage (truncation, byte flips). A model file that
loads must predict finite twists far beyond its demos; one that does not is refused with a
ModelFileError. The ``fuzz`` profile fixes the
number of examples and derandomizes them, so the test is the same on every run.
"""

from __future__ import annotations

import io
import json
import re
import shutil
import tracemalloc
import warnings
import zipfile

import h5py
import numpy as np
import pytest
from eval_doubles import synthetic_demos
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from model_kinds import KINDS, check_finite_everywhere, field_paths, kind_params, set_field

from se3ds_gym import (
    Demonstration,
    ModelFileError,
    SE3DSError,
    load_demos_hdf5,
    save_demos_hdf5,
)
from se3ds_gym.model_file import load_model_file

settings.register_profile(
    "fuzz",
    max_examples=100,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
FUZZ = settings.get_profile("fuzz")

#: Peak traced allocation allowed for one load, MiB (valid files here are a few kB).
MAX_PEAK_MIB = 32

# ------------------------------------------------------------------------------ generic
values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**40), 2**40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.sampled_from(["wxyz", "xyzw", "m", "cm", "world", "False", "se3ds-gym-demos", "1"]),
    st.binary(max_size=8),
)
dims = st.one_of(st.integers(0, 40), st.sampled_from([2**31, 10**11]))
shapes = st.lists(dims, min_size=0, max_size=3).map(tuple)
dtypes = st.sampled_from(["f8", "f4", "i8", "u1", "?", "c16", "S4"])


def _small(shape) -> bool:
    """Whether an array of ``shape`` is small enough to write for real."""
    return max(shape, default=0) <= 10_000 and np.prod(shape, dtype=float) <= 10_000


@st.composite
def byte_damage(draw):
    """A function damaging a byte string: truncation and / or byte flips."""
    truncate = draw(st.one_of(st.none(), st.floats(0.0, 1.0)))
    flips = draw(st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=6))

    def damage(raw: bytes) -> bytes:
        b = bytearray(raw)
        for where, xor in flips:
            i = min(int(where * len(b)), len(b) - 1)
            b[i] ^= xor
        if truncate is not None:
            b = b[: int(truncate * len(b))]
        return bytes(b)

    return damage


def _bounded(load):
    """Run ``load``; return its value or the package error; fail on anything else."""
    tracemalloc.start()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                out = load()
            except SE3DSError as exc:
                out = exc
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak < MAX_PEAK_MIB * 2**20, f"loading allocated {peak / 2**20:.0f} MiB"
    return out


# ------------------------------------------------------------------------------ demo files
DEMO_DATASETS = ["t", "obs/eef_pos", "obs/eef_quat", "actions"]
DEMO_ATTRS = {
    "data": ["format", "format_version", "quat_order", "pos_unit", "frame", "total"],
    "data/demo_0": ["num_samples", "name", "success"],
}


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_demos")
    demos = [x.replace(twist=np.zeros((x.n_samples, 6))) for x in synthetic_demos(2, 12)]
    path = save_demos_hdf5(d / "valid.hdf5", demos)
    (d / "secret.bin").write_bytes(np.arange(36.0).tobytes())
    with h5py.File(d / "other.hdf5", "w") as f:
        f.create_dataset("x", data=np.zeros((12, 3)))
    return path


@st.composite
def demo_edits(draw):
    demo = draw(st.sampled_from(["demo_0", "demo_1"]))
    kind = draw(st.sampled_from(["shape", "attr", "link", "delete", "external", "none"]))
    target = f"data/{demo}/{draw(st.sampled_from(DEMO_DATASETS))}"
    if kind == "shape":
        shape, dtype = draw(shapes), draw(dtypes)
        return kind, target, (shape, dtype, draw(st.booleans()))
    if kind == "attr":
        obj = draw(st.sampled_from(sorted(DEMO_ATTRS)))
        return kind, obj, (draw(st.sampled_from(DEMO_ATTRS[obj])), draw(values))
    if kind == "link":
        name = draw(st.sampled_from([target, f"data/{demo}", "data/demo_1/obs"]))
        to = draw(st.sampled_from(["soft-loop", "soft-data", "soft-missing", "external"]))
        return kind, name, to
    return kind, target, None


def _apply_demo_edit(path, edit, folder):
    kind, name, arg = edit
    with h5py.File(path, "r+") as f:
        if kind == "shape":
            shape, dtype, unwritten = arg
            del f[name]
            if unwritten and len(shape) > 0 and all(s > 0 for s in shape):
                # declared, never written: tiny on disk
                f.create_dataset(name, shape=shape, dtype=dtype, chunks=(1,) * len(shape))
            elif _small(shape):
                f.create_dataset(name, data=np.ones(shape, dtype=dtype))
        elif kind == "attr":
            key, val = arg
            if val is None:
                f[name].attrs.pop(key, None)
            else:
                f[name].attrs[key] = val
        elif kind == "link":
            del f[name]
            f[name] = {
                "soft-loop": h5py.SoftLink("/" + name),
                "soft-data": h5py.SoftLink("/data"),
                "soft-missing": h5py.SoftLink("/nowhere"),
                "external": h5py.ExternalLink(str(folder / "other.hdf5"), "/x"),
            }[arg]
        elif kind == "delete":
            del f[name]
        elif kind == "external" and isinstance(f.get(name), h5py.Dataset):
            shape = f[name].shape
            del f[name]
            n = int(np.prod(shape)) * 8
            f.create_dataset(
                name, shape=shape, dtype="f8", external=[(str(folder / "secret.bin"), 0, n)]
            )


@FUZZ
@given(edits=st.lists(demo_edits(), max_size=3), damage=byte_damage())
def test_mutated_demo_files(demo_file, edits, damage):
    work = demo_file.parent / "mutated.hdf5"
    shutil.copyfile(demo_file, work)
    for edit in edits:
        try:
            _apply_demo_edit(work, edit, demo_file.parent)
        except (OSError, ValueError, TypeError, KeyError, RuntimeError):
            pass  # h5py cannot write this edit: keep the file as it is
    work.write_bytes(damage(work.read_bytes()))
    out = _bounded(lambda: load_demos_hdf5(work))
    if not isinstance(out, SE3DSError):
        assert isinstance(out, list) and all(isinstance(d, Demonstration) for d in out)
        # never data from outside the file
        secret = np.arange(36.0)
        for d in out:
            assert not np.array_equal(d.pos.ravel()[:3], secret[:3]) or d.pos.size < 3


# ------------------------------------------------------------------------------ model files
# Every kind of model_kinds.KINDS, from the session's ``model_files`` (a small fitted model of
# each): a new kind is fuzzed by adding it there.


def _members(path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


#: The extreme values of the mutations: huge, tiny, signed zeros, non-finite, fractional counts.
extremes = st.sampled_from(
    [1e300, -1e300, 1e308, 5e-324, -5e-324, 0.0, -0.0, -1.0, 2.5, np.inf, -np.inf, np.nan, 10**20]
)


json_values = st.recursive(
    values.filter(lambda v: not isinstance(v, bytes)),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner),
    max_leaves=6,
)


@st.composite
def model_edits(draw, names, paths):
    kinds = ["array", "scale", "element", "delete", "add", "meta", "field", "declare",
             "compress", "header", "none"]  # fmt: skip
    kind = draw(st.sampled_from(kinds))
    name = draw(st.sampled_from(names))
    if kind == "declare":
        declared = st.lists(st.sampled_from([3, 10**6, 10**11]), min_size=1, max_size=3)
        return kind, name, tuple(draw(declared))
    if kind == "header":
        nested = st.integers(1, 50_000).map(lambda n: b"[" * n)
        return kind, name, draw(st.one_of(st.binary(max_size=64), nested))
    if kind == "array":
        return kind, name, (draw(shapes), draw(dtypes), draw(values))
    if kind == "scale":
        return kind, name, draw(st.sampled_from([-1.0, 0.0, 1e-300, 1e300, np.nan, 5.0]))
    if kind == "element":
        return kind, name, (draw(st.floats(0.0, 1.0)), draw(extremes))
    if kind == "meta":
        path = draw(st.lists(st.text(max_size=12), min_size=1, max_size=2))
        return kind, path, draw(json_values)
    if kind == "field":  # an existing header entry (nested ones included)
        return kind, draw(st.sampled_from(paths)), draw(st.one_of(extremes, json_values))
    return kind, name, None


class _Raw(bytes):
    """A member's bytes written as they are (not an array)."""


def _apply_model_edit(arrays, header, edit):
    kind, name, arg = edit
    if kind == "declare":
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            buf, {"descr": "<f8", "fortran_order": False, "shape": arg}
        )
        arrays[name] = _Raw(buf.getvalue() + bytes(64))
    elif kind == "compress":
        header["__compress__"] = True
    elif kind == "header":
        arrays["__header__"] = _Raw(arg)
    elif kind == "array":
        shape, dtype, fill = arg
        if _small(shape):
            try:
                arrays[name] = np.full(shape, fill, dtype=dtype)
            except (TypeError, ValueError, OverflowError):
                arrays[name] = np.zeros(shape, dtype=dtype)
    elif (
        kind == "scale"
        and isinstance(arrays.get(name), np.ndarray)
        and arrays[name].dtype.kind == "f"
    ):
        arrays[name] = arrays[name] * arg
    elif kind == "element" and isinstance(arrays.get(name), np.ndarray) and arrays[name].size:
        where, value = arg
        a = arrays[name].copy()
        flat = a.reshape(-1)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                flat[min(int(where * flat.size), flat.size - 1)] = value
            except (OverflowError, ValueError):
                return  # not representable in the member's dtype: keep the file
        arrays[name] = a
    elif kind == "field":
        try:
            header["meta"] = set_field(header, name, arg)["meta"]
        except (TypeError, KeyError, IndexError):
            pass  # an earlier edit replaced a container on the path: keep the header
    elif kind == "delete":
        arrays.pop(name, None)
    elif kind == "add":
        arrays[name + "_extra"] = np.zeros(3)
    elif kind == "meta":
        obj = header
        keys = ["meta", *name] if name[0] not in ("kind", "version", "format") else name
        for k in keys[:-1]:
            obj = obj.setdefault(k, {}) if isinstance(obj.get(k, {}), dict) else {}
        obj[keys[-1]] = arg


def _write_npz(path, arrays, header):
    compress = header.pop("__compress__", False)
    raw = json.dumps(header).encode()
    arrays = {"__header__": np.frombuffer(raw, dtype=np.uint8), **arrays}
    buf = io.BytesIO()
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=mode) as zf:
        for k, v in arrays.items():
            if isinstance(v, _Raw):
                zf.writestr(k + ".npy", bytes(v))
                continue
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(v), allow_pickle=False)
            zf.writestr(k + ".npy", member.getvalue())
    path.write_bytes(buf.getvalue())


@pytest.mark.parametrize("name", kind_params())
def test_mutated_model_files(model_files, name):
    kind = KINDS[name]
    valid = model_files[name]
    arrays0 = _members(valid)
    header0 = json.loads(arrays0.pop("__header__").tobytes())
    names = sorted(arrays0)
    paths = [("meta", *p) for p in field_paths(header0["meta"])]
    work = valid.parent / f"mutated_{name}.npz"
    rng = np.random.default_rng(0)
    # The bound is on what a file makes the loader allocate, not on one-time work: a process's
    # first load of a kind imports its modules and compiles (or reads from numba's cache) the
    # kernels its checks run, 184 MiB for CLFSE3DS in a fresh checkout.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kind.cls.load(valid)

    @FUZZ
    @given(edits=st.lists(model_edits(names, paths), max_size=3), damage=byte_damage())
    def run(edits, damage):
        arrays = dict(arrays0)
        header = json.loads(json.dumps(header0))
        for edit in edits:
            _apply_model_edit(arrays, header, edit)
        _write_npz(work, arrays, header)
        work.write_bytes(damage(work.read_bytes()))
        out = _bounded(lambda: kind.cls.load(work))
        if not isinstance(out, SE3DSError):
            assert isinstance(out, kind.cls)
            check_finite_everywhere(out, kind, rng)
        else:
            assert isinstance(out, ModelFileError), out
        raw = _bounded(lambda: load_model_file(work, kind=kind.cls.__name__, versions=(1, 2)))
        assert isinstance(raw, ModelFileError | tuple)

    run()


@st.composite
def value_edits(draw, names, paths):
    """An extreme value in one element of a member, or in one existing header entry."""
    if draw(st.booleans()):
        return "element", draw(st.sampled_from(names)), (draw(st.floats(0.0, 1.0)),
                                                          draw(extremes))  # fmt: skip
    return "field", draw(st.sampled_from(paths)), draw(st.one_of(extremes, json_values))


@pytest.mark.parametrize("name", kind_params())
def test_extreme_values_in_model_files(model_files, name):
    """Values only (the file stays well formed): refused by name, or a finite model."""
    kind = KINDS[name]
    arrays0 = _members(model_files[name])
    header0 = json.loads(arrays0.pop("__header__").tobytes())
    names = sorted(arrays0)
    paths = [("meta", *p) for p in field_paths(header0["meta"])]
    work = model_files[name].parent / f"values_{name}.npz"
    rng = np.random.default_rng(1)

    @FUZZ
    @given(edits=st.lists(value_edits(names, paths), min_size=1, max_size=2))
    def run(edits):
        arrays = dict(arrays0)
        header = json.loads(json.dumps(header0))
        for edit in edits:
            _apply_model_edit(arrays, header, edit)
        _write_npz(work, arrays, header)
        out = _bounded(lambda: kind.cls.load(work))
        if isinstance(out, SE3DSError):
            assert isinstance(out, ModelFileError), out
            # names the member or field, or the check on the built model
            named = r"members? '|header fields? '|array '|certificate|predicts a twist"
            assert re.search(named, str(out)) and "inconsistent" not in str(out), out
        else:
            check_finite_everywhere(out, kind, rng)

    run()
