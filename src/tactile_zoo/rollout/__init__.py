"""Rollouts on any :class:`Station` (robot, simulator, fake): recording and running policies.

This package knows nothing of real devices or simulators; :mod:`tactile_zoo.hw` and
:mod:`tactile_zoo.sim` implement :class:`Station`. :class:`Recorder` records demonstrations, :class:`PolicyRunner`
runs a trained policy,
:class:`FakeStation` serves arrays for tests and demos, :mod:`.clock` paces loops on an
injectable clock, :mod:`.sync` matches streams by host timestamp.
"""

from .clock import Clock, FakeClock, MonotonicClock, RateLimiter
from .fake import FakeDeviceError, FakeStation, fake_spec
from .recorder import ActionSource, EpisodeRecord, Recorder
from .runner import PolicyRunner, RolloutLog, RolloutPolicy, StepLog
from .station import (
    TIMESTAMP_PREFIX,
    Observation,
    Station,
    StationSpec,
    check_observation,
    timestamp_key,
)
from .sync import nearest_frame, nearest_index, stream_ages, synchronize

__all__ = [
    "TIMESTAMP_PREFIX",
    "ActionSource",
    "Clock",
    "EpisodeRecord",
    "FakeClock",
    "FakeDeviceError",
    "FakeStation",
    "MonotonicClock",
    "Observation",
    "PolicyRunner",
    "RateLimiter",
    "Recorder",
    "RolloutLog",
    "RolloutPolicy",
    "Station",
    "StationSpec",
    "StepLog",
    "check_observation",
    "fake_spec",
    "nearest_frame",
    "nearest_index",
    "stream_ages",
    "synchronize",
    "timestamp_key",
]
