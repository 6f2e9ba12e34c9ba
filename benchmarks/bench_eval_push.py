"""What the sim ``perturbed`` scenario's push does: ``WrenchPush`` through the harness.

A zero-twist policy, reset to each env's seed-0 start pose; a 4 cm offset requested in four
seeded random directions at step 5. Prints how far the hand moved and how far off the
requested direction, per env.

With ``--torque``, also why ``WrenchPush`` applies only the position part of a scenario's
offset: the same pushes of 5 cm, each with a 20 degree rotation about a seeded random axis
as well, applied as a force (120 N) plus a torque (30 and 80 N m) on the hand
(``HandPush``, policy paused, ending when either offset is reached, 1 s at most). Prints how
far the grip site had moved when the push ended and 25 steps after the push began (settled),
how far the settled displacement is off the force's direction, and the rotation reached.

    python benchmarks/bench_eval_push.py [--torque]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import se3ds_gym  # noqa: F401  (registers the envs)
from se3ds_gym.envs import HandPush
from se3ds_gym.evaluation import WrenchPush, run_sim_episode
from se3ds_gym.evaluation.scenarios import ScenarioStart

ENV_IDS = ("se3ds_gym/BoxOpening-v0", "se3ds_gym/Pouring-v0")
OFFSET_M = 0.04
TORQUE_OFFSET_M = 0.05
TORQUE_ANGLE_DEG = 20.0
TORQUES_NM = (30.0, 80.0)


class _Still:
    def predict(self, pos, quat):
        return np.zeros(3), np.zeros(3)


def _unit(rng) -> np.ndarray:
    u = rng.normal(size=3)
    return u / np.linalg.norm(u)


def _off_deg(moved, u) -> float:
    return float(np.degrees(np.arccos(np.clip(moved @ u / np.linalg.norm(moved), -1.0, 1.0))))


def _wrench_pushes(env_id: str) -> None:
    env = gym.make(env_id)
    try:
        obs, _ = env.reset(seed=0)
        p0, q0 = obs["eef_pos"].copy(), obs["eef_quat"].copy()
        rng = np.random.default_rng(1)
        for i in range(4):
            u = _unit(rng)
            start = ScenarioStart(
                "perturbed", 0, 0, p0, q0, perturb_step=5, perturb_pos=OFFSET_M * u,
                perturb_quat=np.array([1.0, 0.0, 0.0, 0.0]),
            )  # fmt: skip
            push = WrenchPush()
            traj, _, _ = run_sim_episode(_Still(), env, start, 30, env_seed=0, push=push)
            moved = traj.pos[-1] - traj.pos[4]
            print(f"{env_id} push {i}: moved {100 * np.linalg.norm(moved):.1f} cm of "
                  f"{100 * OFFSET_M:.0f} cm, {_off_deg(moved, u):.0f} degrees off")  # fmt: skip
    finally:
        env.close()


def _torque_pushes(env_id: str) -> None:
    angle = np.deg2rad(TORQUE_ANGLE_DEG)
    for torque_nm in TORQUES_NM:
        rng = np.random.default_rng(1)
        for i in range(4):
            u, axis = _unit(rng), _unit(rng)
            env = HandPush(
                gym.make(env_id), force_world=120.0 * u, torque_world=torque_nm * axis,
                duration_s=1.0, start_step=4, stop_offset_m=TORQUE_OFFSET_M,
                stop_rotation_rad=angle, pause_policy=True,
            )  # fmt: skip
            try:
                env.reset(seed=0)
                for _ in range(29):
                    obs, *_ = env.step(np.zeros(6))
                rec = env.record
                settled = obs["eef_pos"] - rec.pos_start
            finally:
                env.close()
            moved = rec.pos_end - rec.pos_start
            print(f"{env_id} {torque_nm:.0f} N m push {i}: grip site moved "
                  f"{100 * np.linalg.norm(moved):.1f} cm for {100 * TORQUE_OFFSET_M:.0f} cm "
                  f"(settled {100 * np.linalg.norm(settled):.1f} cm), "
                  f"{_off_deg(settled, u):.0f} degrees off the force, rotated "
                  f"{np.degrees(np.linalg.norm(rec.rotation_rad)):.0f} of "
                  f"{TORQUE_ANGLE_DEG:.0f} degrees in {rec.n_steps} steps")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--torque", action="store_true", help="also the force + torque pushes")
    args = parser.parse_args()
    for env_id in ENV_IDS:
        _wrench_pushes(env_id)
        if args.torque:
            _torque_pushes(env_id)


if __name__ == "__main__":
    main()
