"""Shared test fixtures.

The RoboTasks9 sample data lives in ``../shared/data/robotasks9`` beside the project root (CI
clones the project with ``shared/`` next to it). ``SE3DS_ROBOTASKS9`` overrides the location.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from se3ds_gym.envs.registration import ENV_IDS

ROOT = Path(__file__).resolve().parents[1]
ROBOTASKS9_DIR = Path(
    os.environ.get("SE3DS_ROBOTASKS9", ROOT.parent / "shared" / "data" / "robotasks9")
)
SHARED_TASKS = ("openbox", "bottle2shelf", "platestandingtolying", "pouring")

# Seeded, reproducible property tests; the "ci" profile is the default.
settings.register_profile("ci", max_examples=200, derandomize=True, deadline=None)
settings.register_profile("dev", max_examples=50, derandomize=True, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def robotasks9_dir() -> Path:
    """Folder of the RoboTasks9 sample tasks (fails loudly when it is missing in CI)."""
    if not ROBOTASKS9_DIR.is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"RoboTasks9 data not found at {ROBOTASKS9_DIR} (needed in CI)")
        pytest.skip(f"RoboTasks9 data not found at {ROBOTASKS9_DIR}")
    return ROBOTASKS9_DIR


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray instance for the test session: 2 CPUs, bound to the loopback address, no
    dashboard."""
    ray = pytest.importorskip("ray")
    # Workers import this checkout and the test doubles, as the test process does.
    pythonpath = os.pathsep.join([str(ROOT), str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])
    ray.init(
        num_cpus=2,
        _node_ip_address="127.0.0.1",
        include_dashboard=False,
        logging_level="WARNING",
        runtime_env={"env_vars": {"PYTHONPATH": pythonpath}},
    )
    yield ray
    ray.shutdown()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


# ---------------------------------------------------------------- simulated envs
# Building an env compiles its MuJoCo model and solves IK for the nominal posture (about a
# second), so a test module shares one instance per id, closed when the module ends.


@pytest.fixture(scope="module")
def env_cache():
    """``env_cache(env_id, **kwargs)``: the module's instance of ``gym.make(env_id, **kwargs)``."""
    import gymnasium as gym

    import se3ds_gym  # noqa: F401  (registers the ids)

    envs = {}

    def get(env_id: str, **kwargs):
        key = (env_id, tuple(sorted(kwargs.items())))
        if key not in envs:
            envs[key] = gym.make(env_id, **kwargs)
        return envs[key]

    yield get
    for e in envs.values():
        e.close()


@pytest.fixture(scope="module", params=ENV_IDS)
def env(request, env_cache):
    """Each registered id in turn (one instance per id and module)."""
    return env_cache(request.param)


@pytest.fixture(scope="module")
def box_env(env_cache):
    """BoxOpening, the cheapest env; its hand starts in free space."""
    return env_cache("se3ds_gym/BoxOpening-v0")


@pytest.fixture(scope="module")
def book_env(env_cache):
    return env_cache("se3ds_gym/BookShelving-v0")


@pytest.fixture(scope="module")
def plate_env(env_cache):
    return env_cache("se3ds_gym/PlateMoving-v0")


# ---------------------------------------------------------------- model files
@pytest.fixture(scope="session")
def model_files(tmp_path_factory) -> dict[str, Path]:
    """A saved small fitted model of every kind of ``model_kinds.KINDS``, by name."""
    import warnings

    from model_kinds import KINDS, fitting_demos

    folder = tmp_path_factory.mktemp("model_files")
    demos = fitting_demos()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {name: kind.fit(demos).save(folder / name) for name, kind in KINDS.items()}
