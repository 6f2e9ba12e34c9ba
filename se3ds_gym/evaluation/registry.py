"""The policies the eval script can compare: found through entry points.

A policy is an estimator class declared in the entry-point group ``se3ds_gym.policies``
(:data:`ENTRY_POINT_GROUP`) of an installed distribution, under the name the eval script
knows it by. This package declares its own in its ``pyproject.toml``; a third-party package
adds one the same way, with no change here::

    [project.entry-points."se3ds_gym.policies"]
    my-policy = "mypkg.policy:MyPolicy"

This module keeps what the eval script needs to know about the package's own policies beyond
their classes (a description, constructor arguments, whether to warm up, a relative cost), by
name; it names no class and imports no policy module. A class is loaded when a policy is built,
so that resolving names and listing them imports neither torch nor cvxpy. A ``"module:Class"``
string is accepted wherever a name is: a user's explicit request for a class that is not
declared anywhere.

When the package's installed metadata is missing or stale (a source tree used without being
installed, or an install older than one of the entry points), the package's own names are
not found: resolving one raises :class:`~se3ds_gym.evaluation.errors.EvaluationError` saying
to reinstall the package.

A policy class must follow the scikit-learn estimator contract of the project:
``Class(**params)``, ``fit(demos) -> self``, ``predict(pos, quat) -> (lin_vel, ang_vel)`` (world
frame, position unit/s and rad/s, batched) and an ``n_params_`` attribute after ``fit``; an
optional ``gamma(pos, quat) -> (B, K)`` (mixing weights) is plotted when present. A class whose
hyperparameters can be invalid defines ``check_params()``, which validates them without fitting
(raising ``ValueError`` or ``TypeError`` naming the parameter); :func:`check_policies` calls it
before any fit starts.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from types import MappingProxyType

from se3ds_gym.evaluation.errors import EvaluationError, UnknownNameError

__all__ = [
    "ENTRY_POINT_GROUP",
    "POLICY_REGISTRY",
    "PolicySpec",
    "check_policies",
    "parse_param_overrides",
    "resolve_policy",
    "stale_metadata_note",
]

#: The entry-point group of policies: entry-point name -> ``"module:Class"`` of the estimator.
ENTRY_POINT_GROUP = "se3ds_gym.policies"


@dataclass(frozen=True)
class PolicySpec:
    """How to build one policy.

    Attributes
    ----------
    name : str
        Name in tables and file names.
    target : str
        ``"module:Class"`` of the estimator: the value of its entry point, or the string a
        user gave.
    params : mapping
        Keyword arguments of the constructor.
    description : str
        One line for ``--list-policies``.
    warmup_fit : bool
        Fit once, untimed, before the first timed fit of the process: for estimators whose
        first fit also loads compiled kernels and solver modules (seconds), which would
        otherwise be counted as fit time. Leave False when a fit is expensive.
    cost : float
        Relative cost of one evaluation unit of this policy (> 0). Parallel runs submit the
        most expensive units first, so that a long fit does not start last while the other
        workers sit idle; results do not depend on it.
    """

    name: str
    target: str
    params: Mapping = field(default_factory=dict)
    description: str = ""
    warmup_fit: bool = False
    cost: float = 1.0

    def __post_init__(self) -> None:
        if ":" not in self.target:
            raise ValueError(f"PolicySpec.target must be 'module:Class', got {self.target!r}")
        if not self.cost > 0:
            raise ValueError(f"PolicySpec.cost must be > 0, got {self.cost!r}")
        object.__setattr__(self, "params", MappingProxyType(dict(self.params)))

    def __reduce__(self):
        # The read-only params view cannot be pickled; worker processes get a plain dict.
        return (
            PolicySpec,
            (self.name, self.target, dict(self.params), self.description, self.warmup_fit,
             self.cost),
        )  # fmt: skip

    def load_class(self):
        """Import and return the estimator class (raises :class:`EvaluationError` if absent).

        The class is loaded as an entry point of :data:`ENTRY_POINT_GROUP` with the value
        ``target`` is: the same in the main process and in every worker, which receive the
        spec and not the installed metadata.
        """
        module, _, attr = self.target.partition(":")
        match = EntryPoint.pattern.match(self.target)
        if match is None or not match.group("attr") or match.group("extras"):
            raise EvaluationError(
                f"policy {self.name!r}: {self.target!r} is not a 'module:Class' string"
            )
        try:
            return EntryPoint(self.name, self.target, ENTRY_POINT_GROUP).load()
        except ImportError as exc:
            raise EvaluationError(
                f"policy {self.name!r}: cannot import module {module!r} ({exc})"
            ) from None
        except AttributeError:
            raise EvaluationError(
                f"policy {self.name!r}: module {module!r} has no attribute {attr!r} "
                "(not implemented yet?)"
            ) from None

    def with_params(self, **overrides) -> PolicySpec:
        """A copy with some constructor arguments replaced."""
        return PolicySpec(
            self.name, self.target, {**self.params, **overrides}, self.description,
            self.warmup_fit, self.cost,
        )  # fmt: skip

    def make(self):
        """A new, unfitted estimator: ``Class(**params)``, with the nested parameters of
        parameter objects (``"prior__agreement_power"``, scikit-learn's ``__`` syntax) set
        through ``set_params`` afterwards."""
        plain = {k: v for k, v in self.params.items() if "__" not in k}
        nested = {k: v for k, v in self.params.items() if "__" in k}
        estimator = self.load_class()(**plain)
        if nested:
            estimator.set_params(**nested)
        return estimator


@dataclass(frozen=True)
class _Settings:
    """What the eval script knows of one of the package's own policies besides its class."""

    description: str
    params: Mapping = field(default_factory=dict)
    warmup_fit: bool = False
    cost: float = 1.0


#: The package's own policies, by entry-point name (their classes: ``pyproject.toml``).
_OWN: dict[str, _Settings] = {
    "se3-lpvds": _Settings(
        "SE(3) LPV-DS: one mixture gating position and orientation (the paper's method)",
        warmup_fit=True,
    ),
    "decoupled-se3ds": _Settings(
        "LPV-DS on position and Quaternion-DS on orientation, independent mixtures",
        warmup_fit=True,
    ),
    "clf-se3ds": _Settings(
        "kernel regression made stable by a learned non-quadratic Lyapunov function",
        warmup_fit=True,
    ),
    "node": _Settings(
        "neural-ODE baseline (torch), trained on trajectory windows",
        # The eval script shows its own progress bar; NODE's would interleave with it.
        {"progress": False},
        # A fit takes minutes where the LPV-DS fits take seconds.
        cost=100.0,
    ),
}


@functools.cache
def _installed() -> dict[str, tuple[EntryPoint, ...]]:
    """The entry points of :data:`ENTRY_POINT_GROUP`, by name (one per distribution that
    declares the name): the package's own first, in :data:`_OWN`'s order, then the others by
    name. Read once per process."""
    found: dict[str, list[EntryPoint]] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, []).append(ep)
    order = [n for n in _OWN if n in found] + sorted(n for n in found if n not in _OWN)
    return {n: tuple(found[n]) for n in order}


