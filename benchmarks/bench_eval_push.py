"""What the sim ``perturbed`` scenario's push does: ``WrenchPush`` through the harness.

A zero-twist policy, reset to each env's seed-0 start pose; a 4 cm offset requested in four
seeded random directions at step 5. Prints how far the hand moved and how far off the
requested direction, per env.

    python benchmarks/bench_eval_push.py
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import se3ds_gym  # noqa: F401  (registers the envs)
from se3ds_gym.evaluation import WrenchPush, run_sim_episode
from se3ds_gym.evaluation.scenarios import ScenarioStart

ENV_IDS = ("se3ds_gym/BoxOpening-v0", "se3ds_gym/Pouring-v0")
OFFSET_M = 0.04


class _Still:
    def predict(self, pos, quat):
        return np.zeros(3), np.zeros(3)


def main() -> None:
    for env_id in ENV_IDS:
        env = gym.make(env_id)
        try:
            obs, _ = env.reset(seed=0)
            p0, q0 = obs["eef_pos"].copy(), obs["eef_quat"].copy()
            rng = np.random.default_rng(1)
            for i in range(4):
                u = rng.normal(size=3)
                u /= np.linalg.norm(u)
                start = ScenarioStart(
                    "perturbed", 0, 0, p0, q0, perturb_step=5, perturb_pos=OFFSET_M * u,
                    perturb_quat=np.array([1.0, 0.0, 0.0, 0.0]),
                )  # fmt: skip
                push = WrenchPush()
                traj, _, _ = run_sim_episode(_Still(), env, start, 30, env_seed=0, push=push)
                moved = traj.pos[-1] - traj.pos[4]
                dist = float(np.linalg.norm(moved))
                angle = float(np.degrees(np.arccos(np.clip(moved @ u / dist, -1.0, 1.0))))
                print(f"{env_id} push {i}: moved {100 * dist:.1f} cm of {100 * OFFSET_M:.0f} cm, "
                      f"{angle:.0f} degrees off")  # fmt: skip
        finally:
            env.close()


if __name__ == "__main__":
    main()
