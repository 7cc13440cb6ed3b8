"""Rollouts on any :class:`Station` (robot, simulator, fake): recording and running policies.

This package knows nothing of real devices or simulators; :mod:`tactile_zoo.hw` and
:mod:`tactile_zoo.sim` implement :class:`Station`.
"""

from .station import (
    TIMESTAMP_PREFIX,
    Observation,
    Station,
    StationSpec,
    check_observation,
    timestamp_key,
)

__all__ = [
    "TIMESTAMP_PREFIX",
    "Observation",
    "Station",
    "StationSpec",
    "check_observation",
    "timestamp_key",
]
