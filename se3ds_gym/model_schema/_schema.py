"""The schema of a model kind's file and its check (see :mod:`se3ds_gym.model_schema`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from se3ds_gym.errors import ModelFileError
from se3ds_gym.model_schema._domains import (
    Field,
    Int,
    Real,
    Record,
    Violation,
    field_label,
    join,
    shown,
)

__all__ = ["CheckedFile", "Component", "Member", "Rule", "Schema"]


@dataclass(frozen=True)
class Member:
    """An array of the file.

    Attributes
    ----------
    name : str
    shape : tuple of (int or str)
        Fixed sizes and names of symbolic dimensions (``("k", 3, 3)``).
    values : Real, Int or Bool
        The domain of every element; it gives the dtype unless ``dtype`` does.
    constraints : tuple
        :class:`UnitNorm`, :class:`SumsTo`, :class:`Ordered`, :class:`PositiveDefinite` (any
        object with ``check(array, name)`` raising through the schema), run after the values.
    dtype : str or tuple of str, optional
        The dtype(s) accepted (numpy names, any byte order), e.g. ``"float32"``.
    when : callable, optional
        ``when(meta) -> bool`` on the checked header meta: whether the file has this member
        (it is refused when it has not); always present by default.
    optional : bool
        The file may lack the member even where ``when`` says it may have it (a member that
        only some files of the kind hold, with nothing in the header to say so; a
        :class:`Rule` can tie such members together).
    """

    name: str
    shape: tuple[int | str, ...]
    values: Any = field(default_factory=Real)
    constraints: tuple = ()
    dtype: str | tuple[str, ...] | None = None
    when: Callable[[dict], bool] | None = None
    optional: bool = False

    def dtypes(self) -> tuple[np.dtype, ...]:
        d = self.dtype if self.dtype is not None else self.values.dtype
        return tuple(np.dtype(x) for x in ((d,) if isinstance(d, str) else d))


@dataclass(frozen=True)
class Rule:
    """A condition across fields and members: ``fn(checked) -> None`` when it holds, else a
    message naming the fields and the bound (use ``checked.field_label(name)`` /
    ``checked.member_label(name)`` for names)."""

    fn: Callable[[CheckedFile], str | None]


@dataclass(frozen=True)
class Component:
    """A model nested in the file: the members named ``prefix + name`` and the header field
    ``field`` (its meta), checked with ``schema``; with ``optional``, the field may be null,
    and the file then has no member with the prefix. ``when(meta) -> bool`` on the parent's
    checked header meta says whether the file has the model: when it has not, the field must
    be null (or absent) and no member may have the prefix; when it has, the field must hold
    the model's header."""

    prefix: str
    field: str
    schema: Schema
    optional: bool = False
    when: Callable[[dict], bool] | None = None


@dataclass(frozen=True)
class CheckedFile:
    """A file (or a component of one) that passed its schema.

    Attributes
    ----------
    arrays : dict of str to ndarray
        The schema's members present, by their names in the schema (no prefix), native byte
        order.
    meta : dict
        The header fields, normalised by their domains (ints, floats, lists, dicts).
    dims : dict of str to int
        The symbolic dimensions.
    parts : dict of str to CheckedFile or None
        The components, by header field (None: an optional component the file does not have).
    path : str or Path
    prefix, field : str
        Where the component lives in its file ("" for the file itself).
    """

    arrays: dict
    meta: dict
    dims: dict
    parts: dict
    path: Any
    prefix: str = ""
    field: str = ""

    def member_label(self, name: str) -> str:
        """``member 'prefix+name'``, for messages."""
        return f"member {self.prefix + name!r}"

    def field_label(self, name: str) -> str:
        """``header field 'field.name'``, for messages."""
        return field_label(join(self.field, name))

    def where(self) -> str:
        """``"the model"``, or ``"the model of header field 'field'"`` for a component."""
        return f"the model of {field_label(self.field)}" if self.field else "the model"


