"""Model files of the mixture-gated LPV systems: one table of learned state drives save and load.

:data:`LEARNED_ARRAYS` lists every learned array: its row of the file's schema
(:class:`se3ds_gym.model_schema.Member`: name, shape in the model's dimensions ``k``
(components) and ``d`` (gating dimension, 3 per modelled block), value range, constraints),
the block that has it and where it lives on the estimator. :data:`LEARNED_META` lists the
learned header fields the same way (:class:`se3ds_gym.model_schema.Field` rows with the
estimator attribute and the JSON encoding). The header's ``params`` are the hyperparameters,
checked by the estimator's own ``check_params``.

:meth:`ModelFileMixin.save` writes exactly these; :meth:`ModelFileMixin.load` checks the file
against the kind's schema (:meth:`ModelFileMixin.file_schema`) before anything is built, then
restores exactly these and re-checks that they describe a stable model
(:mod:`policies._validity`), that ``n_params`` is the model's count, and that the model's
twist is finite on its demos' box scaled by 100
(:func:`se3ds_gym.model_schema.check_finite_predictions`).

A model moved to a new goal (``with_attractor``, :mod:`policies._move`) adds the header field
``moved`` (true) and the members ``move_delta`` (3,) and ``move_rotvec`` (3,) (its
:class:`policies._move.GoalMove`; the attractor arrays hold the new goal); the warp is derived
again from them and the fitted state, the goal must lie in the demos' box scaled by 2, and the
loaded model must pass :func:`policies.check_stability` as ``with_attractor`` requires. Every
other file has neither (a missing ``moved`` reads as false), so the layout is file version 1,
unchanged since the first release: older files load as they did.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from policies._mixture import Mixture
from policies._move import CERTIFY_STATES, GoalMove, goal_outside
from policies._validity import check_loaded_model
from se3ds_gym.errors import ModelFileError
from se3ds_gym.model_file import load_model_file, save_model_file
from se3ds_gym.model_schema import (
    DURATION,
    POS_UNIT,
    POSITION,
    Bool,
    CheckedFile,
    Choice,
    Field,
    Int,
    MapOf,
    Member,
    Ordered,
    PositiveDefinite,
    Real,
    Rule,
    Schema,
    SumsTo,
    Text,
    UnitNorm,
    Validated,
    check_finite_predictions,
)

__all__ = [
    "FILE_VERSION",
    "LEARNED_ARRAYS",
    "LEARNED_META",
    "LearnedArray",
    "LearnedField",
    "ModelFileMixin",
]

FILE_VERSION = 1
#: Most mixture components a file may declare (the clustering sees at most 1000 samples).
MAX_COMPONENTS = 1024
#: Largest absolute entry of a stored covariance ((demo unit)^2 and rad^2).
COVARIANCE_LIMIT = 1e18
#: Largest absolute entry of a stored system matrix, 1/s.
RATE_LIMIT = 1e9
#: Largest absolute entry of a stored Lyapunov matrix (the fit's have eigenvalues in
#: [1, 100]).
LYAPUNOV_LIMIT = 1e6


@dataclass(frozen=True)
class LearnedArray(Member):
    """A learned array: its row of the file's schema (:class:`se3ds_gym.model_schema.Member`)
    and its place.

    Attributes
    ----------
    block : {"position", "orientation"} or None
        The block that has the array (None: every model).
    owner : {"mixture", "model"}
        ``"mixture"``: the :class:`policies._mixture.Mixture` field ``name`` of ``mixture_``;
        ``"model"``: the estimator attribute ``name + "_"``.
    absent : callable or None
        ``absent(k)``: the value held by a model without ``block`` (not written to files).
    """

    block: str | None = None
    owner: str = "model"
    absent: Callable[[int], np.ndarray] | None = None


@dataclass(frozen=True)
class LearnedField(Field):
    """A learned header field: its row of the file's schema
    (:class:`se3ds_gym.model_schema.Field`), the estimator attribute that holds it, and its
    JSON encoding and decoding (of the checked value)."""

    attr: str = ""
    encode: Callable = lambda v: v
    decode: Callable = lambda v: v


def _no_means(k):
    return np.zeros((k, 0))


def _no_systems(k):
    return np.zeros((k, 3, 3))


def _no_lyapunov(k):
    return np.eye(3)


_COVARIANCE = Real(ge=-COVARIANCE_LIMIT, le=COVARIANCE_LIMIT)
_RATE = Real(ge=-RATE_LIMIT, le=RATE_LIMIT)
_LYAPUNOV = Real(ge=-LYAPUNOV_LIMIT, le=LYAPUNOV_LIMIT)
_SPD = (PositiveDefinite(),)

LEARNED_ARRAYS: tuple[LearnedArray, ...] = (
    LearnedArray("weights", ("k",), Real(gt=0.0, le=1.0), (SumsTo(1.0),), owner="mixture"),
    LearnedArray("covariances", ("k", "d", "d"), _COVARIANCE, _SPD, owner="mixture"),
    LearnedArray("attractor_pos", (3,), POSITION),
    LearnedArray("attractor_quat", (4,), Real(), (UnitNorm(),)),
    LearnedArray("pos_bounds", (2, 3), POSITION, (Ordered(),)),
    LearnedArray("means_pos", ("k", 3), POSITION, block="position", owner="mixture",
                 absent=_no_means),
    LearnedArray("A_pos", ("k", 3, 3), _RATE, block="position", absent=_no_systems),
    LearnedArray("P_pos", (3, 3), _LYAPUNOV, _SPD, block="position", absent=_no_lyapunov),
    LearnedArray("means_quat", ("k", 4), Real(), (UnitNorm(),), block="orientation",
                 owner="mixture", absent=_no_means),
    LearnedArray("A_quat", ("k", 3, 3), _RATE, block="orientation", absent=_no_systems),
    LearnedArray("P_quat", (3, 3), _LYAPUNOV, _SPD, block="orientation", absent=_no_lyapunov),
)  # fmt: skip

#: Learned header fields (after ``params``, the hyperparameters).
LEARNED_META: tuple[LearnedField, ...] = (
    LearnedField("n_components", Int(ge=1, le=MAX_COMPONENTS), dim="k", attr="n_components_",
                 encode=int),
    LearnedField("background", Bool(), attr="background_", encode=bool),
    LearnedField("n_params", Int(ge=0), attr="n_params_", encode=int),
    LearnedField("time_scale", DURATION, attr="time_scale_", encode=float),
    LearnedField("dt", DURATION, attr="dt_", encode=float),
    LearnedField("pos_unit", POS_UNIT, attr="pos_unit_", encode=str),
    LearnedField("frame", Text(), attr="frame_", encode=str),
    LearnedField("solver_status", MapOf(Text(), max_len=16), attr="solver_status_", encode=dict),
    LearnedField(
        "bic",
        MapOf(Real(), key=Text(max_len=6, pattern="[0-9]+"), max_len=MAX_COMPONENTS),
        attr="bic_",
        encode=lambda b: {str(k): float(v) for k, v in b.items()},
        decode=lambda b: {int(k): v for k, v in b.items()},
    ),
    LearnedField(
        "training_mse",
        MapOf(Real(ge=0.0), key=Choice(("position", "orientation")), max_len=2),
        attr="training_mse_",
        encode=dict,
    ),
)  # fmt: skip


def _dt_within_time_scale(c: CheckedFile) -> str | None:
    if c.meta["dt"] <= c.meta["time_scale"]:
        return None
    return (
        f"{c.field_label('dt')} = {c.meta['dt']:.6g} s must be <= "
        f"{c.field_label('time_scale')} = {c.meta['time_scale']:.6g} s (the median demo step "
        "is shorter than the mean demo duration)"
    )


def _hyperparameters(cls) -> Validated:
    """The header's ``params``: keyword arguments of ``cls`` that pass its ``check_params``."""

    def check(params):
        if not isinstance(params, dict):
            raise TypeError(f"expected a JSON object, got {type(params).__name__}")
        params = dict(params)
        if "convergence_horizon" in cls().get_params() and "convergence_horizon" not in params:
            # written before the horizon floor existed: the model it was fitted as
            params["convergence_horizon"] = None
        cls(**params).check_params()
        return params

    return Validated(check, f"valid {cls.__name__} hyperparameters")


