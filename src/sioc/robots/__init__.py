"""The paper's robots as plain model data (and the serial arm's disturbance of eq 55), and a
registry by name."""
from __future__ import annotations

import inspect
from typing import Callable

from ..errors import ModelError

from .chain import spatial_chain
from .delta import DELTA_GEOMETRY, DELTA_TABLE_III, delta_robot
from .serial_arm import SERIAL_ARM_Q0, paper_disturbance, serial_arm
from .spatial3 import spatial_arm3

ROBOTS: dict[str, Callable] = {"serial_arm": serial_arm, "delta": delta_robot}
#: test robots beyond the paper's, by name (not in :data:`ROBOTS`, the CLI's and the contract
#: test's registry): the studies accept them as ``robot``
TEST_ROBOTS: dict[str, Callable] = {"spatial3": spatial_arm3}

__all__ = ["serial_arm", "SERIAL_ARM_Q0", "paper_disturbance", "delta_robot", "DELTA_TABLE_III", "DELTA_GEOMETRY", "ROBOTS", "get_robot", "spatial_chain",
           "spatial_arm3", "TEST_ROBOTS"]


def get_robot(name, **options):
    """Build a registered robot by name (or call a builder passed directly)."""
    if callable(name):
        return name(**options)
    try:
        builder = ROBOTS[name]
    except (KeyError, TypeError):
        raise ModelError(f"unknown robot {name!r}; valid: {sorted(ROBOTS)}") from None
    valid = inspect.signature(builder).parameters
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ModelError(f"robot {name!r} has no option(s) {unknown}; valid: {sorted(valid)}")
    return builder(**options)
