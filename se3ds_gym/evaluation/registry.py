"""The registry of policies the eval script can compare.

An entry names an estimator class by a lazy import string (``"module:Class"``) and the
hyperparameters it is built with, so adding a policy is one entry and the registry can be
imported without importing torch or cvxpy. Any ``"module:Class"`` string is accepted wherever a
registered name is, for policies that live outside this package.

A policy class must follow the scikit-learn estimator contract of the project:
``Class(**params)``, ``fit(demos) -> self``, ``predict(pos, quat) -> (lin_vel, ang_vel)`` (world
frame, position unit/s and rad/s, batched) and an ``n_params_`` attribute after ``fit``; an
optional ``gamma(pos, quat) -> (B, K)`` (mixing weights) is plotted when present. A class whose
hyperparameters can be invalid defines ``check_params()``, which validates them without fitting
(raising ``ValueError`` or ``TypeError`` naming the parameter); :func:`check_policies` calls it
before any fit starts.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

from se3ds_gym.evaluation.errors import EvaluationError, UnknownNameError

__all__ = [
    "POLICY_REGISTRY",
    "PolicySpec",
    "check_policies",
    "parse_param_overrides",
    "register_policy",
    "resolve_policy",
]


@dataclass(frozen=True)
class PolicySpec:
    """How to build one policy.

    Attributes
    ----------
    name : str
        Name in tables and file names.
    target : str
        ``"module:Class"`` of the estimator.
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
        """Import and return the estimator class (raises :class:`EvaluationError` if absent)."""
        module, _, attr = self.target.partition(":")
        try:
            mod = importlib.import_module(module)
        except ImportError as exc:
            raise EvaluationError(
                f"policy {self.name!r}: cannot import module {module!r} ({exc})"
            ) from None
        try:
            return getattr(mod, attr)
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


_REGISTRY: dict[str, PolicySpec] = {}

#: Read-only view of the registered policies, by name.
POLICY_REGISTRY: Mapping[str, PolicySpec] = MappingProxyType(_REGISTRY)


def register_policy(
    name: str,
    target: str,
    params: Mapping | None = None,
    description: str = "",
    *,
    warmup_fit: bool = False,
    cost: float = 1.0,
) -> PolicySpec:
    """Register (or replace) a policy under ``name`` and return its spec."""
    spec = PolicySpec(name, target, params or {}, description, warmup_fit, cost)
    _REGISTRY[name] = spec
    return spec


register_policy(
    "se3-lpvds",
    "policies:SE3LPVDS",
    description="SE(3) LPV-DS: one mixture gating position and orientation (the paper's method)",
    warmup_fit=True,
)
register_policy(
    "decoupled-se3ds",
    "policies:DecoupledSE3DS",
    description="LPV-DS on position and Quaternion-DS on orientation, independent mixtures",
    warmup_fit=True,
)
register_policy(
    "clf-se3ds",
    "policies:CLFSE3DS",
    description="kernel regression made stable by a learned non-quadratic Lyapunov function",
    warmup_fit=True,
)
register_policy(
    "node",
    "baselines:NODEPolicy",
    # The eval script shows its own progress bar; NODE's would interleave with it.
    {"progress": False},
    description="neural-ODE baseline (torch), trained on trajectory windows",
    # A fit takes minutes where the LPV-DS fits take seconds.
    cost=100.0,
)


def resolve_policy(name: str) -> PolicySpec:
    """The spec of a registered name, or of a ``"module:Class"`` string."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    if ":" in name:
        return PolicySpec(name.rsplit(":", 1)[1], name)
    raise UnknownNameError(
        f"unknown policy {name!r}; registered policies: {', '.join(_REGISTRY)} "
        "(or give 'module:Class')"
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
        raise UnknownNameError(f"no policy given; registered policies: {', '.join(_REGISTRY)}")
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
