"""``se3ds-collect-demos``: scripted-expert demonstrations of a se3ds_gym env, written to HDF5.

Examples (the shipped default datasets)::

    se3ds-collect-demos --env se3ds_gym/BoxOpening-v0 --n 6 --seed 0 \\
        --out se3ds_gym/data/box_opening_default.hdf5
    se3ds-collect-demos --env se3ds_gym/Pouring-v0 --n 6 --seed 0 \\
        --out se3ds_gym/data/pouring_default.hdf5
    se3ds-collect-demos --env se3ds_gym/BookShelving-v0 --n 6 --seed 0 \\
        --out se3ds_gym/data/book_shelving_default.hdf5
    se3ds-collect-demos --env se3ds_gym/PlateMoving-v0 --n 6 --seed 0 \\
        --out se3ds_gym/data/plate_moving_default.hdf5
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from se3ds_gym.envs.registration import ENV_IDS

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``se3ds-collect-demos``."""
    parser = argparse.ArgumentParser(
        prog="se3ds-collect-demos",
        description="Collect scripted-expert demonstrations of a se3ds_gym env into an HDF5 "
        "dataset (robomimic layout, read by se3ds_gym.load_demos_hdf5).",
    )
    parser.add_argument("--env", required=True, choices=ENV_IDS, help="Gymnasium id")
    parser.add_argument("--n", type=int, required=True, help="number of successful demos")
    parser.add_argument("--out", type=Path, required=True, help="output .hdf5 file")
    parser.add_argument("--seed", type=int, default=0, help="first reset seed (default 0)")
    parser.add_argument(
        "--hold", type=float, default=0.5, help="seconds the final pose is held (default 0.5)"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns the exit status (0 on success)."""
    from se3ds_gym.envs.datasets import write_demo_dataset  # the simulator loads here

    args = build_parser().parse_args(argv)
    t0 = time.perf_counter()
    path, col = write_demo_dataset(args.out, args.env, args.n, seed=args.seed, hold_s=args.hold)
    n_samples = sum(d.n_samples for d in col.demos)
    print(
        f"{path}: {len(col.demos)} demos, {n_samples} samples, seeds {col.seeds}"
        f"{f', failed seeds {col.failed_seeds}' if col.failed_seeds else ''}; "
        f"{path.stat().st_size / 1024:.0f} KiB in {time.perf_counter() - t0:.1f} s"
    )
    return 0
