"""Demonstration datasets of the simulated tasks: collection with the scripted experts, and the
small default datasets shipped in ``se3ds_gym/data/``.

The shipped files were written by ``se3ds-collect-demos`` (see :data:`DEFAULT_DATASETS`
for each file's command); :func:`collect_demos` is deterministic, so the command regenerates
them exactly on the same software versions.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from se3ds_gym.demonstration import Demonstration
from se3ds_gym.hdf5_io import load_demos_hdf5, save_demos_hdf5

__all__ = [
    "DEFAULT_DATASETS",
    "DemoCollection",
    "collect_demos",
    "default_dataset_path",
    "load_default_demos",
    "write_demo_dataset",
]

#: env id -> (file name in se3ds_gym/data, number of demos, first seed) of the shipped datasets.
DEFAULT_DATASETS: dict[str, tuple[str, int, int]] = {
    "se3ds_gym/BoxOpening-v0": ("box_opening_default.hdf5", 6, 0),
    "se3ds_gym/Pouring-v0": ("pouring_default.hdf5", 6, 0),
    "se3ds_gym/BookShelving-v0": ("book_shelving_default.hdf5", 6, 0),
    "se3ds_gym/PlateMoving-v0": ("plate_moving_default.hdf5", 6, 0),
}


def _check_env_id(env_id: str) -> tuple[str, int, int]:
    if env_id not in DEFAULT_DATASETS:
        raise ValueError(
            f"env_id: no default dataset for {env_id!r}; known ids: {sorted(DEFAULT_DATASETS)}"
        )
    return DEFAULT_DATASETS[env_id]


def default_dataset_path(env_id: str) -> Path:
    """Path of the default demo dataset shipped for ``env_id`` (inside the installed package).

    Raises
    ------
    ValueError
        Unknown id.
    FileNotFoundError
        The package was installed without its data files.
    """
    fname, _, _ = _check_env_id(env_id)
    path = Path(str(resources.files("se3ds_gym") / "data" / fname))
    if not path.is_file():
        raise FileNotFoundError(f"default dataset of {env_id} not found at {path}")
    return path


def load_default_demos(env_id: str) -> list[Demonstration]:
    """The shipped demonstrations of ``env_id``: positions in m, frame ``"world"``, sampled at
    the env's control period ``env.unwrapped.dt``, twist ``[v (m/s), omega (rad/s)]``."""
    return load_demos_hdf5(default_dataset_path(env_id))


@dataclass(frozen=True)
class DemoCollection:
    """Result of :func:`collect_demos`.

    Attributes
    ----------
    demos : list of Demonstration
        The successful demonstrations, in seed order.
    extra_obs : list of dict
        Per demo, the task's observation entries (N, ...) at the same samples.
    seeds : list of int
        Reset seed of each demo.
    failed_seeds : list of int
        Seeds whose expert episode did not succeed (not included).
    env_args : dict
        JSON-serialisable description of how the demos were made.
    """

    demos: list[Demonstration]
    extra_obs: list[dict[str, np.ndarray]]
    seeds: list[int]
    failed_seeds: list[int]
    env_args: dict


def collect_demos(
    env_id: str, n: int, *, seed: int = 0, hold_s: float = 0.5, max_attempts: int | None = None
) -> DemoCollection:
    """Run the scripted expert of ``env_id`` from the seeds ``seed, seed + 1, ...`` until ``n``
    episodes succeeded.

    Each demo plays the expert's whole path (it does not stop when the task reports success,
    so it ends at the path's final pose, at rest) and then ``hold_s`` s more with the expert
    holding that pose. Sample ``k`` is the observation before step ``k`` and the twist
    commanded at it; ``t = k * env.unwrapped.dt``.

    Parameters
    ----------
    env_id : str
        A registered id of this package.
    n : int
        Number of successful demos wanted (>= 1).
    seed : int
        First reset seed.
    hold_s : float
        Time (s) the final pose is held at the end of each demo.
    max_attempts : int, optional
        Give up after this many episodes (default ``2 n + 5``).

    Raises
    ------
    RuntimeError
        Fewer than ``n`` successes within ``max_attempts`` episodes.
    """
    import gymnasium as gym

    import se3ds_gym  # registers the ids
    from se3ds_gym.envs.experts import ScriptedExpert

    if int(n) != n or n < 1:
        raise ValueError(f"n: expected an integer >= 1, got {n!r}")
    max_attempts = 2 * n + 5 if max_attempts is None else max_attempts
    env = gym.make(env_id)
    base = env.unwrapped
    expert = ScriptedExpert(base)
    dt = base.dt
    n_hold = round(hold_s / dt)
    demos, extras, seeds, failed = [], [], [], []
    try:
        for s in range(seed, seed + max_attempts):
            if len(demos) == n:
                break
            obs, _ = env.reset(seed=s)
            expert.reset(obs)
            rows, twists, succeeded = [], [], False
            k_end = None
            for k in range(env.spec.max_episode_steps):
                act = expert.act(obs)
                rows.append(obs)
                twists.append(act)
                obs, _, _, truncated, info = env.step(act)
                succeeded |= bool(info["is_success"])
                if k_end is None and expert.done:
                    k_end = k + n_hold
                if (k_end is not None and k >= k_end) or truncated:
                    break
            if not succeeded:
                failed.append(s)
                continue
            t = dt * np.arange(len(rows))
            demos.append(
                Demonstration(
                    t=t,
                    pos=np.array([r["eef_pos"] for r in rows]),
                    quat=np.array([r["eef_quat"] for r in rows]),
                    pos_unit="m",
                    frame="world",
                    twist=np.array(twists),
                    name=f"{env_id}/seed{s}",
                    success=True,
                )
            )
            extras.append(
                {
                    key: np.array([r[key] for r in rows])
                    for key in rows[0]
                    if key not in ("eef_pos", "eef_quat")
                }
            )
            seeds.append(s)
    finally:
        env.close()
    if len(demos) < n:
        raise RuntimeError(
            f"{env_id}: only {len(demos)} of {n} expert episodes succeeded in "
            f"{max_attempts} attempts (failed seeds: {failed})"
        )
    env_args = {
        "env_id": env_id,
        "dt_s": dt,
        "physics_timestep_s": base.physics_timestep,
        "seeds": seeds,
        "failed_seeds": failed,
        "hold_s": hold_s,
        "expert": f"ScriptedExpert(pos_gain={expert.pos_gain}, rot_gain={expert.rot_gain})",
        "se3ds_gym_version": se3ds_gym.__version__,
    }
    return DemoCollection(demos, extras, seeds, failed, env_args)


def write_demo_dataset(path, env_id: str, n: int, *, seed: int = 0, hold_s: float = 0.5):
    """:func:`collect_demos` and write the result with :func:`se3ds_gym.save_demos_hdf5`.

    Returns
    -------
    path : Path
    collection : DemoCollection
    """
    col = collect_demos(env_id, n, seed=seed, hold_s=hold_s)
    out = save_demos_hdf5(
        path, col.demos, extra_obs=col.extra_obs, env_id=env_id, env_args=col.env_args
    )
    return out, col
