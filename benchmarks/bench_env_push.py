"""How far :class:`se3ds_gym.envs.HandPush` moves the hand, per id: the calibration the
evaluation harness needs for its sim "perturbed" scenario.

Every push starts mid-task: the scripted expert drives the env for ``--k0`` steps from
``reset(seed)``; then the policy is a zero twist (the hand holds still but for the push), so
the offsets are the push's own effect at a representative posture.

1. Stiffness: a constant force (20 and 40 N) or torque (3 N m) for 0.5 s along / about each
   world axis (both signs): the offset at the end of the push.
2. ``HandPush.by_offset(X along u)``, 120 N, for X = 3, 5, 8 cm and 20 % of the extent of
   the id's default demos (the diagonal of their positions' bounding box), u = each of the
   six axis directions: the offset at the end of the push (what ``info`` records), the
   offset 0.5 s later (settled), the transient peak, the push's length in steps.
3. The scenario itself: the expert (a path-tracking controller, not a DS policy) is pushed
   by 20 % of the extent in a seeded random direction at half of its path and keeps
   tracking; its success rate over ``--n`` seeds, against the same seeds unpushed.

Run::

    OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_env_push.py [--n 10]
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np

import se3ds_gym  # noqa: F401  (registers the ids)
from se3ds_gym.envs import ENV_IDS, HandPush, ScriptedExpert, load_default_demos
from se3ds_gym.envs.reference import quat_rotvec_world

_AXES = [s * np.eye(3)[i] for i in range(3) for s in (1.0, -1.0)]


def demo_extent_m(env_id):
    pos = np.concatenate([d.pos for d in load_default_demos(env_id)])
    return float(np.linalg.norm(pos.max(0) - pos.min(0)))


def _to_mid_task(env, seed, k0):
    """Reset and run the expert for k0 steps; returns the last observation."""
    expert = ScriptedExpert(env.unwrapped)
    obs, _ = env.reset(seed=seed)
    expert.reset(obs)
    for _ in range(k0):
        obs, *_ = env.step(expert.act(obs))
    return obs


def _held_push(env, seed, k0, make_push, n_after):
    """``make_push(env, start_step=k0)`` at step k0 (expert before, zero twist from then
    on); returns its record and the displacement / rotation from the pose at k0 per step."""
    w = make_push(env, start_step=k0)
    obs = _to_mid_task(w, seed, k0)
    p0, q0 = obs["eef_pos"], obs["eef_quat"]
    disp, rot = [], []
    while w.record is None or len(disp) < w.record.n_steps + n_after:
        obs, *_ = w.step(np.zeros(6))
        disp.append(obs["eef_pos"] - p0)
        rot.append(quat_rotvec_world(obs["eef_quat"], q0))
    return w.record, np.array(disp), np.array(rot)


def _wrench(force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)):
    def make(env, start_step):
        return HandPush(
            env, force_world=force, torque_world=torque, duration_s=0.5, start_step=start_step
        )

    return make


def _offset(offset):
    def make(env, start_step):
        return HandPush.by_offset(env, offset, start_step=start_step)

    return make


def stiffness(env, seed, k0):
    rows = []
    for force in (20.0, 40.0):
        offs = [_held_push(env, seed, k0, _wrench(force=force * u), 0)[0] for u in _AXES]
        along = [float(r.offset_m @ u) for r, u in zip(offs, _AXES, strict=True)]
        rows.append(
            f"{np.mean(along) * 100:.2f} cm ({min(along) * 100:.2f}-{max(along) * 100:.2f}): "
            f"{force / np.mean(along) / 1000:.2f} N/mm"
        )
    rec = [_held_push(env, seed, k0, _wrench(torque=3.0 * u), 0)[0] for u in _AXES]
    ang = [float(r.rotation_rad @ u) for r, u in zip(rec, _AXES, strict=True)]
    rows.append(
        f"{np.mean(ang):.3f} rad ({min(ang):.3f}-{max(ang):.3f}): {3.0 / np.mean(ang):.0f} N m/rad"
    )
    return rows


def by_offset_table(env, seed, k0, targets):
    out = []
    for x in targets:
        end, settled, peak, steps = [], [], [], []
        for u in _AXES:
            rec, disp, _ = _held_push(env, seed, k0, _offset(x * u), 10)
            n = rec.n_steps
            norm = np.linalg.norm(disp, axis=1)
            end.append(np.linalg.norm(rec.offset_m))
            settled.append(norm[n - 1 + 10])
            peak.append(norm[n - 1 :].max())
            steps.append(n)
        out.append((x, np.array(end), np.array(settled), np.array(peak), np.array(steps)))
    return out


def scenario(env_id, n, fraction=0.5):
    env = gym.make(env_id)
    x = 0.2 * demo_extent_m(env_id)
    succ_plain = succ_push = 0
    achieved = []
    for seed in range(2000, 2000 + n):
        for pushed in (False, True):
            rng = np.random.default_rng(seed)
            u = rng.normal(size=3)
            u /= np.linalg.norm(u)
            expert = ScriptedExpert(env.unwrapped)
            obs, _ = env.reset(seed=seed)
            path = expert.reset(obs)
            k_push = round(fraction * path.duration_s / env.unwrapped.dt)
            e = HandPush.by_offset(env, x * u if pushed else np.zeros(3), start_step=k_push)
            obs, _ = e.reset(seed=seed)
            expert.reset(obs)
            while True:
                obs, _, terminated, truncated, info = e.step(expert.act(obs))
                if terminated or truncated:
                    break
            if pushed:
                succ_push += bool(info["is_success"])
                if e.record is not None:
                    achieved.append(np.linalg.norm(e.record.offset_m))
            else:
                succ_plain += bool(info["is_success"])
    env.close()
    return x, succ_plain, succ_push, np.array(achieved)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10, help="seeds of the scenario run")
    ap.add_argument("--k0", type=int, default=25, help="expert steps before the push")
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f"load average at start: {os.getloadavg()}")
    print("\nStiffness (offset at the end of a 0.5 s push along each axis, mean (min-max)):\n")
    print("| env | force 20 N | force 40 N | torque 3 N m |")
    print("| --- | --- | --- | --- |")
    for env_id in ENV_IDS:
        env = gym.make(env_id)
        print(f"| {env_id} | " + " | ".join(stiffness(env, 0, args.k0)) + " |")
        env.close()
    print("\nHandPush.by_offset (120 N, policy paused), six axis directions, mean (min-max):\n")
    print(
        "| env | X (cm) | offset at push end (cm) | 0.5 s later (cm) | transient peak (cm) "
        "| push steps |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for env_id in ENV_IDS:
        env = gym.make(env_id)
        targets = (0.03, 0.05, 0.08, 0.2 * demo_extent_m(env_id))
        for x, end, settled, peak, steps in by_offset_table(env, 0, args.k0, targets):

            def fmt(a):
                return f"{a.mean() * 100:.1f} ({a.min() * 100:.1f}-{a.max() * 100:.1f})"

            print(
                f"| {env_id} | {x * 100:.1f} | {fmt(end)} | {fmt(settled)} | {fmt(peak)} "
                f"| {steps.min()}-{steps.max()} |"
            )
        env.close()
    print(f"\nExpert pushed by 20 % of the demos' extent at half its path ({args.n} seeds):\n")
    print(
        "| env | demo extent (cm) | push X (cm) | achieved offset (cm) | success unpushed "
        "| success pushed |"
    )
    print("| --- | --- | --- | --- | --- | --- |")
    for env_id in ENV_IDS:
        x, s0, s1, ach = scenario(env_id, args.n)
        print(
            f"| {env_id} | {x / 0.2 * 100:.1f} | {x * 100:.1f} | {ach.mean() * 100:.1f} "
            f"({ach.min() * 100:.1f}-{ach.max() * 100:.1f}) | {s0}/{args.n} | {s1}/{args.n} |"
        )
    print(f"\ntotal {time.perf_counter() - t0:.0f} s; load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
