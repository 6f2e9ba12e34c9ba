"""se3ds-gym: SE(3) pose demonstrations, their math, metrics, and twist-controlled envs.

Public names are re-exported here; conventions (wxyz quaternions, world-frame twists
``[v, omega]``, units in names) are listed on the API reference's front page. Importing the
package registers the Gymnasium ids of the simulated tasks and does nothing else: robosuite
and MuJoCo load on ``gym.make``; the metrics, the preprocessing and preparation, the HDF5
functions and :class:`NotFittedError` load their modules (numba, scipy.signal, h5py,
scikit-learn) on first use.
"""

import importlib

from se3ds_gym.demonstration import POS_UNITS, Demonstration, DemonstrationWarning
from se3ds_gym.errors import DataFormatError, ModelFileError, SE3DSError, SolverError
from se3ds_gym.kinematics import (
    angular_velocity_body,
    angular_velocity_world,
    integrate_pose,
    integrate_quat_world,
)
from se3ds_gym.quaternion import (
    matrix_from_quat,
    quat_canonical,
    quat_conjugate,
    quat_from_matrix,
    quat_from_rotvec,
    quat_make_continuous,
    quat_multiply,
    quat_normalize,
    quat_wxyz_from_xyzw,
    quat_xyzw_from_wxyz,
    rotation_angle,
    rotvec_from_quat,
)
from se3ds_gym.robotasks9 import ROBOTASKS9_TASKS, load_robotasks9, robotasks9_tasks
from se3ds_gym.rollout import Displacement, PosePolicy, Rollout, rollout
from se3ds_gym.s3 import (
    FrechetMeanResult,
    s3_distance,
    s3_exp,
    s3_frechet_mean,
    s3_interpolate,
    s3_log,
    s3_parallel_transport,
    s3_tangent_basis,
)

__version__ = "0.1.0"

# Gymnasium ids of the simulated tasks (string entry points: robosuite loads on gym.make).
from se3ds_gym.envs.registration import register_envs as _register_envs

_register_envs()

# name -> module that defines it, imported on first access: h5py (HDF5), numba (metrics),
# scipy.signal (preprocessing) and scikit-learn (NotFittedError) are slow to import.
_LAZY = {
    "NotFittedError": "se3ds_gym.errors",
    "load_demos_hdf5": "se3ds_gym.hdf5_io",
    "save_demos_hdf5": "se3ds_gym.hdf5_io",
    "dtw_distance": "se3ds_gym.metrics",
    "dtw_path": "se3ds_gym.metrics",
    "final_pos_error": "se3ds_gym.metrics",
    "final_quat_error": "se3ds_gym.metrics",
    "quat_error": "se3ds_gym.metrics",
    "quat_error_dtw": "se3ds_gym.metrics",
    "quat_half_angle_error": "se3ds_gym.metrics",
    "time_to_converge": "se3ds_gym.metrics",
    "PreparedDemos": "se3ds_gym.preparation",
    "prepare_demos": "se3ds_gym.preparation",
    "align_attractors": "se3ds_gym.preprocessing",
    "demo_attractor": "se3ds_gym.preprocessing",
    "finite_difference_twist": "se3ds_gym.preprocessing",
    "resample": "se3ds_gym.preprocessing",
    "smooth_savgol": "se3ds_gym.preprocessing",
    "trim_stationary": "se3ds_gym.preprocessing",
    "with_velocities": "se3ds_gym.preprocessing",
}

__all__ = [
    "POS_UNITS",
    "ROBOTASKS9_TASKS",
    "DataFormatError",
    "Demonstration",
    "DemonstrationWarning",
    "Displacement",
    "FrechetMeanResult",
    "ModelFileError",
    "NotFittedError",
    "PosePolicy",
    "PreparedDemos",
    "Rollout",
    "SE3DSError",
    "SolverError",
    "__version__",
    "align_attractors",
    "angular_velocity_body",
    "angular_velocity_world",
    "demo_attractor",
    "dtw_distance",
    "dtw_path",
    "final_pos_error",
    "final_quat_error",
    "finite_difference_twist",
    "integrate_pose",
    "integrate_quat_world",
    "load_demos_hdf5",
    "load_robotasks9",
    "matrix_from_quat",
    "prepare_demos",
    "quat_canonical",
    "quat_conjugate",
    "quat_error",
    "quat_error_dtw",
    "quat_from_matrix",
    "quat_from_rotvec",
    "quat_half_angle_error",
    "quat_make_continuous",
    "quat_multiply",
    "quat_normalize",
    "quat_wxyz_from_xyzw",
    "quat_xyzw_from_wxyz",
    "resample",
    "robotasks9_tasks",
    "rollout",
    "rotation_angle",
    "rotvec_from_quat",
    "s3_distance",
    "s3_exp",
    "s3_frechet_mean",
    "s3_interpolate",
    "s3_log",
    "s3_parallel_transport",
    "s3_tangent_basis",
    "save_demos_hdf5",
    "smooth_savgol",
    "time_to_converge",
    "trim_stationary",
    "with_velocities",
]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'se3ds_gym' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
