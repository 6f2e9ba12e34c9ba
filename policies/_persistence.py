"""Model files of the mixture-gated LPV systems: one table of learned state drives save and load.

:data:`LEARNED_ARRAYS` lists every learned array (its name in the file, its shape in the model's
dimensions ``k`` (components) and ``d`` (gating dimension, 3 per modelled block), the block that
has it, and where it lives on the estimator); :data:`LEARNED_META` lists the learned scalars
and small dicts kept in the header. :meth:`ModelFileMixin.save` writes exactly these,
:meth:`ModelFileMixin.load` checks each array's shape against the table
(:func:`se3ds_gym.model_file.check_model_arrays`), restores exactly these and re-checks that
they describe a valid, stable model (:mod:`policies._validity`). The layout is
file version 1 (unchanged since the first release).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from policies._mixture import Mixture
from policies._validity import check_loaded_model
from se3ds_gym.errors import ModelFileError
from se3ds_gym.model_file import (
    ArraySpec,
    check_model_arrays,
    expected_shapes,
    load_model_file,
    save_model_file,
)

__all__ = ["FILE_VERSION", "LEARNED_ARRAYS", "LEARNED_META", "LearnedArray", "ModelFileMixin"]

FILE_VERSION = 1


@dataclass(frozen=True)
class LearnedArray(ArraySpec):
    """A learned array: its file layout (:class:`se3ds_gym.model_file.ArraySpec`) and its place.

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


def _no_means(k):
    return np.zeros((k, 0))


def _no_systems(k):
    return np.zeros((k, 3, 3))


def _no_lyapunov(k):
    return np.eye(3)


LEARNED_ARRAYS: tuple[LearnedArray, ...] = (
    LearnedArray("weights", ("k",), owner="mixture"),
    LearnedArray("covariances", ("k", "d", "d"), owner="mixture"),
    LearnedArray("attractor_pos", (3,)),
    LearnedArray("attractor_quat", (4,)),
    LearnedArray("pos_bounds", (2, 3)),
    LearnedArray("means_pos", ("k", 3), "position", "mixture", _no_means),
    LearnedArray("A_pos", ("k", 3, 3), "position", absent=_no_systems),
    LearnedArray("P_pos", (3, 3), "position", absent=_no_lyapunov),
    LearnedArray("means_quat", ("k", 4), "orientation", "mixture", _no_means),
    LearnedArray("A_quat", ("k", 3, 3), "orientation", absent=_no_systems),
    LearnedArray("P_quat", (3, 3), "orientation", absent=_no_lyapunov),
)

#: Header entries: name -> (estimator attribute, to JSON, from JSON).
LEARNED_META: dict[str, tuple[str, Callable, Callable]] = {
    "n_components": ("n_components_", int, int),
    "background": ("background_", bool, bool),
    "n_params": ("n_params_", int, int),
    "time_scale": ("time_scale_", float, float),
    "dt": ("dt_", float, float),
    "pos_unit": ("pos_unit_", str, str),
    "frame": ("frame_", str, str),
    "solver_status": ("solver_status_", dict, dict),
    "bic": (
        "bic_",
        lambda b: {str(k): v for k, v in b.items()},
        lambda b: {int(k): float(v) for k, v in b.items()},
    ),
    "training_mse": ("training_mse_", dict, dict),
}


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

    def _arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for s in self._learned_arrays():
            if s.owner == "mixture":
                out[s.name] = getattr(self.mixture_, s.name)
            else:
                out[s.name] = getattr(self, s.name + "_")
        return out

    def _meta(self) -> dict:
        meta = {
            "params": {
                k: (list(v) if isinstance(v, range | tuple) else v)
                for k, v in self.get_params().items()
            }
        }
        for key, (attr, encode, _) in LEARNED_META.items():
            meta[key] = encode(getattr(self, attr))
        return meta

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
            Not a model file, another model kind, an unsupported version, arrays of the wrong
            shape, or a model that is not valid and certified stable
            (:func:`policies._validity.check_loaded_model` names the check).
        """
        arrays, meta, _ = load_model_file(
            path,
            kind=cls.__name__,
            versions=(FILE_VERSION,),
            members={s.name for s in cls._learned_arrays()},
        )
        return cls._from_arrays(arrays, meta, path)

    @classmethod
    def _from_arrays(cls, arrays: dict, meta: dict, path):
        try:
            k = int(meta["n_components"])
            params = dict(meta["params"])
            if "convergence_horizon" in cls().get_params() and "convergence_horizon" not in params:
                # written before the horizon floor existed: the model it was fitted as
                params["convergence_horizon"] = None
            specs = cls._learned_arrays()
            dims = {"k": k, "d": 3 * len(cls._blocks())}
            check_model_arrays(path, arrays, expected_shapes(specs, dims))
            model = cls(**params)
            values = {s.name: arrays[s.name].astype(np.float64) for s in specs}
            values.update(cls._absent_arrays(k))
            weights = values["weights"]
            if not np.isclose(np.sum(weights), 1.0) or np.any(weights <= 0):
                raise ModelFileError(f"{path}: mixture weights must be positive and sum to one")
            mixture = {}
            for s in LEARNED_ARRAYS:
                if s.owner == "mixture":
                    mixture[s.name] = values[s.name]
                else:
                    setattr(model, s.name + "_", values[s.name])
            model.mixture_ = Mixture(**mixture)
            for key, (attr, _, decode) in LEARNED_META.items():
                setattr(model, attr, decode(meta[key]))
            check_loaded_model(model, path)
            model._build_kernel()
        except ModelFileError:
            raise
        except (KeyError, TypeError, ValueError, np.linalg.LinAlgError) as exc:
            raise ModelFileError(
                f"{path}: inconsistent {cls.__name__} model file ({exc})"
            ) from None
        return model
