"""Model files from an untrusted source: sizes and members are checked before any array is read,
every value against its kind's schema before a model is built, and every bad file is a
ModelFileError naming the file and the member or header field."""

from __future__ import annotations

import io
import json
import warnings
import zipfile

import numpy as np
import pytest
from memory_probe import peak_mib
from model_kinds import (
    KINDS,
    check_finite_everywhere,
    issue_mutations,
    kind_params,
    read_file,
    set_field,
    write_file,
)

from se3ds_gym import ModelFileError
from se3ds_gym.model_file import load_model_file, save_model_file
from se3ds_gym.model_schema import Component, Int, Member, Schema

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


# ------------------------------------------------------------------ every kind's values
def _every_issue_mutation(name, path, work) -> tuple[int, int]:
    """Load every mutation of the file at ``path``; ``(refused, loaded)``. A refusal must be
    a ModelFileError naming the file, a loaded model must predict finite twists far beyond
    its demos; anything else fails the test with the mutation's label."""
    kind = KINDS[name]
    arrays, header = read_file(path)
    floats = {n for n, a in arrays.items() if a.dtype.kind == "f"}
    rng = np.random.default_rng(0)
    refused = loaded = members_loaded = 0
    for label, a, h in issue_mutations(arrays, header):
        write_file(work, a, h)
        try:
            model = kind.cls.load(work)
        except ModelFileError as exc:
            assert str(exc).startswith(f"{work}: "), label
            refused += 1
            continue
        except Exception as exc:  # the test's failure: any other exception
            pytest.fail(f"{label}: {type(exc).__name__}: {exc}")
        check_finite_everywhere(model, kind, rng)
        loaded += 1
        members_loaded += label.split()[0].split("[")[0] in floats
    # most members set the twist: 1e300 in them is refused (the others are training curves,
    # and zeros that stay zero when scaled)
    assert members_loaded <= 2 * len(floats) / 3
    return refused, loaded


@pytest.mark.parametrize("name", kind_params())
def test_every_issue_mutation_is_refused_or_loads_a_finite_model(model_files, name, tmp_path):
    """Each float member scaled by 1e300 and with one element set to 1e300, each numeric
    header field negated and set to 1e300: a ModelFileError naming the file, or a model that
    predicts finite twists far beyond its demos."""
    _, loaded = _every_issue_mutation(name, model_files[name], tmp_path / "mutated.npz")
    assert loaded > 0  # hyperparameters the loaded model does not use, BIC values


