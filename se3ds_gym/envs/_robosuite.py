"""The envs' one import of robosuite, with a message that does not concern them filtered out.

Importing robosuite 1.5.2 logs, on its logger ``robosuite_logs``, that it could not load the
mink-based whole-body IK of its GR1 humanoid (an optional controller of another robot). These
envs drive a Panda with robosuite's OSC and never use that controller (their reset IK,
:mod:`se3ds_gym.envs._ik`, calls mink directly), so the message only alarms: every process
that builds an env, each worker of a parallel evaluation included, printed it. A filter on
that logger, installed before robosuite is imported, drops that one message; every other
record of robosuite is left alone.
"""

from __future__ import annotations

import logging

__all__ = [
    "GR1_IK_MESSAGE",
    "ROBOSUITE_LOGGER",
    "ManipulationEnv",
    "ManipulationTask",
    "TableArena",
    "load_composite_controller_config",
]

#: Name of robosuite's logger.
ROBOSUITE_LOGGER = "robosuite_logs"
#: How the dropped message starts.
GR1_IK_MESSAGE = "Could not load the mink-based whole-body IK"


class _DropGR1IKMessage(logging.Filter):
    """Drops robosuite's record about the GR1 whole-body IK; passes every other record."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (isinstance(record.msg, str) and record.msg.startswith(GR1_IK_MESSAGE))


_logger = logging.getLogger(ROBOSUITE_LOGGER)
if not any(isinstance(f, _DropGR1IKMessage) for f in _logger.filters):
    _logger.addFilter(_DropGR1IKMessage())

# robosuite is imported after the filter is in place (it logs while it is imported).
from robosuite.controllers import load_composite_controller_config  # noqa: E402
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv  # noqa: E402
from robosuite.models.arenas import TableArena  # noqa: E402
from robosuite.models.tasks import ManipulationTask  # noqa: E402