@dataclass(frozen=True)
class Schema:
    """The file layout of a model kind (see the module docstring)."""

    members: tuple[Member, ...] = ()
    fields: tuple[Field, ...] = ()
    dims: Mapping[str, int | Int] = field(default_factory=dict)
    components: tuple[Component, ...] = ()
    rules: tuple[Rule, ...] = ()

    def __post_init__(self):
        bound = set(self.dims) | {f.dim for f in self.fields if f.dim is not None}
        for f in self.fields:
            if f.dim is not None and not isinstance(f.domain, Int):
                raise ValueError(f"Schema: field {f.name!r} sizes {f.dim!r} but is not an Int")
        names = [m.name for m in self.members]
        if len(set(names)) != len(names):
            raise ValueError(f"Schema: a member name appears twice in {names}")
        for m in self.members:
            for e in m.shape:
                if isinstance(e, str) and e not in bound:
                    raise ValueError(f"Schema: member {m.name!r} uses the undefined dim {e!r}")
            for c in self.components:
                if m.name.startswith(c.prefix):
                    raise ValueError(f"Schema: member {m.name!r} has component prefix {c.prefix!r}")
        owned = {f.name for f in self.fields}
        for c in self.components:
            if c.field in owned:
                raise ValueError(f"Schema: component field {c.field!r} is also a field")

    def member_names(self, prefix: str = "") -> frozenset[str]:
        """Every member name a file of this schema may hold (components' included)."""
        out = {prefix + m.name for m in self.members}
        for c in self.components:
            out |= c.schema.member_names(prefix + c.prefix)
        return frozenset(out)

    def check_meta(self, meta, path, *, field: str = "") -> dict:
        """The header fields alone, normalised (raises :class:`ModelFileError`)."""
        try:
            return self._meta(meta, field)
        except Violation as exc:
            raise ModelFileError(f"{path}: {exc}") from None

    def _meta(self, meta, field: str) -> dict:
        owned = [c.field for c in self.components]
        return Record(self.fields).check(meta, field, owned=owned)

    def check(
        self, arrays: Mapping[str, np.ndarray], meta, path, *, prefix: str = "", field: str = "",
        dims: Mapping[str, int] | None = None,
    ) -> CheckedFile:  # fmt: skip
        """Check a file's arrays and header meta against the schema.

        Parameters
        ----------
        arrays : mapping of str to ndarray
            The file's members (:func:`se3ds_gym.model_file.load_model_file`).
        meta : dict
            The header's meta (for a component: its own entry of the parent's meta).
        path : str or Path
            The file, for messages.
        prefix : str
            The schema's members are ``arrays[prefix + name]``; names with the prefix that are
            not members are refused, other names are left to the caller (a parent file's own
            members). With the default ``""`` every name must be a member.
        field : str
            The dotted place of ``meta`` in the file's header (e.g. ``"prior"``), for messages.
        dims : mapping of str to int, optional
            Sizes of symbolic dimensions known for this file (checked against ``dims``).

        Returns
        -------
        CheckedFile

        Raises
        ------
        ModelFileError
            The first row that fails, by name, with the bound it broke.
        """
        try:
            return self._check(arrays, meta, path, prefix, field, dict(dims or {}))
        except Violation as exc:
            raise ModelFileError(f"{path}: {exc}") from None

    def _check(self, arrays, meta, path, prefix, field, given) -> CheckedFile:
        checked_meta = self._meta(meta, field)
        dims: dict[str, int] = {}
        for name, spec in self.dims.items():
            if name in given:
                v = int(given[name])
                if v != spec if isinstance(spec, int) else not spec.contains(v):
                    want = str(spec) if isinstance(spec, int) else spec.describe()
                    raise Violation(f"dimension {name!r} = {shown(v)} must be {want}")
                dims[name] = v
            elif isinstance(spec, int):
                dims[name] = spec
        for f in self.fields:
            if f.dim is not None:
                dims[f.dim] = checked_meta[f.name]
        out = {}
        for m in self.members:
            full = prefix + m.name
            present = m.when is None or bool(m.when(checked_meta))
            if full not in arrays:
                if present and not m.optional:
                    raise Violation(f"missing array {full!r} ({self._shape(m, dims)})")
                continue
            if not present:
                raise Violation(f"unexpected member {full!r} (the header says there is none)")
            out[m.name] = self._member(m, full, arrays[full], dims)
        own = {prefix + m.name for m in self.members}
        subs = [prefix + c.prefix for c in self.components]
        for key in arrays:
            if (
                key.startswith(prefix)
                and key not in own
                and not any(key.startswith(s) for s in subs)
            ):
                raise Violation(f"unexpected member {key!r}")
        parts = {}
        for c in self.components:
            sub_meta = meta.get(c.field) if isinstance(meta, dict) else None
            sub_field = join(field, c.field)
            if c.when is not None:
                stray = sorted(k for k in arrays if k.startswith(prefix + c.prefix))
                if not c.when(checked_meta):
                    if sub_meta is not None:
                        raise Violation(
                            f"unexpected {field_label(sub_field)} (the header says there is none)"
                        )
                    if stray:
                        raise Violation(
                            f"unexpected member {stray[0]!r} (the header says there is none)"
                        )
                    parts[c.field] = None
                    continue
                if sub_meta is None:
                    state = "null" if isinstance(meta, dict) and c.field in meta else "missing"
                    raise Violation(
                        f"{field_label(sub_field)} is {state} (the header says the file has "
                        "this model)"
                    )
            if sub_meta is None and c.optional:
                stray = sorted(k for k in arrays if k.startswith(prefix + c.prefix))
                if stray:
                    raise Violation(
                        f"unexpected member {stray[0]!r} ({field_label(sub_field)} is null)"
                    )
                parts[c.field] = None
                continue
            if sub_meta is None:
                raise Violation(f"{field_label(sub_field)} is missing")
            parts[c.field] = c.schema._check(
                arrays, sub_meta, path, prefix + c.prefix, sub_field, {}
            )
        checked = CheckedFile(out, checked_meta, dims, parts, path, prefix, field)
        for r in self.rules:
            problem = r.fn(checked)
            if problem:
                raise Violation(problem)
        return checked

    @staticmethod
    def _shape(m: Member, dims) -> str:
        names = ", ".join(str(e) for e in m.shape) + ("," if len(m.shape) == 1 else "")
        if all(isinstance(e, int) or e in dims for e in m.shape):
            sizes = tuple(dims[e] if isinstance(e, str) else e for e in m.shape)
            if any(isinstance(e, str) for e in m.shape):
                return f"expected shape ({names}) = {sizes}"
            return f"expected shape {sizes}"
        return f"expected shape ({names})"

    def _member(self, m: Member, name: str, a: np.ndarray, dims: dict) -> np.ndarray:
        allowed = m.dtypes()
        if not any(a.dtype.kind == d.kind and a.dtype.itemsize == d.itemsize for d in allowed):
            want = " or ".join(str(d) for d in allowed)
            raise Violation(f"member {name!r} has dtype {a.dtype}, expected {want}")
        if not a.dtype.isnative:
            a = a.astype(a.dtype.newbyteorder("="))
        if a.ndim != len(m.shape):
            raise Violation(f"member {name!r} has shape {a.shape}, {self._shape(m, dims)}")
        for e, size in zip(m.shape, a.shape, strict=True):
            if isinstance(e, int):
                ok = size == e
            elif e in dims:
                ok = size == dims[e]
            else:
                spec = self.dims[e]
                if not spec.contains(size):
                    raise Violation(
                        f"member {name!r} has shape {a.shape}: dimension {e} = {size} is not "
                        f"{spec.describe()}"
                    )
                dims[e] = size
                ok = True
            if not ok:
                raise Violation(f"member {name!r} has shape {a.shape}, {self._shape(m, dims)}")
        m.values.check_array(a, name)
        for c in m.constraints:
            c.check(a, name)
        return a