@pytest.fixture(scope="module")
def box_opening_files(tmp_path_factory):
    """Every kind with its default hyperparameters (NODE: 3 iterations) fitted on the shipped
    BoxOpening demos (the moved CLFSE3DS: its goal moved by a tenth of the box)."""
    from baselines import NODEPolicy
    from policies import CLFSE3DS, LPVDS, SE3LPVDS, DecoupledSE3DS, QuaternionDS
    from se3ds_gym.envs import load_default_demos

    demos = load_default_demos("se3ds_gym/BoxOpening-v0")
    folder = tmp_path_factory.mktemp("box_opening")
    node = {"n_iter": 3, "eval_every": 1, "progress": False}
    models = {
        "SE3LPVDS": SE3LPVDS(),
        "LPVDS": LPVDS(),
        "QuaternionDS": QuaternionDS(),
        "DecoupledSE3DS": DecoupledSE3DS(),
        "NODEPolicy": NODEPolicy(**node),
        "NODEPolicy-time": NODEPolicy(time_input=True, **node),
        "CLFSE3DS": CLFSE3DS(),
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fitted = {name: m.fit(demos) for name, m in models.items()}
    clf = fitted["CLFSE3DS"]
    lo, hi = clf.pos_bounds_
    fitted["CLFSE3DS-moved"] = clf.with_attractor(
        clf.attractor_pos_ + 0.1 * (hi - lo), clf.attractor_quat_
    )
    return {name: m.save(folder / name) for name, m in fitted.items()}


@pytest.mark.slow
@pytest.mark.parametrize("name", kind_params())
def test_every_issue_mutation_of_the_box_opening_models(box_opening_files, name, tmp_path):
    """The same on the models of the shipped BoxOpening demos, as they are fitted by default."""
    _every_issue_mutation(name, box_opening_files[name], tmp_path / "mutated.npz")


def _member(name, value):
    def edit(arrays, header):
        arrays = dict(arrays)
        arrays[name] = value(arrays[name]) if callable(value) else value
        return arrays, header

    return edit


def _meta(where, value):
    return lambda arrays, header: (arrays, set_field(header, ("meta", *where), value))


PROBE = [
    *[
        (k, f"n_params-{k}", _meta((*p, "n_params"), -5),
         rf"header field '{'.'.join((*p, 'n_params'))}' must be an integer >= [01], got -5")
        for k, p in [("SE3LPVDS", ()), ("LPVDS", ()), ("QuaternionDS", ()),
                     ("DecoupledSE3DS", ("position",)), ("NODEPolicy", ()), ("CLFSE3DS", ())]
    ],
    *[
        (k, f"time_scale-{k}", _meta(("time_scale",), -1),
         r"header field 'time_scale' must be a finite number in \[1e-09, 1e\+09\], got -1")
        for k in ("SE3LPVDS", "LPVDS", "QuaternionDS", "NODEPolicy")
    ],
    *[
        (k, f"unit-{k}", _meta(("pos_unit",), "furlong"),
         r"header field 'pos_unit' must be one of \['cm', 'm', 'mm'\], got 'furlong'")
        for k in ("SE3LPVDS", "LPVDS", "QuaternionDS", "NODEPolicy", "CLFSE3DS")
    ],
    ("SE3LPVDS", "n_params-count", _meta(("n_params",), 7),
     r"header field 'n_params' = 7 is not the model's parameter count \(\d+\)"),
    ("NODEPolicy", "best_iter", _meta(("best_iter",), -7),
     r"header field 'best_iter' must be an integer >= 0, got -7"),
    ("LPVDS", "attractor", _member("attractor_pos", np.full(3, 1e300)),
     r"member 'attractor_pos' holds 1e\+300 at \[0\], expected a finite number in \[-1e\+09"),
    ("DecoupledSE3DS", "attractor", _member("position/attractor_pos", np.full(3, 1e300)),
     r"member 'position/attractor_pos' holds 1e\+300 at \[0\]"),
    ("DecoupledSE3DS", "unit", _meta(("orientation", "pos_unit"), "mm"),
     r"header fields 'position.pos_unit' = 'cm' and 'orientation.pos_unit' = 'mm' differ"),
    ("NODEPolicy", "W0-float64", _member("W0", lambda w: w * 1e300),
     r"member 'W0' has dtype float64, expected float32"),
    ("NODEPolicy", "W0-float32", _member("W0", lambda w: (w * 1e30).astype(np.float32)),
     r"member 'W0' holds -?[0-9.]+e\+2\d at \[\d+, \d+\], expected a finite number in \[-10000"),
    ("NODEPolicy", "pos_scale", _member("pos_scale", np.full(3, 5e-324)),
     r"member 'pos_scale' holds 5e-324 at \[0\], expected a finite number in \[1e-06, 1e\+09\]"),
    ("NODEPolicy", "pos_mean", _member("pos_mean", np.full(3, 1e308)),
     r"member 'pos_mean' holds 1e\+308 at \[0\]"),
    ("NODEPolicy", "ori_std", _member("ori_std", np.full(3, 1e-300)),
     r"member 'ori_std' holds 1e-300 at \[0\], expected a finite number in \[1e-06, 1e\+06\]"),
    ("NODEPolicy", "eval_iters", _member("eval_iters", lambda it: it[::-1].copy()),
     r"member 'eval_iters' must increase strictly from 0 to at most header field 'n_iter'"),
    ("NODEPolicy", "object-array", _member("pos_mean", np.array(["0.9"] * 3, dtype=object)),
     None),  # refused by load_model_file before the schema (not numeric)
    ("CLFSE3DS", "extent", _meta(("scales", "extent"), 1.0),
     r"header field 'scales.extent' = 1 must be the diagonal of member 'pos_bounds' \(\d"),
    ("CLFSE3DS", "P0", _member("P0_quat", np.diag([1.0, 1.0, 1e-3])),
     r"member 'P0_quat' must be positive definite with eigenvalues >= 1e-06 and condition number "
     r"at most 101, got eigenvalues 0\.001\.\.1"),
    ("CLFSE3DS", "prior-horizon", _meta(("prior", "params", "convergence_horizon"), 5.0),
     r"header field 'prior.params' must have convergence_horizon = null"),
    ("CLFSE3DS", "prior-unit", _meta(("prior", "pos_unit"), "mm"),
     r"header field 'prior.pos_unit' = 'mm' must be header field 'pos_unit' = 'cm'"),
    ("CLFSE3DS", "prior-goal", _member("prior_attractor_pos", lambda p: p + 0.5),
     r"members 'prior_attractor_pos', 'prior_attractor_quat' \(the prior flow's attractor\) must "
     r"be the goal the model was fitted for \(members 'attractor_pos', 'attractor_quat'\)"),
    ("CLFSE3DS-moved", "move_rotvec", _member("move_rotvec", np.full(3, 4.0)),
     r"member 'move_rotvec' holds 4\.0 at \[0\], expected a finite number in \[-3\.14159, 3\.14"),
    ("CLFSE3DS-moved", "move-pair", lambda a, h: ({k: v for k, v in a.items()
                                                   if k != "move_rotvec"}, h),
     r"member 'move_delta' without member 'move_rotvec' \(a moved model holds both\)"),
    ("CLFSE3DS-moved", "learned-goal", _member("move_delta", lambda d: d + 0.5),
     r"members 'prior_attractor_pos', 'prior_attractor_quat' \(the prior flow's attractor\) must "
     r"be the goal the model was fitted for \(members 'attractor_pos', 'attractor_quat', moved "
     r"back by members 'move_delta', 'move_rotvec'\)"),
    ("CLFSE3DS-moved", "move-far", _member("move_delta", lambda d: d * 1e3),
     r"member 'move_delta' must be within 2 extents"),
]  # fmt: skip


@pytest.mark.parametrize("name, case, edit, message", PROBE, ids=[c[1] for c in PROBE])
def test_probe_cases_are_refused_by_name_and_bound(model_files, tmp_path, name, case, edit,
                                                   message):  # fmt: skip
    arrays, header = read_file(model_files[name])
    if message is None:  # an object member cannot even be written without pickling
        with pytest.raises(ValueError, match="allow_pickle=False"):
            write_file(tmp_path / "bad.npz", *edit(arrays, header))
        return
    write_file(tmp_path / "bad.npz", *edit(arrays, header))
    with pytest.raises(ModelFileError, match=r"bad\.npz: " + message):
        KINDS[name].cls.load(tmp_path / "bad.npz")


def test_a_prior_nested_in_a_parent_file_is_checked_through_its_schema(model_files, tmp_path):
    """SE3LPVDS.from_arrays with a prefix and a header field: the members of a model held in
    another kind's file, named with the prefix in every message."""
    from policies import SE3LPVDS

    arrays, header = read_file(model_files["SE3LPVDS"])
    parent = {"samples": np.zeros((4, 6)), **{"prior_" + k: v for k, v in arrays.items()}}
    meta = header["meta"]
    prior = SE3LPVDS.from_arrays(parent, meta, "p.npz", prefix="prior_", field="prior")
    alone = SE3LPVDS.load(model_files["SE3LPVDS"])
    pos, quat = np.array([[10.0, -5.0, 20.0]]), np.array([[0.5, 0.5, 0.5, 0.5]])
    for a, b in zip(prior.predict(pos, quat), alone.predict(pos, quat), strict=True):
        np.testing.assert_array_equal(a, b)
    cases = [
        ({"prior_A_pos": np.full_like(arrays["A_pos"], np.nan)}, {},
         r"member 'prior_A_pos' holds nan at \[0, 0, 0\]"),
        ({"prior_A_pos": np.tile(5.0 * np.eye(3), (len(arrays["weights"]), 1, 1))}, {},
         r"prior_A_pos\[0\] fails the stability certificate"),
        ({"prior_extra": np.zeros(2)}, {}, r"unexpected member 'prior_extra'"),
        ({}, {"time_scale": -1.0}, r"header field 'prior.time_scale' must be a finite number"),
        ({}, {"n_params": 1}, r"header field 'prior.n_params' = 1 is not the model's parameter"),
    ]  # fmt: skip
    for change, meta_change, message in cases:
        with pytest.raises(ModelFileError, match=r"^p\.npz: " + message):
            SE3LPVDS.from_arrays({**parent, **change}, {**meta, **meta_change}, "p.npz",
                                 prefix="prior_", field="prior")  # fmt: skip
    # the same through a parent schema's component, then SE3LPVDS.from_checked
    schema = Schema(
        members=(Member("samples", ("m", 6)),),
        dims={"m": Int(ge=1, le=100)},
        components=(Component("prior_", "prior", SE3LPVDS.file_schema(), optional=True),),
    )
    checked = schema.check(parent, {"prior": meta}, "p.npz")
    again = SE3LPVDS.from_checked(checked.parts["prior"])
    np.testing.assert_array_equal(again.predict(pos, quat)[1], alone.predict(pos, quat)[1])
    # the earlier private name still works (no prefix)
    assert SE3LPVDS._from_arrays(dict(arrays), meta, "p.npz").n_params_ == alone.n_params_


def test_values_that_pass_the_schema_but_overflow_the_twist_are_refused(tmp_path):
    """60 hidden layers of 16 with every weight at the schema's bound: each layer multiplies
    the state by about 1.6e5, so the twist overflows on the demos' box; the finite check
    refuses it."""
    from model_kinds import fitting_demos

    from baselines import NODEPolicy

    deep = NODEPolicy((16,) * 60, n_iter=0, progress=False, method="rk4", select="windows")
    path = deep.fit(fitting_demos()).save(tmp_path / "deep")
    NODEPolicy.load(path)
    arrays, header = read_file(path)
    big = {k: np.full_like(v, 1e4) if k[0] in "Wb" and k[1:].isdigit() else v
           for k, v in arrays.items()}  # fmt: skip
    write_file(tmp_path / "big.npz", big, header)
    with pytest.raises(ModelFileError, match=r"big\.npz: the model predicts a twist that is not "
                                             r"finite at pos \[.*\] quat \[.*\] \(in the demos' "
                                             r"box scaled by 100\)"):  # fmt: skip
        NODEPolicy.load(tmp_path / "big.npz")
