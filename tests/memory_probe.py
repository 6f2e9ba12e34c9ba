"""Peak traced memory of a call, for the tests that bound what a hostile file may allocate."""

from __future__ import annotations

import tracemalloc


def peak_mib(fn) -> float:
    """Peak Python-traced allocation in MiB while ``fn()`` runs (its exceptions propagate)."""
    tracemalloc.start()
    try:
        fn()
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return peak / 2**20