def _moved(meta) -> bool:
    return bool(meta["moved"])


#: The members of a moved model (:mod:`policies._move`).
MOVE_ARRAYS: tuple[Member, ...] = (
    Member("move_delta", (3,), POSITION, when=_moved),
    Member("move_rotvec", (3,), Real(ge=-math.pi, le=math.pi), when=_moved),
)
#: The header field that says whether the file has them (absent: false).
MOVE_FIELD = Field("moved", Bool(), default=False)


def _move_within_bounds(c: CheckedFile) -> str | None:
    if not c.meta["moved"]:
        return None
    angle = float(np.linalg.norm(c.arrays["move_rotvec"]))
    if not angle <= math.pi * (1 + 1e-9):
        return (
            f"{c.member_label('move_rotvec')} has norm {angle:.6g}, must be <= pi (the shorter "
            "rotation)"
        )
    problem = goal_outside(c.arrays["pos_bounds"], c.arrays["attractor_pos"])
    if problem:
        return f"{c.member_label('attractor_pos')} of a moved model: {problem}"
    return None


@functools.cache
def _schema(cls) -> Schema:
    return Schema(
        members=(*cls._learned_arrays(), *MOVE_ARRAYS),
        fields=(Field("params", _hyperparameters(cls)), *LEARNED_META, MOVE_FIELD),
        dims={"d": 3 * len(cls._blocks())},
        rules=(Rule(_dt_within_time_scale), Rule(_move_within_bounds)),
    )


