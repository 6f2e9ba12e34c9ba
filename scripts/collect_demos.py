#!/usr/bin/env python
"""Thin wrapper of the ``se3ds-collect-demos`` console command (see its ``--help``)."""

from se3ds_gym.envs.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
