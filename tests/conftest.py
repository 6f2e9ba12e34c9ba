"""Shared test fixtures.

The RoboTasks9 sample data lives in ``../shared/data/robotasks9`` beside the project root (CI
clones the project with ``shared/`` next to it). ``SE3DS_ROBOTASKS9`` overrides the location.
"""

from __future__ import annotations

import os
import signal
from collections import Counter, OrderedDict
from contextlib import contextmanager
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

# The Ctrl-C tests need Ctrl-C live in this process and in the processes it starts. A shell
# without job control starts a background command (`pytest ... &`) with SIGINT ignored, which
# children inherit: there Python's own handler is put back (a terminal's Ctrl-C does the same).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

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
# second), so a test module shares its instances (one per id and arguments). An instance holds
# over 100 MB of MuJoCo models, so between tests a module keeps at most MAX_CACHED_ENVS of
# them: the least recently used beyond that are closed, and made again when a test asks.

#: Most envs a module's cache keeps between tests, besides those its fixtures hold.
MAX_CACHED_ENVS = 4
_LIVE_CACHES: list[EnvCache] = []


class EnvCache:
    """``cache(env_id, **kwargs)``: the module's instance of ``gym.make(env_id, **kwargs)``."""

    def __init__(self) -> None:
        self._envs: OrderedDict[tuple, object] = OrderedDict()  # least recently used first
        self._held: Counter = Counter()

    @staticmethod
    def _key(env_id: str, kwargs: dict) -> tuple:
        return env_id, tuple(sorted(kwargs.items()))

    def __call__(self, env_id: str, **kwargs):
        import gymnasium as gym

        key = self._key(env_id, kwargs)
        env = self._envs.pop(key) if key in self._envs else gym.make(env_id, **kwargs)
        self._envs[key] = env
        return env

    @contextmanager
    def held(self, env_id: str, **kwargs):
        """The instance, kept open (not trimmed) until the block ends: for fixtures that
        hand one instance to several tests."""
        key = self._key(env_id, kwargs)
        self._held[key] += 1
        try:
            yield self(env_id, **kwargs)
        finally:
            self._held[key] -= 1

    def trim(self, keep: int) -> None:
        """Close the least recently used instances that no fixture holds, down to ``keep``."""
        free = [k for k in self._envs if not self._held[k]]
        for key in free[: max(0, len(self._envs) - keep)]:
            self._envs.pop(key).close()

    def close(self) -> None:
        while self._envs:
            self._envs.popitem(last=False)[1].close()


@pytest.fixture(scope="module")
def env_cache():
    """The module's :class:`EnvCache`; every instance is closed when the module ends."""
    import se3ds_gym  # noqa: F401  (registers the ids)

    cache = EnvCache()
    _LIVE_CACHES.append(cache)
    yield cache
    _LIVE_CACHES.remove(cache)
    cache.close()


@pytest.fixture(autouse=True)
def _bounded_env_caches():
    yield
    for cache in _LIVE_CACHES:
        cache.trim(MAX_CACHED_ENVS)


@pytest.fixture(scope="module", params=ENV_IDS)
def env(request, env_cache):
    """Each registered id in turn (one instance per id and module)."""
    with env_cache.held(request.param) as e:
        yield e


@pytest.fixture(scope="module")
def box_env(env_cache):
    """BoxOpening, the cheapest env; its hand starts in free space."""
    with env_cache.held("se3ds_gym/BoxOpening-v0") as e:
        yield e


@pytest.fixture(scope="module")
def book_env(env_cache):
    with env_cache.held("se3ds_gym/BookShelving-v0") as e:
        yield e


@pytest.fixture(scope="module")
def plate_env(env_cache):
    with env_cache.held("se3ds_gym/PlateMoving-v0") as e:
        yield e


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
