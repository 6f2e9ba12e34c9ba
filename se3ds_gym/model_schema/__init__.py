"""Declarative schemas of model files: every array and header value is checked before a model is
built from it.

A model kind declares its file once, as a :class:`Schema` made of tables:

``members``
    One :class:`Member` per array: its name, its shape (ints and named symbolic dimensions), its
    value domain (:class:`Real`, :class:`Int` or :class:`Bool`: the dtype and the range of every
    element) and optional constraints on the whole array (:class:`UnitNorm`, :class:`SumsTo`,
    :class:`Ordered`, :class:`PositiveDefinite`). ``when`` makes a member depend on the header;
    ``optional`` lets a file lack it.
``fields``
    One :class:`Field` per entry of the header's ``meta``: its name and its domain,
    :class:`Real`, :class:`Int`, :class:`Bool`, :class:`Choice` (a closed set of values),
    :class:`Text`, :class:`Nullable`, :class:`ListOf`, :class:`MapOf`, :class:`Record` (a nested
    object with fields of its own), :class:`AnyOf` or :class:`Validated` (a function, e.g. the
    estimator's own hyperparameter check). ``dim="k"`` makes an integer field the size of the
    symbolic dimension ``k``; ``default`` is the value of a field older files lack.
``dims``
    The other symbolic dimensions: a fixed int, or the :class:`Int` domain of a size read from
    the first member that has it (every other member with it must agree); ``check(dims=...)``
    can also fix them per file.
``components``
    Models nested in the file (:class:`Component`: the members whose names start with a prefix,
    and the header field that holds their meta), checked with their own schema; ``when`` makes
    one depend on the header.
``rules``
    Conditions across fields and members (:class:`Rule`), run last.

:meth:`Schema.check` checks the header fields, the dimensions, every member (presence, dtype,
shape, values, constraints), the components and the rules, in that order, and returns a
:class:`CheckedFile`; no value is used before its own row has passed. Every failure is a
:class:`~se3ds_gym.errors.ModelFileError` whose message names the file, the member or the header
field (a component's with its prefix or dotted path: ``'prior_A_pos'``, ``'prior.time_scale'``)
and the bound it broke. Reals are finite unless a bound is infinite (``Real(ge=0, le=math.inf)``
admits ``+inf``) and never NaN unless ``nan=True``. A schema that uses a dimension nothing
defines is refused when it is built. :data:`POSITION`, :data:`DURATION` and :data:`POS_UNIT` are
the shared rows of positions (demo units), durations (s) and the position unit.

Example: a kind with a nested SE(3) LPV-DS prior (``policies.SE3LPVDS.file_schema()``), and a
file of it without the prior:

>>> import math
>>> import tempfile
>>> from pathlib import Path
>>> import numpy as np
>>> from policies import SE3LPVDS
>>> from se3ds_gym.errors import ModelFileError
>>> from se3ds_gym.model_file import load_model_file, save_model_file
>>> from se3ds_gym.model_schema import (
...     DURATION, POS_UNIT, POSITION, Choice, Component, Field, Int, Member, PositiveDefinite,
...     Real, Rule, Schema, UnitNorm,
... )
>>> TOY = Schema(
...     members=(
...         Member("attractor_quat", (4,), constraints=(UnitNorm(),)),
...         Member("samples", ("m", 6), POSITION),
...         Member("P", ("n_terms", 3, 3), Real(ge=-1e6, le=1e6),
...                constraints=(PositiveDefinite(semi=True),)),
...         Member("wide", ("m", 8), when=lambda meta: meta["prior"] == "wide"),
...     ),
...     fields=(
...         Field("n_terms", Int(ge=0, le=64), dim="n_terms"),
...         Field("band", Real(gt=0.0, lt=math.pi / 2)),
...         Field("time_scale", DURATION),
...         Field("dt", DURATION),
...         Field("pos_unit", POS_UNIT),
...         Field("prior", Choice(("plain", "wide"))),
...     ),
...     dims={"m": Int(ge=1, le=100_000)},
...     components=(Component("prior_", "prior_model", SE3LPVDS.file_schema(), optional=True),),
...     rules=(Rule(lambda c: None if c.meta["dt"] <= c.meta["time_scale"]
...                 else f"{c.field_label('dt')} must be <= time_scale"),),
... )
>>> path = save_model_file(
...     Path(tempfile.mkdtemp()) / "toy.npz", kind="Toy", version=1,
...     arrays={"attractor_quat": [1.0, 0.0, 0.0, 0.0], "samples": np.zeros((5, 6)),
...             "P": np.eye(3)[None]},
...     meta={"n_terms": 1, "band": 0.5, "time_scale": 2.0, "dt": 0.05, "pos_unit": "m",
...           "prior": "plain", "prior_model": None},
... )
>>> arrays, meta, _ = load_model_file(path, kind="Toy", versions=(1,),
...                                   members=TOY.member_names())
>>> checked = TOY.check(arrays, meta, path)  # ModelFileError naming what is wrong
>>> checked.arrays["samples"].shape, checked.meta["band"], checked.dims["m"]
((5, 6), 0.5, 5)
>>> prior = checked.parts["prior_model"]  # a CheckedFile, or None
>>> prior = None if prior is None else SE3LPVDS.from_checked(prior)
>>> try:
...     TOY.check(arrays, {**meta, "band": 2.0}, path)
... except ModelFileError as exc:
...     print(str(exc).replace(str(path), "toy.npz"))
toy.npz: header field 'band' must be a finite number in (0, 1.5708), got 2.0

After the schema, a loader builds the model (from the :class:`CheckedFile` only) and calls
:func:`check_finite_predictions` on it. A custom domain or constraint is any object with the
methods of the built-in ones that raises :class:`Violation` with a message naming the member or
field.
"""

from se3ds_gym.model_schema._constraints import Ordered, PositiveDefinite, SumsTo, UnitNorm
from se3ds_gym.model_schema._domains import (
    DURATION,
    MAX_TIME_S,
    MIN_TIME_S,
    POS_UNIT,
    POSITION,
    POSITION_LIMIT,
    AnyOf,
    Bool,
    Choice,
    Field,
    Int,
    ListOf,
    MapOf,
    Nullable,
    Real,
    Record,
    Text,
    Validated,
    Violation,
)
from se3ds_gym.model_schema._finite import check_finite_predictions
from se3ds_gym.model_schema._schema import CheckedFile, Component, Member, Rule, Schema

__all__ = [
    "DURATION",
    "MAX_TIME_S",
    "MIN_TIME_S",
    "POSITION",
    "POSITION_LIMIT",
    "POS_UNIT",
    "AnyOf",
    "Bool",
    "CheckedFile",
    "Choice",
    "Component",
    "Field",
    "Int",
    "ListOf",
    "MapOf",
    "Member",
    "Nullable",
    "Ordered",
    "PositiveDefinite",
    "Real",
    "Record",
    "Rule",
    "Schema",
    "SumsTo",
    "Text",
    "UnitNorm",
    "Validated",
    "Violation",
    "check_finite_predictions",
]