def _distribution(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return f"{dist.name} {dist.version}" if dist is not None else "an installed distribution"


def _spec(name: str, eps: tuple[EntryPoint, ...]) -> PolicySpec:
    if len({ep.value for ep in eps}) > 1:
        declared = "; ".join(f"{_distribution(ep)}: {ep.value!r}" for ep in eps)
        raise EvaluationError(
            f"policy {name!r} is declared by several installed distributions ({declared}); "
            f"uninstall one, or give the class as 'module:Class'"
        )
    ep = eps[0]
    own = _OWN.get(name)
    if own is None:
        return PolicySpec(name, ep.value, description=f"(from {_distribution(ep)})")
    return PolicySpec(name, ep.value, own.params, own.description, own.warmup_fit, own.cost)


def stale_metadata_note() -> str | None:
    """None when an entry point of each of the package's own policies is installed; else a
    message naming the missing ones and saying to reinstall the package."""
    missing = [n for n in _OWN if n not in _installed()]
    return _stale_hint(missing) if missing else None


def _stale_hint(missing: Sequence[str]) -> str:
    return (
        f"no entry point of se3ds-gym's own {', '.join(map(repr, missing))} is installed in "
        f"the group {ENTRY_POINT_GROUP!r}: the package's installed metadata is missing or "
        "stale (a source tree used without installing it, or an install older than the "
        "entry point); reinstall the package (`pip install -e .` in its source tree, or "
        "`make install`)"
    )


class _Registry(Mapping):
    """Read-only view of the installed policies: name -> :class:`PolicySpec`."""

    def __getitem__(self, name: str) -> PolicySpec:
        return _spec(name, _installed()[name])

    def __iter__(self) -> Iterator[str]:
        return iter(_installed())

    def __len__(self) -> int:
        return len(_installed())

    def __repr__(self) -> str:
        return f"POLICY_REGISTRY({', '.join(self)})"


#: Read-only view of the policies found through :data:`ENTRY_POINT_GROUP`, by name.
POLICY_REGISTRY: Mapping[str, PolicySpec] = _Registry()


def _known() -> str:
    names = ", ".join(_installed()) or "none"
    note = stale_metadata_note()
    return f"{names} ({note})" if note else names


def resolve_policy(name: str) -> PolicySpec:
    """The spec of an installed policy's name, or of a ``"module:Class"`` string.

    Raises
    ------
    UnknownNameError
        A name that is neither installed nor ``"module:Class"`` (the message lists the
        installed ones).
    EvaluationError
        One of the package's own names whose entry point is not installed (stale metadata:
        the message says to reinstall), or a name that two distributions declare.
    """
    installed = _installed()
    if name in installed:
        return _spec(name, installed[name])
    if name in _OWN:
        raise EvaluationError(f"policy {name!r}: {_stale_hint([name])}")
    if ":" in name:
        return PolicySpec(name.rsplit(":", 1)[1], name)
    raise UnknownNameError(
        f"unknown policy {name!r}; registered policies: {_known()} (or give 'module:Class')"
    )


def parse_param_overrides(items: Sequence[str]) -> dict[str, dict]:
    """Parse ``"policy.key=value"`` strings into ``{policy: {key: value}}``.

    ``value`` is read as JSON when it parses (numbers, booleans, lists, quoted strings) and
    kept as a string otherwise.
    """
    out: dict[str, dict] = {}
    for item in items:
        lhs, eq, value = item.partition("=")
        policy, dot, key = lhs.partition(".")
        if not (eq and dot and policy and key):
            raise EvaluationError(
                f"bad parameter override {item!r}; expected POLICY.KEY=VALUE, e.g. node.n_iter=500"
            )
        try:
            val = json.loads(value)
        except json.JSONDecodeError:
            val = value
        out.setdefault(policy, {})[key] = val
    return out


def check_policies(
    names: Sequence[str], overrides: Mapping[str, Mapping] | None = None
) -> list[PolicySpec]:
    """Resolve policy names, apply overrides and check each class can be built.

    Raises
    ------
    UnknownNameError
        An unknown name (the message lists the registered ones), a duplicate, or an override
        for a policy that is not selected.
    EvaluationError
        A policy whose class cannot be imported, whose constructor rejects the parameters, or
        whose ``check_params()`` rejects them.
    """
    names = list(names)
    if not names:
        raise UnknownNameError(f"no policy given; registered policies: {_known()}")
    specs = [resolve_policy(n) for n in names]
    seen = [s.name for s in specs]
    dup = sorted({n for n in seen if seen.count(n) > 1})
    if dup:
        raise UnknownNameError(f"policy name(s) given twice: {', '.join(dup)}")
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(seen))
    if unknown:
        raise UnknownNameError(
            f"parameter override(s) for policies not selected: {', '.join(unknown)}; "
            f"selected: {', '.join(seen)}"
        )
    out = []
    for s in specs:
        s = s.with_params(**overrides.get(s.name, {}))
        s.load_class()
        try:
            estimator = s.make()
        except (TypeError, ValueError, AttributeError) as exc:
            raise EvaluationError(
                f"policy {s.name!r}: bad parameters {dict(s.params)} ({exc})"
            ) from None
        check = getattr(estimator, "check_params", None)
        if callable(check):
            try:
                check()
            except (TypeError, ValueError) as exc:
                raise EvaluationError(f"policy {s.name!r}: bad parameter: {exc}") from None
        out.append(s)
    return out
