"""Soak test: many steps of random bounded twists with periodic resets, per id, each id in a
fresh process. Checks: no NaN / inf in any observation or info value, no exception, and
resident memory (VmRSS) growth after a warm-up.

Per id: ``--steps`` steps (default 10 000) through ``gym.make(id)`` (with its 200-step time
limit). The twist is a random walk inside the action bounds (each step adds uniform noise
of 20 % of the bounds and clips to +-50 % of them), so the hand wanders, reaches the table
and the objects, and gets clipped near the bounds; the env is reset (next seed) when it
terminates, when it is truncated, and at least every 150 steps. RSS is read from
``/proc/self/status`` after the first 500 steps (warm-up: allocations of the first
episodes, the renderer is never created) and every 1000 steps after that; the growth is
the last reading minus the warm-up one. Exceptions are counted and the first one printed;
the run continues after them.

Run::

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_env_soak.py [--steps 10000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import traceback

import numpy as np

_RESET_EVERY = 150
_WARMUP = 500


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def _finite(value) -> bool:
    arr = np.asarray(value)
    return not np.issubdtype(arr.dtype, np.floating) or bool(np.all(np.isfinite(arr)))


def soak_one(env_id: str, steps: int, seed: int = 0) -> dict:
    import gymnasium as gym

    import se3ds_gym  # noqa: F401  (registers the ids)

    env = gym.make(env_id)
    space = env.action_space
    rng = np.random.default_rng(seed)
    bad_obs = bad_info = exceptions = resets = terminations = clipped = 0
    first_exc = None
    rss, t0 = [], time.perf_counter()
    twist = np.zeros(6)
    ep_seed = seed
    obs, _ = env.reset(seed=ep_seed)
    ep_len = 0
    for k in range(1, steps + 1):
        twist = np.clip(
            twist + rng.uniform(-0.2, 0.2, size=6) * space.high, 0.5 * space.low, 0.5 * space.high
        )
        try:
            obs, _, terminated, truncated, info = env.step(twist)
            ep_len += 1
            bad_obs += not all(_finite(v) for v in obs.values())
            bad_info += not all(_finite(v) for v in info.values())
            clipped += bool(info["action_clipped"])
            terminations += bool(terminated)
            if terminated or truncated or ep_len >= _RESET_EVERY:
                ep_seed += 1
                obs, _ = env.reset(seed=ep_seed)
                resets += 1
                ep_len = 0
                twist = np.zeros(6)
        except Exception as exc:  # counted and reported: the soak must see them all
            exceptions += 1
            if first_exc is None:
                first_exc = "".join(traceback.format_exception(exc))
            ep_seed += 1
            obs, _ = env.reset(seed=ep_seed)
            ep_len = 0
        if k == _WARMUP or (k > _WARMUP and k % 1000 == 0) or k == steps:
            rss.append((k, _rss_mb()))
    wall = time.perf_counter() - t0
    env.close()
    return {
        "env_id": env_id,
        "steps": steps,
        "resets": resets,
        "terminations": terminations,
        "bad_obs": bad_obs,
        "bad_info": bad_info,
        "exceptions": exceptions,
        "first_exception": first_exc,
        "rss_mb": rss,
        "rss_growth_mb": rss[-1][1] - rss[0][1],
        "wall_s": wall,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--one", help="run one id in this process and print JSON (internal)")
    args = ap.parse_args()
    if args.one:
        print(json.dumps(soak_one(args.one, args.steps)))
        return
    from se3ds_gym.envs import ENV_IDS

    print(f"load average at start: {os.getloadavg()}")
    print(
        "| env | steps | resets | successes | NaN obs / info | exceptions | RSS after "
        f"{_WARMUP} steps (MB) | RSS growth (MB) | RSS every 1000 steps (MB) | wall (s) |"
    )
    print("| --- " * 10 + "|")
    failed = False
    for env_id in ENV_IDS:
        out = subprocess.run(
            [sys.executable, __file__, "--one", env_id, "--steps", str(args.steps)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        r = json.loads(out.strip().splitlines()[-1])
        trend = " ".join(f"{mb:.0f}" for _, mb in r["rss_mb"])
        print(
            f"| {env_id} | {r['steps']} | {r['resets']} | {r['terminations']} "
            f"| {r['bad_obs']} / {r['bad_info']} | {r['exceptions']} | {r['rss_mb'][0][1]:.0f} "
            f"| {r['rss_growth_mb']:+.1f} | {trend} | {r['wall_s']:.0f} |"
        )
        if r["first_exception"]:
            print(r["first_exception"])
        failed |= bool(r["bad_obs"] or r["bad_info"] or r["exceptions"])
        failed |= r["rss_growth_mb"] > 50.0
    print(f"load average at end: {os.getloadavg()}")
    print("FAILED" if failed else "OK: no NaN, no exception, RSS growth <= 50 MB for every id")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
