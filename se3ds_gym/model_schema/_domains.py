"""Domains of model-file values: what a header field or every element of a member may hold.

Each domain has ``describe()`` (the bound, in words) and ``check(value, name)`` (a header
value: returns it normalised, raises :class:`Violation` naming the field); :class:`Real`,
:class:`Int` and :class:`Bool` also have ``check_array(array, name)`` (every element of a
member) and the default ``dtype`` of a member.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from se3ds_gym.demonstration import POS_UNITS

__all__ = [
    "DURATION",
    "MAX_TIME_S",
    "MIN_TIME_S",
    "POSITION",
    "POSITION_LIMIT",
    "POS_UNIT",
    "AnyOf",
    "Bool",
    "Choice",
    "Field",
    "Int",
    "ListOf",
    "MapOf",
    "Nullable",
    "Real",
    "Record",
    "Text",
    "Validated",
    "Violation",
]

#: Largest absolute position coordinate a model file may hold (demo units): far beyond any
#: workspace, and small enough that squares and products of positions stay finite.
POSITION_LIMIT = 1e9
#: Shortest and longest duration (s) a model file may hold (time steps, time scales).
MIN_TIME_S = 1e-9
MAX_TIME_S = 1e9


class Violation(Exception):
    """A broken bound; the message names the member or field (the file is added by
    :meth:`se3ds_gym.model_schema.Schema.check`)."""


def num(x: float) -> str:
    return f"{x:.6g}"


def field_label(name: str) -> str:
    return f"header field {name!r}"


def shown(value) -> str:
    """``repr(value)``, cut to 60 characters."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def join(base: str, name: str) -> str:
    return f"{base}.{name}" if base else name


def index_of(mask: np.ndarray) -> str:
    idx = np.unravel_index(int(np.argmax(mask)), mask.shape) if mask.ndim else ()
    return "[" + ", ".join(str(int(i)) for i in idx) + "]"


