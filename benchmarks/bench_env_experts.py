"""Scripted-expert success rate and cost per episode, over 50 seeds per id.

Each episode runs like a policy rollout: reset(seed), then the expert's twist at every step
until the env terminates (success) or truncates (200 steps). Seeds 1000-1049, disjoint from
the shipped datasets' seeds 0-5. "Position-only": the same expert with its angular
velocity zeroed (the orientation stays at the start), on the first seeds.

Run::

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_env_experts.py [--n 50]
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs import ENV_IDS, ScriptedExpert


def run(env_id, seeds, *, position_only=False):
    env = gym.make(env_id)
    expert = ScriptedExpert(env.unwrapped)
    succ, steps, t_ep, failed = 0, [], [], []
    for seed in seeds:
        t0 = time.perf_counter()
        obs, _ = env.reset(seed=seed)
        expert.reset(obs)
        k = 0
        while True:
            act = expert.act(obs)
            if position_only:
                act[3:] = 0.0
            obs, _, terminated, truncated, info = env.step(act)
            k += 1
            if terminated or truncated:
                break
        t_ep.append(time.perf_counter() - t0)
        steps.append(k)
        succ += bool(info["is_success"])
        if not info["is_success"]:
            failed.append(seed)
    env.close()
    return succ, np.mean(steps), np.mean(t_ep), failed


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--n-position-only", type=int, default=10)
    args = ap.parse_args()
    seeds = range(1000, 1000 + args.n)
    n_pos = args.n_position_only
    print(f"load average at start: {os.getloadavg()}")
    print(
        "| env | success | steps / episode | s / episode (incl. reset) | failed seeds "
        "| position-only success |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for env_id in ENV_IDS:
        succ, steps, t_ep, failed = run(env_id, seeds)
        pos_succ = run(env_id, seeds[:n_pos], position_only=True)[0]
        print(
            f"| {env_id} | {succ}/{args.n} | {steps:.0f} | {t_ep:.2f} | {failed or '-'} "
            f"| {pos_succ}/{n_pos} |"
        )
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
