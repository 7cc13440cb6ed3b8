"""The :class:`Station` protocol: a robot, a simulator or a fake, as a rollout sees it.

A station is stepped by a :class:`~tactile_zoo.rollout.Recorder` (recording demonstrations) or a
:class:`~tactile_zoo.rollout.PolicyRunner` (running a policy); neither knows what is behind it.
The hardware adapters (:mod:`tactile_zoo.hw`) and the simulator (:mod:`tactile_zoo.sim`)
implement it. An observation is a plain mapping with LeRobot's key names, raw as the devices
deliver it (the policy's preprocessor turns it into model tensors)::

    observation.images.<camera>    uint8 (H, W, 3) RGB
    observation.tactile.<sensor>   uint8 (H, W, 3) in the sensor's colour order
                                   (StationSpec.tactile_color_order; "BGR" for a DIGIT)
    observation.state              float32 (state_dim,)
    observation.gripper_closed     bool
    timestamp.<stream>             int, host time in ns (time.monotonic_ns) at which that
                                   stream's frame or reading was taken; <stream> is
                                   "images.<camera>", "tactile.<sensor>" or "state"

An action is a float ``(action_dim,)`` array of absolute targets in
:attr:`StationSpec.action_names` order (7 joint positions in rad + a gripper command for the FR3
stations); a station never receives a delta.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX

#: Prefix of the host timestamp (ns) of each stream in an observation.
TIMESTAMP_PREFIX = "timestamp."

#: A raw observation (see the module docstring).
Observation = Mapping[str, Any]


def timestamp_key(stream: str) -> str:
    """``"images.wrist"`` -> ``"timestamp.images.wrist"``."""
    return TIMESTAMP_PREFIX + stream


@dataclass(frozen=True)
class StationSpec:
    """What a station delivers and accepts, fixed for its lifetime.

    Attributes:
        cameras: Camera name -> frame shape ``(H, W, 3)``.
        tactile: Tactile sensor name -> raw frame shape ``(H, W, 3)``.
        tactile_color_order: Channel order of the tactile frames (``"BGR"`` or ``"RGB"``).
        state_names: Names of the ``observation.state`` entries, in order.
        action_names: Names of the action entries, in order.
        action_low: Lowest allowed value of each action entry (joint limits, gripper range).
        action_high: Highest allowed value of each action entry.
        max_step: Largest change of each action entry between two consecutive control steps
            (rad for joints); a runner clamps to it.
        control_hz: Control rate the station is meant to be stepped at.
    """

    cameras: Mapping[str, tuple[int, int, int]]
    tactile: Mapping[str, tuple[int, int, int]]
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    max_step: tuple[float, ...]
    control_hz: float = 30.0
    tactile_color_order: str = "BGR"
    extras: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.action_names)
        for name in ("action_low", "action_high", "max_step"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"StationSpec.{name}: expected {n} entries (one per action name), got "
                    f"{len(getattr(self, name))}"
                )
        low, high = np.asarray(self.action_low), np.asarray(self.action_high)
        if not (np.isfinite(low).all() and np.isfinite(high).all() and (low < high).all()):
            raise ValueError(
                f"StationSpec: action limits must be finite with low < high, got {self.action_low}"
                f" .. {self.action_high}"
            )
        if not (np.asarray(self.max_step) > 0).all():
            raise ValueError(f"StationSpec.max_step must be positive, got {self.max_step}")
        if self.control_hz <= 0:
            raise ValueError(f"StationSpec.control_hz must be positive, got {self.control_hz}")
        if self.tactile_color_order not in ("BGR", "RGB"):
            raise ValueError(
                f"StationSpec.tactile_color_order: expected 'BGR' or 'RGB', got "
                f"{self.tactile_color_order!r}"
            )

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def action_dim(self) -> int:
        return len(self.action_names)

    def streams(self) -> tuple[str, ...]:
        """Every timestamped stream: ``images.<camera>``, ``tactile.<sensor>``, ``state``."""
        return (
            *(f"images.{c}" for c in self.cameras),
            *(f"tactile.{s}" for s in self.tactile),
            "state",
        )

    def observation_keys(self) -> tuple[str, ...]:
        """The data keys every observation of this station carries (timestamps aside)."""
        return (
            *(CAMERA_PREFIX + c for c in self.cameras),
            *(TACTILE_PREFIX + s for s in self.tactile),
            STATE_KEY,
            GRIPPER_CLOSED_KEY,
        )


@runtime_checkable
class Station(Protocol):
    """A robot, simulator or fake stepped at :attr:`StationSpec.control_hz`.

    ``reset`` moves to the start configuration of an episode and returns its first observation;
    ``observe`` returns the newest one without waiting for a new frame longer than a device
    needs; ``apply`` sends one absolute ``(action_dim,)`` target and returns at once; ``hold``
    keeps the current configuration (safe stop; the station stays usable); ``close`` releases the
    devices. Device failures raise (hardware: :class:`tactile_zoo.hw.DeviceError` subclasses).
    """

    spec: StationSpec

    def reset(self) -> Observation: ...

    def observe(self) -> Observation: ...

    def apply(self, action: np.ndarray) -> None: ...

    def hold(self) -> None: ...

    def close(self) -> None: ...


def station_spec(station: object) -> StationSpec:
    """The :class:`StationSpec` of ``station``; ``TypeError`` when it has none."""
    spec = getattr(station, "spec", None)
    if not isinstance(spec, StationSpec):
        raise TypeError(
            f"station: expected a Station with a StationSpec `spec`, got "
            f"{type(station).__name__} with spec {type(spec).__name__}"
        )
    return spec


def check_observation(obs: Observation, spec: StationSpec) -> None:
    """Raise naming the key when ``obs`` lacks a stream of ``spec`` or has the wrong shape."""
    missing = [k for k in spec.observation_keys() if k not in obs]
    missing += [timestamp_key(s) for s in spec.streams() if timestamp_key(s) not in obs]
    if missing:
        raise KeyError(f"observation is missing {missing}; got {sorted(obs)}")
    for prefix, shapes in ((CAMERA_PREFIX, spec.cameras), (TACTILE_PREFIX, spec.tactile)):
        for name, shape in shapes.items():
            frame = obs[prefix + name]
            if getattr(frame, "dtype", None) != np.uint8 or tuple(frame.shape) != tuple(shape):
                raise ValueError(
                    f"{prefix + name}: expected uint8 {tuple(shape)}, got "
                    f"{getattr(frame, 'dtype', type(frame).__name__)} "
                    f"{tuple(getattr(frame, 'shape', ()))}"
                )
    state = np.asarray(obs[STATE_KEY])
    if state.shape != (spec.state_dim,):
        raise ValueError(f"{STATE_KEY}: expected shape ({spec.state_dim},), got {state.shape}")
