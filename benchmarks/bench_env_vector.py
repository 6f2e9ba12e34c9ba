"""Vector-env throughput: ``gym.make_vec(id, num_envs=N, vectorization_mode=...)`` for
N = 1, 2, 4, sync and async, against the single env, per id.

Each configuration is built, reset with a seed, warmed up for a few steps, then stepped for
``--steps`` vector steps with random bounded twists (autoreset on, never triggered at these
lengths). Two figures, each the median of ``--rounds`` rounds in which the single env and
the six configurations are measured one after the other, with its ratio to the single
env's median: env steps (N times vector steps) per wall-clock second, which depends on how
many cores the other users of the machine leave free, and per CPU second (this process
plus, for async, its workers, from ``/proc``), which measures the vectorisation's own
overhead and does not. Async envs run each
sub-env in its own worker process; the machine has 2 cores (shared), so async can at best
double the single-env rate. Every vector env is closed before the next one is built.

Run::

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_env_vector.py [--steps 100 --rounds 3]
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs import ENV_IDS

_SCALE = np.array([0.05] * 3 + [0.3] * 3)


def _cpu_s(env) -> float:
    """CPU time (s) of this process plus, for an async vector env, its worker processes."""
    total = time.process_time()
    tick = os.sysconf("SC_CLK_TCK")
    for proc in getattr(env, "processes", ()):
        with open(f"/proc/{proc.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return total


def _rate(env, n_envs, steps, rng):
    """Env steps per wall-clock second and per CPU second of ``env`` (a single env when
    ``n_envs`` is None)."""
    shape = (6,) if n_envs is None else (n_envs, 6)
    env.reset(seed=0)
    for _ in range(3):
        env.step(rng.uniform(-1, 1, size=shape) * _SCALE)
    t0, c0 = time.perf_counter(), _cpu_s(env)
    for _ in range(steps):
        env.step(rng.uniform(-1, 1, size=shape) * _SCALE)
    n = (n_envs or 1) * steps
    return n / (time.perf_counter() - t0), n / (_cpu_s(env) - c0)


_CONFIGS = [(mode, n) for mode in ("sync", "async") for n in (1, 2, 4)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100, help="vector steps per measurement")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (median)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"load average at start: {os.getloadavg()}")
    rows = []
    for env_id in ENV_IDS:
        single, rates = [], {c: [] for c in _CONFIGS}
        for _ in range(args.rounds):
            env = gym.make(env_id)
            single.append(_rate(env, None, args.steps, rng))
            env.close()
            for mode, n in _CONFIGS:
                venv = gym.make_vec(env_id, num_envs=n, vectorization_mode=mode)
                try:
                    rates[mode, n].append(_rate(venv, n, args.steps, rng))
                finally:
                    venv.close()
        rows.append(
            (env_id, np.median(single, axis=0), {c: np.median(r, axis=0) for c, r in rates.items()})
        )
    head = " | ".join(f"{m} N={n}" for m, n in _CONFIGS)
    for k, title in ((0, "env steps per wall-clock second"), (1, "env steps per CPU second")):
        print(f"\n{title} (ratio to the single env):\n")
        print(f"| env | single | {head} |")
        print("| --- " * (2 + len(_CONFIGS)) + "|")
        for env_id, base, med in rows:
            cells = [f"{base[k]:.0f}"] + [
                f"{med[c][k]:.0f} ({med[c][k] / base[k]:.2f}x)" for c in _CONFIGS
            ]
            print(f"| {env_id} | " + " | ".join(cells) + " |")
    print(f"\nload average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
