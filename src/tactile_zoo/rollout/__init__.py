"""Rollouts on any :class:`Station` (robot, simulator, fake): recording and running policies.

This package knows nothing of real devices or simulators; :mod:`tactile_zoo.hw` and
:mod:`tactile_zoo.sim` implement :class:`Station`. :class:`Recorder` records demonstrations, :class:`PolicyRunner`
runs a trained policy,
:mod:`.safety` holds the invariants every command passes (:class:`CommandGuard`),
:class:`FakeStation` serves arrays for tests and demos, :mod:`.clock` paces loops on an
injectable clock, :mod:`.sync` matches streams by host timestamp.
"""

from .clock import Clock, FakeClock, MonotonicClock, RateLimiter
from .fake import FakeDeviceError, FakeStation, fake_spec
from .recorder import ActionSource, EpisodeRecord, Recorder, RecordingWriteError
from .runner import PolicyRunner, RolloutLog, RolloutPolicy, StepLog
from .safety import CommandGuard, InvalidActionError, UnsafeCommand, joint_step_limits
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
    "CommandGuard",
    "EpisodeRecord",
    "FakeClock",
    "FakeDeviceError",
    "FakeStation",
    "InvalidActionError",
    "MonotonicClock",
    "Observation",
    "PolicyRunner",
    "RateLimiter",
    "Recorder",
    "RecordingWriteError",
    "RolloutLog",
    "RolloutPolicy",
    "Station",
    "StationSpec",
    "StepLog",
    "UnsafeCommand",
    "check_observation",
    "fake_spec",
    "joint_step_limits",
    "nearest_frame",
    "nearest_index",
    "stream_ages",
    "synchronize",
    "timestamp_key",
]
