"""The schema machinery of model files (se3ds_gym.model_schema): every row is checked before the
next, and every failure is a ModelFileError naming the file, the member or header field and the
bound it broke."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from se3ds_gym import ModelFileError
from se3ds_gym.model_schema import (
    DURATION,
    POS_UNIT,
    POSITION,
    AnyOf,
    Bool,
    CheckedFile,
    Choice,
    Component,
    Field,
    Int,
    ListOf,
    MapOf,
    Member,
    Nullable,
    Ordered,
    PositiveDefinite,
    Real,
    Record,
    Rule,
    Schema,
    SumsTo,
    Text,
    UnitNorm,
    Validated,
    Violation,
    check_finite_predictions,
)

PATH = "toy.npz"


def _inner() -> Schema:
    return Schema(
        members=(Member("A", ("k", 3)), Member("q", (4,), constraints=(UnitNorm(),))),
        fields=(Field("n", Int(ge=1, le=8), dim="k"), Field("dt", DURATION)),
    )


def _dt_rule(c: CheckedFile) -> str | None:
    if c.meta["dt"] <= c.meta["T"]:
        return None
    return f"{c.field_label('dt')} must be <= {c.field_label('T')}"


TOY = Schema(
    members=(
        Member("w", ("k",), Real(gt=0.0, le=1.0), (SumsTo(1.0),)),
        Member("box", (2, 3), POSITION, (Ordered(),)),
        Member("S", ("k", 2, 2), Real(ge=-1e6, le=1e6), (PositiveDefinite(),)),
        Member("X", ("m", 6), POSITION),
        Member("Y", ("m",), Int(ge=0)),
        Member("W", (2, "m"), dtype="float32"),
        Member("wide", ("m",), when=lambda meta: meta["prior"] == "wide"),
    ),
    fields=(
        Field("n", Int(ge=1, le=8), dim="k"),
        Field("T", DURATION),
        Field("dt", DURATION),
        Field("unit", POS_UNIT),
        Field("prior", Choice(("plain", "wide"))),
        Field("loss", Real(ge=0.0, le=math.inf)),
        Field("band", Real(gt=0.0, lt=math.pi / 2)),
        Field("new", Bool(), default=False),
        Field("tags", MapOf(Real(), key=Text(max_len=4, pattern="[0-9]+"), max_len=3)),
        Field("sizes", ListOf(Int(ge=1), min_len=1, max_len=3)),
        Field("cfg", Record((Field("seed", Nullable(Int(ge=0))), Field("mode", Text())))),
        Field("choice", AnyOf(Choice(("auto",)), Real(gt=0.0))),
        Field("checked", Validated(lambda v: int(v), "an integer string")),
    ),
    dims={"m": Int(ge=1, le=100)},
    components=(Component("sub_", "sub", _inner(), optional=True),),
    rules=(Rule(_dt_rule),),
)


def _valid():
    arrays = {
        "w": np.array([0.25, 0.75]),
        "box": np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]),
        "S": np.stack([np.eye(2), 2.0 * np.eye(2)]),
        "X": np.zeros((5, 6)),
        "Y": np.arange(5),
        "W": np.zeros((2, 5), np.float32),
        "sub_A": np.ones((3, 3)),
        "sub_q": np.array([1.0, 0.0, 0.0, 0.0]),
    }
    meta = {
        "n": 2,
        "T": 2.0,
        "dt": 0.05,
        "unit": "cm",
        "prior": "plain",
        "loss": math.inf,
        "band": 1.0,
        "tags": {"4": -1.5},
        "sizes": [8, 8],
        "cfg": {"seed": None, "mode": "x"},
        "choice": "auto",
        "checked": "12",
        "sub": {"n": 3, "dt": 0.1},
    }
    return arrays, meta


def _refused(arrays, meta, message):
    with pytest.raises(ModelFileError, match=r"^toy\.npz: " + message):
        TOY.check(arrays, meta, PATH)


def test_a_valid_file_passes_and_is_normalised():
    arrays, meta = _valid()
    c = TOY.check(arrays, meta, PATH)
    assert c.dims == {"k": 2, "m": 5}
    assert c.meta["new"] is False and c.meta["checked"] == 12 and c.meta["loss"] == math.inf
    assert set(c.arrays) == {"w", "box", "S", "X", "Y", "W"}
    sub = c.parts["sub"]
    assert sub.dims == {"k": 3} and set(sub.arrays) == {"A", "q"}
    assert sub.member_label("A") == "member 'sub_A'"
    assert sub.field_label("dt") == "header field 'sub.dt'"
    assert TOY.member_names() == {"w", "box", "S", "X", "Y", "W", "wide", "sub_A", "sub_q"}
    # big-endian members come back in native order
    arrays["X"] = arrays["X"].astype(">f8")
    assert TOY.check(arrays, meta, PATH).arrays["X"].dtype.isnative


FIELD_CASES = {
    "int-float": ("n", 2.5, r"header field 'n' must be an integer in \[1, 8\], got 2.5"),
    "int-bool": ("n", True, r"header field 'n' must be an integer in \[1, 8\], got True"),
    "int-range": ("n", 9, r"header field 'n' must be an integer in \[1, 8\], got 9"),
    "negative": ("T", -1.0, r"header field 'T' must be a finite number in \[1e-09, 1e\+09\]"),
    "nan": ("T", math.nan, r"header field 'T' must be a finite number .*, got nan"),
    "huge-int": ("T", 10**400, r"header field 'T' must be a finite number"),
    "string-number": ("T", "2.0", r"header field 'T' must be a finite number .*, got '2.0'"),
    "unit": ("unit", "furlong", r"header field 'unit' must be one of \['cm', 'm', 'mm'\]"),
    "band": ("band", 3.0, r"header field 'band' must be a finite number in \(0, 1.5708\)"),
    "band-zero": ("band", 0.0, r"header field 'band' must be a finite number in \(0, 1.5708\)"),
    "loss-nan": ("loss", math.nan, r"header field 'loss' must be a number in \[0, inf\]"),
    "bool": ("new", 1, r"header field 'new' must be a boolean, got 1"),
    "map-key": (
        "tags",
        {"x": 1.0},
        r"header field 'tags \(a key\)' must be a string .*'\[0-9\]\+'",
    ),
    "map-value": ("tags", {"4": math.inf}, r"header field 'tags.4' must be a finite number"),
    "map-size": (
        "tags",
        {str(i): 1.0 for i in range(4)},
        r"header field 'tags' must be an object of at most 3 entries, got 4",
    ),
    "list-item": ("sizes", [8, 0], r"header field 'sizes\[1\]' must be an integer >= 1, got 0"),
    "list-empty": ("sizes", [], r"header field 'sizes' must be a list of 1 to 3 items"),
    "record": (
        "cfg",
        {"seed": -1, "mode": "x"},
        r"header field 'cfg.seed' must be an integer >= 0, got -1",
    ),
    "record-extra": (
        "cfg",
        {"seed": 1, "mode": "x", "z": 0},
        r"header field 'cfg' has an unexpected entry 'z'",
    ),
    "record-missing": ("cfg", {"seed": 1}, r"header field 'cfg.mode' is missing"),
    "any-of": ("choice", -2.0, r"header field 'choice' must be one of \['auto'\] or a finite"),
    "validated": ("checked", "x", r"header field 'checked' is not an integer string \(invalid"),
    "long-text": (
        "cfg",
        {"seed": 1, "mode": "y" * 300},
        r"header field 'cfg.mode' must be a string of at most 256",
    ),
    "sub-field": ("sub", {"n": 3, "dt": 0.0}, r"header field 'sub.dt' must be a finite number"),
    "sub-not-object": ("sub", [1], r"header field 'sub' must be a JSON object, got list"),
}


@pytest.mark.parametrize("case", sorted(FIELD_CASES))
def test_each_header_field_is_checked_by_name_and_bound(case):
    name, value, message = FIELD_CASES[case]
    arrays, meta = _valid()
    meta[name] = value
    _refused(arrays, meta, message)


def _with(arrays, **changes):
    return {**arrays, **changes}


MEMBER_CASES = {
    "dtype": (
        {"W": np.zeros((2, 5))},
        r"member 'W' has dtype float64, expected float32",
    ),
    "object": (
        {"X": np.zeros((5, 6)).astype(object)},
        r"member 'X' has dtype object, expected float64",
    ),
    "ndim": ({"X": np.zeros(30)}, r"member 'X' has shape \(30,\), expected shape \(m, 6\)"),
    "field-dim": (
        {"w": np.full(3, 1 / 3)},
        r"member 'w' has shape \(3,\), expected shape \(k,\) = ",
    ),
    "data-dim": (
        {"Y": np.arange(4)},
        r"member 'Y' has shape \(4,\), expected shape \(m,\) = \(5,\)",
    ),
    "dim-range": (
        {"X": np.zeros((0, 6))},
        r"member 'X' has shape \(0, 6\): dimension m = 0 is not an integer in \[1, 100\]",
    ),
    "nan": ({"X": np.full((5, 6), np.nan)}, r"member 'X' holds nan at \[0, 0\], expected a finite"),
    "inf": (
        {"box": np.array([[0.0, 0, 0], [1, 2, np.inf]])},
        r"member 'box' holds inf at \[1, 2\], expected a finite number in \[-1e\+09, 1e\+09\]",
    ),
    "range": ({"w": np.array([0.0, 1.0])}, r"member 'w' holds 0.0 at \[0\], .* in \(0, 1\]"),
    "int-range": ({"Y": np.array([0, 1, -2, 3, 4])}, r"member 'Y' holds -2 at \[2\], .* >= 0"),
    "sum": ({"w": np.array([0.5, 0.6])}, r"member 'w' must sum to 1 \(relative tolerance 1e-05\)"),
    "ordered": (
        {"box": np.array([[0.0, 5.0, 0.0], [1.0, 2.0, 3.0]])},
        r"member 'box' must hold the lower corner first \(row 0 <= row 1\), got 5 > 2 at \[1\]",
    ),
    "asymmetric": (
        {"S": np.stack([np.eye(2), [[2.0, 1.0], [0.0, 2.0]]])},
        r"member 'S'\[1\] is not symmetric",
    ),
    "indefinite": (
        {"S": np.stack([np.eye(2), np.diag([1.0, -1.0])])},
        r"member 'S'\[1\] is not positive definite \(Cholesky failed\)",
    ),
    "unit": (
        {"sub_q": np.array([2.0, 0.0, 0.0, 0.0])},
        r"member 'sub_q' must hold unit quaternions \(w, x, y, z\) .* got a norm of 2$",
    ),
    "sub-dim": ({"sub_A": np.ones((2, 3))}, r"member 'sub_A' has shape \(2, 3\), expected .* = "),
    "missing": (None, r"missing array 'S' \(expected shape \(k, 2, 2\) = \(2, 2, 2\)\)"),
    "unexpected": ({"Z": np.zeros(1)}, r"unexpected member 'Z'"),
    "unexpected-sub": ({"sub_Z": np.zeros(1)}, r"unexpected member 'sub_Z'"),
    "conditional": ({"wide": np.zeros(5)}, r"unexpected member 'wide' \(the header says"),
}


@pytest.mark.parametrize("case", sorted(MEMBER_CASES))
def test_each_member_is_checked_by_name_and_bound(case):
    change, message = MEMBER_CASES[case]
    arrays, meta = _valid()
    arrays = (
        {k: v for k, v in arrays.items() if k != "S"} if change is None else _with(arrays, **change)
    )
    _refused(arrays, meta, message)


def test_conditional_members_components_and_rules():
    arrays, meta = _valid()
    _refused(arrays, {**meta, "prior": "wide"}, r"missing array 'wide' \(expected shape \(m,\)")
    TOY.check({**arrays, "wide": np.zeros(5)}, {**meta, "prior": "wide"}, PATH)
    no_sub = {k: v for k, v in arrays.items() if not k.startswith("sub_")}
    assert TOY.check(no_sub, {**meta, "sub": None}, PATH).parts["sub"] is None
    _refused(arrays, {**meta, "sub": None}, r"unexpected member 'sub_A' \(header field 'sub' is")
    _refused(arrays, {**meta, "dt": 3.0}, r"header field 'dt' must be <= header field 'T'")
    _refused(arrays, {**meta, "extra": 1}, r"the header has an unexpected entry 'extra'")
    _refused(arrays, [1, 2], r"the header meta must be a JSON object, got list")


def test_optional_members_and_components_the_header_declares():
    """``Member(optional=True)``: present or not; ``Component(when=...)``: there exactly when
    the header says so, its field and members refused otherwise."""
    s = Schema(
        members=(Member("A", (2,)), Member("B", (3,), optional=True)),
        fields=(Field("nested", Bool()),),
        components=(Component("sub_", "sub", _inner(), when=lambda meta: meta["nested"]),),
    )
    sub = {"sub_A": np.ones((3, 3)), "sub_q": np.array([1.0, 0.0, 0.0, 0.0])}
    sub_meta = {"n": 3, "dt": 0.1}
    base = {"A": np.zeros(2)}
    assert set(s.check(base, {"nested": False}, PATH).arrays) == {"A"}
    assert set(s.check({**base, "B": np.zeros(3)}, {"nested": False}, PATH).arrays) == {"A", "B"}
    with pytest.raises(ModelFileError, match=r"member 'B' has shape \(2,\), expected shape \(3,"):
        s.check({**base, "B": np.zeros(2)}, {"nested": False}, PATH)
    with pytest.raises(ModelFileError, match=r"missing array 'A'"):
        s.check({"B": np.zeros(3)}, {"nested": False}, PATH)
    c = s.check({**base, **sub}, {"nested": True, "sub": sub_meta}, PATH)
    assert c.parts["sub"].dims == {"k": 3}
    assert s.check(base, {"nested": False, "sub": None}, PATH).parts["sub"] is None
    cases = [
        ({**base, **sub}, {"nested": False}, r"unexpected member 'sub_A' \(the header says there"),
        (base, {"nested": False, "sub": sub_meta}, r"unexpected header field 'sub' \(the header"),
        ({**base, **sub}, {"nested": True}, r"header field 'sub' is missing \(the header says the"),
        ({**base, **sub}, {"nested": True, "sub": None}, r"header field 'sub' is null \(the head"),
        (base, {"nested": True, "sub": sub_meta}, r"missing array 'sub_A'"),
        ({**base, **sub}, {"nested": True, "sub": []}, r"header field 'sub' must be a JSON obj"),
    ]
    for arrays, meta, message in cases:
        with pytest.raises(ModelFileError, match=r"^toy\.npz: " + message):
            s.check(arrays, meta, PATH)


def test_a_component_checked_from_its_parent_file_names_its_members_with_the_prefix():
    arrays, meta = _valid()
    inner = _inner()
    c = inner.check(arrays, meta["sub"], PATH, prefix="sub_", field="sub")
    assert c.dims == {"k": 3}
    bad = _with(arrays, sub_A=np.full((3, 3), np.nan))
    with pytest.raises(ModelFileError, match=r"member 'sub_A' holds nan"):
        inner.check(bad, meta["sub"], PATH, prefix="sub_", field="sub")
    with pytest.raises(ModelFileError, match=r"header field 'sub.n' must be an integer"):
        inner.check(arrays, {"n": 0, "dt": 0.1}, PATH, prefix="sub_", field="sub")
    with pytest.raises(ModelFileError, match=r"unexpected member 'sub_B'"):
        inner.check(_with(arrays, sub_B=np.zeros(1)), meta["sub"], PATH, prefix="sub_")


def test_dimensions_given_per_file_are_checked():
    s = Schema(members=(Member("W", ("a", "b")),), dims={"a": Int(ge=1, le=4), "b": 3})
    assert s.check({"W": np.zeros((2, 3))}, {}, PATH, dims={"a": 2}).dims == {"a": 2, "b": 3}
    with pytest.raises(
        ModelFileError, match=r"has shape \(2, 3\), expected shape \(a, b\) = \(4, 3"
    ):
        s.check({"W": np.zeros((2, 3))}, {}, PATH, dims={"a": 4})
    with pytest.raises(ModelFileError, match=r"dimension 'a' = 9 must be an integer in \[1, 4\]"):
        s.check({"W": np.zeros((9, 3))}, {}, PATH, dims={"a": 9})


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: Schema(members=(Member("A", ("k",)),)), "uses the undefined dim 'k'"),
        (lambda: Schema(fields=(Field("n", Real(), dim="k"),)), "sizes 'k' but is not an Int"),
        (lambda: Schema(members=(Member("A", (1,)), Member("A", (2,)))), "appears twice"),
        (
            lambda: Schema(
                members=(Member("p_x", (1,)),), components=(Component("p_", "p", Schema()),)
            ),
            "has component prefix 'p_'",
        ),
        (lambda: Real(gt=0.0, ge=0.0), "at most one lower"),
    ],
)
def test_a_malformed_schema_is_refused_when_built(make, message):
    with pytest.raises(ValueError, match=message):
        make()


bounds = st.one_of(st.none(), st.floats(-10.0, 10.0))


@given(
    gt=bounds,
    lt=bounds,
    closed=st.booleans(),
    nan=st.booleans(),
    a=hnp.arrays(
        np.float64,
        hnp.array_shapes(max_dims=2, max_side=5),
        elements=st.floats(allow_nan=True, allow_infinity=True),
    ),
)
def test_real_domains_accept_exactly_their_interval(gt, lt, closed, nan, a):
    lo = {"ge" if closed else "gt": gt} if gt is not None else {}
    hi = {"le" if closed else "lt": lt} if lt is not None else {}
    dom = Real(**lo, **hi, nan=nan)

    def inside(x):
        if math.isnan(x):
            return nan
        if not math.isfinite(x):
            return False
        ok_lo = gt is None or (x >= gt if closed else x > gt)
        ok_hi = lt is None or (x <= lt if closed else x < lt)
        return ok_lo and ok_hi

    want = all(inside(float(x)) for x in a.ravel())
    try:
        dom.check_array(a, "a")
        got = True
    except Violation as exc:  # with the bound in words
        assert dom.describe() in str(exc)
        got = False
    assert got == want
    for x in a.ravel()[:3]:
        try:
            dom.check(float(x), "f")
            assert inside(float(x))
        except Violation as exc:
            assert not inside(float(x)) and re.search("header field 'f' must be", str(exc))


def test_infinite_bounds_admit_infinity():
    Real(ge=0.0, le=math.inf).check_array(np.array([0.0, math.inf]), "a")
    Real(ge=-math.inf, le=0.0).check_array(np.array([-math.inf]), "a")
    with pytest.raises(Violation, match="expected a finite number"):
        Real().check_array(np.array([math.inf]), "a")


def test_semidefinite_matrices():
    PositiveDefinite(semi=True).check(np.zeros((2, 3, 3)), "P")
    with pytest.raises(Violation, match=r"member 'P'\[1\] is not positive semidefinite"):
        PositiveDefinite(semi=True).check(np.stack([np.eye(3), -np.eye(3)]), "P")


def test_the_finite_check_names_the_pose_and_the_model():
    calls = []

    def predict(pos, quat):
        calls.append((pos, quat))
        lin = np.zeros_like(pos)
        lin[np.linalg.norm(pos, axis=1) > 150.0] = np.nan
        return lin, np.zeros_like(pos)

    box = np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    what = "the model of header field 'prior'"
    message = (
        r"m\.npz: the model of header field 'prior' predicts a twist that is not finite at pos"
    )
    with pytest.raises(ModelFileError, match=message):
        check_finite_predictions(predict, box, "m.npz", what=what)
    pos, quat = calls[0]
    assert np.allclose(np.abs(pos).max(axis=0), 100.0)  # the corners of the box x100
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0)
    check_finite_predictions(predict, 0.1 * box, "m.npz")  # within 150 everywhere


def test_the_finite_check_refuses_a_model_that_cannot_compute_its_twist():
    def predict(pos, quat):  # a radius whose square underflows, as in a compiled kernel
        radius = 1e-200
        return pos * (0.5 / (radius * radius)), quat

    with pytest.raises(
        ModelFileError,
        match=r"^m\.npz: the model predicts a twist that cannot be computed on the demos' box "
        r"scaled by 100 \(ZeroDivisionError: float division by zero\)",
    ):
        check_finite_predictions(predict, np.zeros((2, 3)), "m.npz")
