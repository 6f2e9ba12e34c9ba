"""The envs' one import of gymnasium-robotics, with a notice that does not concern them dropped.

Importing gymnasium-robotics 1.2.1-1.4.2 prints to stderr, from the ``farama_notifications``
table, that three of its Adroit hand envs changed their rewards (advice for users of those
envs). The goal ids here only take ``GoalEnv`` from it, so the notice only alarms: every process
that builds a goal env, each worker of a parallel evaluation included, printed it. Before the
import, that one entry of the table is removed, if it is the known Adroit notice; any other
notice of any package is left alone.
"""

from __future__ import annotations

__all__ = ["ADROIT_NOTICE", "GoalEnv"]

#: How the dropped notice starts.
ADROIT_NOTICE = "AdroitHandRelocateDense-v1, AdroitHandHammerDense-v1, AdroitHandDoorDense-v1"


def _drop_adroit_notice() -> None:
    try:
        from farama_notifications import notifications
    except ImportError:  # an optional dependency of gymnasium-robotics
        return
    table = notifications.get("gymnasium_robotics")
    if not isinstance(table, dict):
        return
    for version in [v for v, msg in table.items() if str(msg).startswith(ADROIT_NOTICE)]:
        del table[version]


_drop_adroit_notice()

# gymnasium-robotics is imported after the notice is dropped (it prints while it is imported).
from gymnasium_robotics.core import GoalEnv  # noqa: E402
