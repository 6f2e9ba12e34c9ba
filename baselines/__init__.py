"""Baseline policies with the same interface as :mod:`policies` (neural ODE)."""

from baselines.node import NODE_PRESETS, NODEPolicy

__all__ = ["NODE_PRESETS", "NODEPolicy"]