class ModelFileMixin:
    """``save`` / ``load`` of :class:`policies._base.GatedLPVDS` from the tables above."""

    _HAS_POS = True
    _HAS_QUAT = True

    @classmethod
    def _blocks(cls) -> tuple[str, ...]:
        return ("position",) * cls._HAS_POS + ("orientation",) * cls._HAS_QUAT

    @classmethod
    def _learned_arrays(cls) -> tuple[LearnedArray, ...]:
        """The rows of :data:`LEARNED_ARRAYS` this model has."""
        return tuple(s for s in LEARNED_ARRAYS if s.block is None or s.block in cls._blocks())

    @classmethod
    def _absent_arrays(cls, k: int) -> dict[str, np.ndarray]:
        """The values of the rows this model does not have, for K = ``k``."""
        return {s.name: s.absent(k) for s in LEARNED_ARRAYS if s not in cls._learned_arrays()}

    @classmethod
    def _initial_systems(cls, k: int) -> dict[str, np.ndarray]:
        """Every block's systems and Lyapunov matrix at their ``absent`` values, by attribute
        name (``fit`` replaces those of the blocks the model has)."""
        return {
            s.name + "_": s.absent(k)
            for s in LEARNED_ARRAYS
            if s.owner == "model" and s.absent is not None
        }

    @classmethod
    def file_schema(cls) -> Schema:
        """The schema of this kind's model file (:mod:`se3ds_gym.model_schema`): the rows of
        :data:`LEARNED_ARRAYS` the model has, ``params`` and :data:`LEARNED_META`."""
        return _schema(cls)

    def _arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for s in self._learned_arrays():
            if s.owner == "mixture":
                out[s.name] = getattr(self.mixture_, s.name)
            else:
                out[s.name] = getattr(self, s.name + "_")
        move = getattr(self, "move_", None)
        if move is not None:
            out["move_delta"], out["move_rotvec"] = move.delta, move.rotvec
        return out

    def _meta(self) -> dict:
        meta = {
            "params": {
                k: (list(v) if isinstance(v, range | tuple) else v)
                for k, v in self.get_params().items()
            }
        }
        for f in LEARNED_META:
            meta[f.name] = f.encode(getattr(self, f.attr))
        if getattr(self, "move_", None) is not None:  # absent otherwise: files as before
            meta[MOVE_FIELD.name] = True
        return meta

    def file_contents(self) -> tuple[dict[str, np.ndarray], dict]:
        """What :meth:`save` writes: the arrays and the header's meta, for a model nested in
        another model's file (as :class:`policies.CLFSE3DS` holds its prior flow); read back
        with :meth:`from_arrays`.

        Returns
        -------
        arrays : dict of str to ndarray
            The members, by name.
        meta : dict
            The header's meta (JSON-serialisable).
        """
        self._check_fitted()
        return self._arrays(), self._meta()

    def save(self, path) -> Path:
        """Write the fitted model to a versioned, code-free ``.npz`` model file.

        The file has the layout of :mod:`se3ds_gym.model_file` (kind = the class name, version
        1): one array per row of ``policies._persistence.LEARNED_ARRAYS`` that the model has
        (``weights`` (K,), ``covariances`` (K, D, D), ``attractor_pos`` (3,),
        ``attractor_quat`` (4,), ``pos_bounds`` (2, 3), and per modelled block ``means_pos``
        (K, 3), ``A_pos`` (K, 3, 3), ``P_pos`` (3, 3) / ``means_quat`` (K, 4), ``A_quat``
        (K, 3, 3), ``P_quat`` (3, 3)); the header holds the hyperparameters and
        ``LEARNED_META`` (K, whether the last component is the background, ``n_params``, the
        time scale and step, the unit and frame, the solver statuses, the BIC values and the
        training errors).

        Parameters
        ----------
        path : str or Path
            Destination; ``.npz`` is appended when missing.

        Returns
        -------
        Path
            The file written.
        """
        self._check_fitted()
        return save_model_file(
            path,
            kind=type(self).__name__,
            version=FILE_VERSION,
            arrays=self._arrays(),
            meta=self._meta(),
        )

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save` (predictions are identical).

        Raises
        ------
        FileNotFoundError
            No such file.
        se3ds_gym.ModelFileError
            Not a model file, another model kind, an unsupported version, a member or header
            field outside the kind's schema (:meth:`file_schema`; the message names it and the
            bound), a model that is not certified stable
            (:func:`policies._validity.check_loaded_model` names the check), or one whose twist
            is not finite on its demos' box scaled by 100.
        """
        arrays, meta, _ = load_model_file(
            path,
            kind=cls.__name__,
            versions=(FILE_VERSION,),
            members=cls.file_schema().member_names(),
        )
        return cls.from_arrays(arrays, meta, path)

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], meta, path, *, prefix: str = "", field: str = ""
    ):
        """The model of a file's arrays and header meta, checked like a stand-alone file.

        Parameters
        ----------
        arrays : mapping of str to ndarray
            The file's members; this model's are ``arrays[prefix + name]`` (a parent file's
            other members are left to the parent).
        meta : dict
            This model's header meta (in a parent file: its entry of the parent's meta).
        path : str or Path
            The file, for messages.
        prefix, field : str
            The members' name prefix (e.g. ``"prior_"``) and the dotted place of ``meta`` in
            the file's header (e.g. ``"prior"``), for messages (``'prior_A_pos'``,
            ``'prior.time_scale'``).

        Raises
        ------
        se3ds_gym.ModelFileError
            As :meth:`load`.
        """
        checked = cls.file_schema().check(arrays, meta, path, prefix=prefix, field=field)
        return cls.from_checked(checked)

    @classmethod
    def _from_arrays(cls, arrays: dict, meta: dict, path):
        """:meth:`from_arrays` without a prefix (the earlier private name)."""
        return cls.from_arrays(arrays, meta, path)

    @classmethod
    def from_checked(cls, checked: CheckedFile):
        """The model of a file (or component) that passed :meth:`file_schema`, after the
        checks on the built model (stability certificate, ``n_params``, a finite twist on the
        demos' box scaled by 100).

        Raises
        ------
        se3ds_gym.ModelFileError
        """
        path, arrays, meta = checked.path, checked.arrays, checked.meta
        try:
            model = cls(**meta["params"])
            k = checked.dims["k"]
            values = {s.name: arrays[s.name].astype(np.float64) for s in cls._learned_arrays()}
            values.update(cls._absent_arrays(k))
            mixture = {}
            for s in LEARNED_ARRAYS:
                if s.owner == "mixture":
                    mixture[s.name] = values[s.name]
                else:
                    setattr(model, s.name + "_", values[s.name])
            model.mixture_ = Mixture(**mixture)
            for f in LEARNED_META:
                setattr(model, f.attr, f.decode(meta[f.name]))
            model.move_ = None
            if meta[MOVE_FIELD.name]:
                model.move_ = GoalMove(
                    arrays["move_delta"].astype(np.float64),
                    arrays["move_rotvec"].astype(np.float64),
                )
            check_loaded_model(model, checked)
            count = model._count_params()
            if count != model.n_params_:
                raise ModelFileError(
                    f"{path}: {checked.field_label('n_params')} = {model.n_params_} is not the "
                    f"model's parameter count ({count})"
                )
            try:
                model._build_kernel()
            except ValueError as exc:  # the horizon floor cannot be built at this dt
                raise ModelFileError(f"{path}: {checked.field_label('params')}: {exc}") from None
        except ModelFileError:
            raise
        except (KeyError, TypeError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise ModelFileError(
                f"{path}: inconsistent {cls.__name__} model file ({exc})"
            ) from None
        check_finite_predictions(model.predict, model.pos_bounds_, path, what=checked.where())
        if model.move_ is not None:
            from policies.stability import check_stability

            report = check_stability(model, n_states=CERTIFY_STATES, random_state=0)
            if not report.passed:
                raise ModelFileError(
                    f"{path}: {checked.where()}, moved to a new goal, fails check_stability "
                    f"({report})"
                )
        return model
