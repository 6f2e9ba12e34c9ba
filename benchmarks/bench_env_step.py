"""Env step rate against the bare robosuite env with the same controller, in one run.

For each id, blocks of steps of the gymnasium env (``gym.make``, random twists) and of its
wrapped robosuite env (``env.unwrapped.robosuite_env``: the same model and OSC) are
interleaved, so both see the same machine load. The bare block starts from the same reset and
replays the absolute OSC goals the env computed, so the physics is identical and the
difference is the wrapper's cost (twist integration, validation, observation, info). As the
machine is shared, the env's own step is also split directly: time inside robosuite's step
against the rest ("wrapper time / robosuite time"), which load noise affects much less.
Also reported: robosuite's stock Lift task with the same OSC settings (2 ms physics step, its
observables on), reset time, and the tracking of constant twists (error and lag).

Run::

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_env_step.py [--rounds 20 --block 20]
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np
from scipy.spatial.transform import Rotation

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs import ENV_IDS
from se3ds_gym.envs.diagnostics import measure_twist_tracking


def _twists(rng, n):
    return rng.uniform(-1.0, 1.0, size=(n, 6)) * np.array([0.05] * 3 + [0.3] * 3)


def bench_id(env_id, rounds, block):
    """Steps/s of the env and of its bare robosuite env replaying the same OSC goals."""
    env = gym.make(env_id)
    u = env.unwrapped
    rs = u.robosuite_env
    rng = np.random.default_rng(0)
    t_env = t_bare = 0.0
    ratios = []
    rs_step = rs.step
    inside = [0.0]

    def timed_rs_step(action):
        t = time.perf_counter()
        out = rs_step(action)
        inside[0] += time.perf_counter() - t
        return out

    for r in range(rounds):
        env.reset(seed=r)
        goals = []
        rs.step = timed_rs_step  # time robosuite's share of the env's own steps
        t0 = time.perf_counter()
        for a in _twists(rng, block):
            env.step(a)
            goals.append(u._rs_action.copy())  # what the env handed to robosuite
        dt_env = time.perf_counter() - t0
        rs.step = rs_step
        # Same start state, same goals: identical physics, only the wrapper differs.
        env.reset(seed=r)
        t0 = time.perf_counter()
        for g in goals:
            rs.step(g)
        dt_bare = time.perf_counter() - t0
        t_env += dt_env
        t_bare += dt_bare
        ratios.append(dt_env / dt_bare)
    n = rounds * block
    t0 = time.perf_counter()
    for r in range(rounds):
        env.reset(seed=100 + r)
    t_reset = (time.perf_counter() - t0) / rounds
    env.close()
    wrapper = (t_env - inside[0]) / inside[0]
    return n / t_env, n / t_bare, float(np.median(ratios)), wrapper, t_reset


def bench_stock_lift(n):
    import robosuite as suite
    from robosuite.controllers import load_composite_controller_config

    cfg = load_composite_controller_config(robot="Panda")
    cfg["body_parts"]["right"].update(
        input_type="absolute", input_ref_frame="world", uncouple_pos_ori=False
    )
    env = suite.make(
        "Lift",
        robots="Panda",
        controller_configs=cfg,
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        control_freq=20,
        hard_reset=False,
        ignore_done=True,
    )
    env.reset()
    ctrl = env.robots[0].part_controllers["right"]
    goal = np.concatenate([ctrl.ref_pos, Rotation.from_matrix(ctrl.ref_ori_mat).as_rotvec(), [0]])
    t0 = time.perf_counter()
    for _ in range(n):
        env.step(goal)
    return n / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--block", type=int, default=20)
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()}")
    print(
        "| env | env steps/s | bare robosuite steps/s | overhead (totals) "
        "| overhead (median of rounds) | wrapper time / robosuite time | soft reset (s) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for env_id in ENV_IDS:
        s_env, s_bare, med, wrapper, t_reset = bench_id(env_id, args.rounds, args.block)
        print(
            f"| {env_id} | {s_env:.0f} | {s_bare:.0f} | {s_bare / s_env - 1.0:+.1%} "
            f"| {med - 1.0:+.1%} | {wrapper:+.1%} | {t_reset:.3f} |"
        )
    lift = bench_stock_lift(200)
    print(f"stock robosuite Lift (2 ms physics, observables on): {lift:.0f} steps/s")

    env = gym.make("se3ds_gym/BoxOpening-v0")
    start = {"eef_pos": np.array([-0.06, -0.28, 1.06])}
    print("\n| command | rel. error | cross pos (mm) | cross rot (rad) | lag (ms) |")
    print("| --- | --- | --- | --- | --- |")
    for kind, mag, dur in (("v", 0.05, 2.0), ("omega", 0.5, 1.0)):
        for ax in range(3):
            tw = np.zeros(6)
            tw[ax + (0 if kind == "v" else 3)] = mag
            r = measure_twist_tracking(env, tw, dur, options=start)
            unit = "m/s" if kind == "v" else "rad/s"
            print(
                f"| {kind}_{'xyz'[ax]} = {mag} {unit} for {dur} s | {r.rel_error:+.2%} "
                f"| {r.cross_pos_m * 1e3:.2f} | {r.cross_rot_rad:.4f} | {r.lag_s * 1e3:.1f} |"
            )
    env.close()
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
