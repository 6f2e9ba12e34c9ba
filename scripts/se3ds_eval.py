#!/usr/bin/env python
"""Thin wrapper of the ``se3ds-eval`` console command (see ``se3ds-eval --help``)."""

from se3ds_gym.evaluation.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