@dataclass(frozen=True)
class Real:
    """Real numbers in an interval: ``gt`` / ``ge`` lower, ``lt`` / ``le`` upper bound (None:
    unbounded). Finite unless a bound is infinite (``le=math.inf`` admits ``+inf``); NaN only
    with ``nan=True``. For a member: dtype float64 unless the member says otherwise."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    nan: bool = False
    dtype = "float64"

    def __post_init__(self):
        if (self.gt is not None and self.ge is not None) or (
            self.lt is not None and self.le is not None
        ):
            raise ValueError("Real: give at most one lower (gt, ge) and one upper (lt, le) bound")

    def describe(self) -> str:
        text = "a number" if self.le == math.inf or self.ge == -math.inf else "a finite number"
        lo = hi = None
        if self.gt is not None or self.ge is not None:
            lo = (self.gt, "(", ">") if self.gt is not None else (self.ge, "[", ">=")
        if self.lt is not None or self.le is not None:
            hi = (self.lt, ")", "<") if self.lt is not None else (self.le, "]", "<=")
        if lo and hi:
            text += f" in {lo[1]}{num(lo[0])}, {num(hi[0])}{hi[1]}"
        elif lo or hi:
            b = lo or hi
            text += f" {b[2]} {num(b[0])}"
        return text + (" or NaN" if self.nan else "")

    def contains(self, a):
        a = np.asarray(a, dtype=np.float64)
        ok = np.isfinite(a)
        if self.le == math.inf:
            ok |= a == math.inf
        if self.ge == -math.inf:
            ok |= a == -math.inf
        for bound, op in ((self.gt, np.greater), (self.ge, np.greater_equal),
                          (self.lt, np.less), (self.le, np.less_equal)):  # fmt: skip
            if bound is not None:
                ok &= op(a, bound)
        if self.nan:
            ok |= np.isnan(a)
        return ok

    def check(self, value, name: str):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise Violation(f"{field_label(name)} must be {self.describe()}, got {shown(value)}")
        try:
            v = float(value)
        except OverflowError:  # a JSON integer beyond the float range
            v = math.inf if value > 0 else -math.inf
        if not bool(self.contains(v)):
            raise Violation(f"{field_label(name)} must be {self.describe()}, got {shown(value)}")
        return v

    def check_array(self, a: np.ndarray, name: str) -> None:
        ok = self.contains(a)
        if not np.all(ok):
            bad = ~ok
            v = a[np.unravel_index(int(np.argmax(bad)), a.shape)] if a.ndim else a[()]
            raise Violation(
                f"member {name!r} holds {float(v)!r} at {index_of(bad)}, expected "
                f"{self.describe()} in every element"
            )


@dataclass(frozen=True)
class Int:
    """Integers in ``[ge, le]`` (None: unbounded); JSON booleans are not integers. For a member:
    dtype int64 unless the member says otherwise."""

    ge: int | None = None
    le: int | None = None
    dtype = "int64"

    def describe(self) -> str:
        if self.ge is not None and self.le is not None:
            return f"an integer in [{self.ge}, {self.le}]"
        if self.ge is not None:
            return f"an integer >= {self.ge}"
        if self.le is not None:
            return f"an integer <= {self.le}"
        return "an integer"

    def contains(self, v) -> bool:
        return (self.ge is None or v >= self.ge) and (self.le is None or v <= self.le)

    def check(self, value, name: str):
        if isinstance(value, bool) or not isinstance(value, int) or not self.contains(value):
            raise Violation(f"{field_label(name)} must be {self.describe()}, got {shown(value)}")
        return int(value)

    def check_array(self, a: np.ndarray, name: str) -> None:
        bad = np.zeros(a.shape, dtype=bool)
        if self.ge is not None:
            bad |= a < self.ge
        if self.le is not None:
            bad |= a > self.le
        if np.any(bad):
            v = int(a[np.unravel_index(int(np.argmax(bad)), a.shape)] if a.ndim else a[()])
            raise Violation(
                f"member {name!r} holds {v} at {index_of(bad)}, expected {self.describe()} in "
                "every element"
            )


@dataclass(frozen=True)
class Bool:
    """``true`` or ``false`` (for a member: dtype bool)."""

    dtype = "bool"

    def describe(self) -> str:
        return "a boolean"

    def check(self, value, name: str):
        if not isinstance(value, bool):
            raise Violation(f"{field_label(name)} must be a boolean, got {shown(value)}")
        return value

    def check_array(self, a, name) -> None:
        return None


@dataclass(frozen=True)
class Choice:
    """One of a closed set of values (compared with their type: ``1`` is not ``True``)."""

    values: tuple

    def __init__(self, values):
        object.__setattr__(self, "values", tuple(values))

    def describe(self) -> str:
        return f"one of {sorted(self.values, key=repr)}"

    def check(self, value, name: str):
        if not any(type(value) is type(v) and value == v for v in self.values):
            raise Violation(f"{field_label(name)} must be {self.describe()}, got {shown(value)}")
        return value


@dataclass(frozen=True)
class Text:
    """A string of at most ``max_len`` characters, matching ``pattern`` (a full match) if
    given."""

    max_len: int = 256
    pattern: str | None = None

    def describe(self) -> str:
        what = f"a string of at most {self.max_len} characters"
        return what + (f" matching {self.pattern!r}" if self.pattern else "")

    def check(self, value, name: str):
        if (
            not isinstance(value, str)
            or len(value) > self.max_len
            or (self.pattern is not None and re.fullmatch(self.pattern, value) is None)
        ):
            raise Violation(f"{field_label(name)} must be {self.describe()}, got {shown(value)}")
        return value


@dataclass(frozen=True)
class Nullable:
    """``null`` or a value of ``inner``."""

    inner: Any

    def describe(self) -> str:
        return f"null or {self.inner.describe()}"

    def check(self, value, name: str):
        return None if value is None else self.inner.check(value, name)


@dataclass(frozen=True)
class ListOf:
    """A list of ``min_len`` to ``max_len`` items of ``item``."""

    item: Any
    min_len: int = 0
    max_len: int = 1024

    def describe(self) -> str:
        return f"a list of {self.min_len} to {self.max_len} items ({self.item.describe()})"

    def check(self, value, name: str):
        if not isinstance(value, list) or not self.min_len <= len(value) <= self.max_len:
            n = f"{len(value)} items" if isinstance(value, list) else shown(value)
            raise Violation(f"{field_label(name)} must be {self.describe()}, got {n}")
        return [self.item.check(v, f"{name}[{i}]") for i, v in enumerate(value)]


@dataclass(frozen=True)
class MapOf:
    """A JSON object of at most ``max_len`` entries, keys of ``key``, values of ``value``."""

    value: Any
    key: Any = Text(max_len=64)
    max_len: int = 256

    def describe(self) -> str:
        return f"an object of at most {self.max_len} entries"

    def check(self, value, name: str):
        if not isinstance(value, dict) or len(value) > self.max_len:
            n = f"{len(value)} entries" if isinstance(value, dict) else shown(value)
            raise Violation(f"{field_label(name)} must be {self.describe()}, got {n}")
        return {
            self.key.check(k, f"{name} (a key)"): self.value.check(v, join(name, k))
            for k, v in value.items()
        }


@dataclass(frozen=True)
class Field:
    """A header entry: its name and domain.

    Attributes
    ----------
    name : str
    domain : domain
        :class:`Real`, :class:`Int`, :class:`Bool`, :class:`Choice`, :class:`Text`,
        :class:`Nullable`, :class:`ListOf`, :class:`MapOf`, :class:`Record`, :class:`AnyOf` or
        :class:`Validated`.
    dim : str or None
        The symbolic dimension this (integer) field sizes.
    default : object
        The value of an absent field (files written before it existed); without one, an absent
        field is refused.
    """

    name: str
    domain: Any
    dim: str | None = None
    default: Any = field(default=..., repr=False)


@dataclass(frozen=True)
class Record:
    """A JSON object with the given :class:`Field` entries (``extra=True`` keeps others
    unchecked; by default they are refused)."""

    fields: tuple[Field, ...]
    extra: bool = False

    def describe(self) -> str:
        return "an object with the entries " + ", ".join(repr(f.name) for f in self.fields)

    def check(self, value, name: str, *, owned=()):
        if not isinstance(value, dict):
            where = field_label(name) if name else "the header meta"
            raise Violation(f"{where} must be a JSON object, got {type(value).__name__}")
        out = {}
        for f in self.fields:
            full = join(name, f.name)
            if f.name in value:
                out[f.name] = f.domain.check(value[f.name], full)
            elif f.default is not ...:
                out[f.name] = f.default
            else:
                raise Violation(f"{field_label(full)} is missing")
        known = {f.name for f in self.fields} | set(owned)
        extra = sorted(k for k in value if k not in known)
        if extra and not self.extra:
            where = field_label(name) if name else "the header"
            raise Violation(f"{where} has an unexpected entry {extra[0]!r}")
        for k in extra:
            out[k] = value[k]
        return out


@dataclass(frozen=True)
class AnyOf:
    """A value of the first of ``options`` that accepts it."""

    options: tuple

    def __init__(self, *options):
        object.__setattr__(self, "options", options)

    def describe(self) -> str:
        return " or ".join(o.describe() for o in self.options)

    def check(self, value, name: str):
        for o in self.options:
            try:
                return o.check(value, name)
            except Violation:
                pass
        raise Violation(f"{field_label(name)} must be {self.describe()}, got {shown(value)}")


@dataclass(frozen=True)
class Validated:
    """A value checked by ``fn(value) -> normalised value``, which raises ``ValueError``,
    ``TypeError`` or ``KeyError`` naming the problem (e.g. an estimator's hyperparameter
    check); ``description`` says what the value is."""

    fn: Callable[[Any], Any]
    description: str

    def describe(self) -> str:
        return self.description

    def check(self, value, name: str):
        try:
            return self.fn(value)
        except (ValueError, TypeError, KeyError) as exc:
            raise Violation(f"{field_label(name)} is not {self.description} ({exc})") from None


#: Positions and position means (demo units).
POSITION = Real(ge=-POSITION_LIMIT, le=POSITION_LIMIT)
#: Time steps and time scales (s).
DURATION = Real(ge=MIN_TIME_S, le=MAX_TIME_S)
#: The unit of positions (:data:`se3ds_gym.POS_UNITS`).
POS_UNIT = Choice(sorted(POS_UNITS))
