"""A :class:`Station` made of arrays: for tests, demos, docs and soak runs, no devices needed.

:class:`FakeStation` serves recorded (or generated) frames one per observation, stamps every
stream with the host time of an injectable :class:`~tactile_zoo.rollout.clock.Clock`, can make
streams late (``lag_s``), make observations slow (``observe_s``, which is how a test injects
deadline misses) and fail at a chosen call (``fail_at_step``, an unplugged device or a Ctrl-C).
It refuses a target outside the spec's limits, so a runner's clamping is checked end to end.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX
from .clock import Clock, MonotonicClock
from .station import StationSpec, timestamp_key

#: Frames generated per stream when none are given (cycled).
_GENERATED_FRAMES = 8

Schedule = float | Sequence[float]


class FakeDeviceError(RuntimeError):
    """What a :class:`FakeStation` raises at ``fail_at_step`` by default (an unplugged device)."""


def _at(schedule: Schedule | None, i: int) -> float:
    """Entry ``i`` of a per-call schedule: a constant, or a sequence (0 past its end)."""
    if schedule is None:
        return 0.0
    if isinstance(schedule, int | float):
        return float(schedule)
    return float(schedule[i]) if i < len(schedule) else 0.0


class FakeStation:
    """A station serving arrays (see the module docstring).

    Args:
        spec: What the station delivers and accepts.
        images: Camera -> ``(T, H, W, 3)`` uint8 RGB frames; cameras not given get random
            frames of the spec's shape.
        tactile: Sensor -> ``(T, H, W, 3)`` uint8 frames in ``spec.tactile_color_order``;
            missing sensors get random frames.
        state: ``(T, state_dim)`` states served in turn; ``None``: the state tracks the last
            applied target on the entries whose names are action names (others stay 0), as a
            perfect position controller would, starting at the middle of the limits.
        gripper_closed: ``(T,)`` flags; ``None``: all ``False``.
        clock: Time source for the timestamps and for ``observe_s`` (default the host clock).
        fail_at_step: Call index (counting every :meth:`reset` and :meth:`observe` since
            construction, from 0) at which the station raises ``fail_with`` once.
        fail_with: Exception (class or instance) raised at ``fail_at_step``; default
            :class:`FakeDeviceError`. ``KeyboardInterrupt`` models a Ctrl-C.
        lag_s: Stream (``"images.<camera>"``, ``"tactile.<sensor>"``, ``"state"``) -> how old
            its reading is when observed, in s: a constant or one entry per call.
        observe_s: Time each observation takes (the clock advances or sleeps), a constant or
            one entry per call.
        stream_hz: Stream -> the rate its device delivers readings at: the reading served was
            taken at the last tick of that rate's grid (a 60 Hz DIGIT's frame is up to 16.7 ms
            old), before ``lag_s`` is applied. Streams not named are stamped at the call.
        seed: Seed of the generated frames.

    Frame ``i`` of every stream is served at the ``i``-th call since the last :meth:`reset`
    (which serves frame 0), cycling through ``T`` frames. Calls made: :attr:`calls`; targets
    received: :attr:`applied`; holds: :attr:`holds`.
    """

    def __init__(
        self,
        spec: StationSpec,
        *,
        images: Mapping[str, np.ndarray] | None = None,
        tactile: Mapping[str, np.ndarray] | None = None,
        state: np.ndarray | None = None,
        gripper_closed: np.ndarray | None = None,
        clock: Clock | None = None,
        fail_at_step: int | None = None,
        fail_with: BaseException | type[BaseException] = FakeDeviceError,
        lag_s: Mapping[str, Schedule] | None = None,
        observe_s: Schedule = 0.0,
        stream_hz: Mapping[str, float] | None = None,
        seed: int = 0,
    ) -> None:
        if not isinstance(spec, StationSpec):
            raise TypeError(f"spec: expected a StationSpec, got {type(spec).__name__}")
        self.spec = spec
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        rng = np.random.default_rng(seed)
        self._frames: dict[str, np.ndarray] = {}
        for prefix, shapes, given in (
            (CAMERA_PREFIX, spec.cameras, images or {}),
            (TACTILE_PREFIX, spec.tactile, tactile or {}),
        ):
            unknown = sorted(set(given) - set(shapes))
            if unknown:
                raise ValueError(
                    f"FakeStation: frames for {unknown}, not in the spec {list(shapes)}"
                )
            for name, shape in shapes.items():
                frames = given.get(name)
                if frames is None:
                    frames = rng.integers(0, 256, (_GENERATED_FRAMES, *shape), dtype=np.uint8)
                frames = np.asarray(frames)
                if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != tuple(shape):
                    raise ValueError(
                        f"FakeStation: {prefix + name} expected uint8 (T, {', '.join(map(str, shape))}) "
                        f"frames, got {frames.dtype} {frames.shape}"
                    )
                self._frames[prefix + name] = frames
        if state is not None:
            state = np.asarray(state, dtype=np.float32)
            if state.ndim != 2 or state.shape[1] != spec.state_dim:
                raise ValueError(
                    f"FakeStation: state expected (T, {spec.state_dim}), got {state.shape}"
                )
        self._state = state
        self._gripper = None if gripper_closed is None else np.asarray(gripper_closed, dtype=bool)
        self._tracked = np.zeros(spec.state_dim, dtype=np.float32)
        mid = (np.asarray(spec.action_low) + np.asarray(spec.action_high)) / 2
        for j, name in enumerate(spec.action_names):
            if name in spec.state_names:
                self._tracked[spec.state_names.index(name)] = mid[j]
        unknown_streams = sorted(set(lag_s or {}) - set(spec.streams()))
        if unknown_streams:
            raise ValueError(
                f"FakeStation: lag_s names {unknown_streams}, streams are {list(spec.streams())}"
            )
        unknown_streams = sorted(set(stream_hz or {}) - set(spec.streams()))
        if unknown_streams:
            raise ValueError(
                f"FakeStation: stream_hz names {unknown_streams}, streams are {list(spec.streams())}"
            )
        self._period_ns = {s: round(1e9 / float(hz)) for s, hz in (stream_hz or {}).items()}
        if any(p <= 0 for p in self._period_ns.values()):
            raise ValueError(f"FakeStation: stream_hz must be positive, got {stream_hz}")
        self.lag_s = dict(lag_s or {})
        self.observe_s = observe_s
        self.fail_at_step = fail_at_step
        self.fail_with = fail_with
        #: Calls of reset() and observe() so far.
        self.calls = 0
        #: Every target received by apply(), in order.
        self.applied: list[np.ndarray] = []
        #: How many times hold() was called.
        self.holds = 0
        self.closed = False
        self._index = 0

    def _observation(self) -> dict[str, Any]:
        call = self.calls
        self.calls += 1
        if self.fail_at_step is not None and call == self.fail_at_step:
            err = self.fail_with
            raise err(f"fake device failed at call {call}") if isinstance(err, type) else err
        if self.closed:
            raise FakeDeviceError("FakeStation is closed")
        now = self.clock.now_ns()
        i = self._index
        self._index += 1
        obs: dict[str, Any] = {key: frames[i % len(frames)] for key, frames in self._frames.items()}
        if self._state is not None:
            obs[STATE_KEY] = self._state[i % len(self._state)].copy()
        else:
            obs[STATE_KEY] = self._tracked.copy()
        obs[GRIPPER_CLOSED_KEY] = (
            bool(self._gripper[i % len(self._gripper)]) if self._gripper is not None else False
        )
        for stream in self.spec.streams():
            period = self._period_ns.get(stream)
            taken = now - now % period if period else now
            obs[timestamp_key(stream)] = taken - round(_at(self.lag_s.get(stream), call) * 1e9)
        self.clock.sleep(_at(self.observe_s, call))
        return obs

    def reset(self) -> dict[str, Any]:
        """Rewind to frame 0 and return it."""
        self._index = 0
        return self._observation()

    def observe(self) -> dict[str, Any]:
        """The next frame of every stream."""
        return self._observation()

    def apply(self, action: np.ndarray) -> None:
        """Record the target; raise ``ValueError`` if it is malformed or outside the limits."""
        a = np.asarray(action, dtype=np.float64)
        spec = self.spec
        if a.shape != (spec.action_dim,):
            raise ValueError(
                f"FakeStation.apply: expected shape ({spec.action_dim},), got {a.shape}"
            )
        low, high = np.asarray(spec.action_low), np.asarray(spec.action_high)
        if not np.isfinite(a).all() or (a < low).any() or (a > high).any():
            raise ValueError(f"FakeStation.apply: target {a} outside the limits {low} .. {high}")
        self.applied.append(a.copy())
        for j, name in enumerate(spec.action_names):
            if name in spec.state_names:
                self._tracked[spec.state_names.index(name)] = a[j]

    def hold(self) -> None:
        self.holds += 1

    def close(self) -> None:
        self.closed = True


def fake_spec(
    cameras: Mapping[str, tuple[int, int, int]] | None = None,
    tactile: Mapping[str, tuple[int, int, int]] | None = None,
    *,
    num_joints: int = 7,
    control_hz: float = 30.0,
    max_step: float = 0.05,
    tactile_color_order: str = "BGR",
) -> StationSpec:
    """A station spec in the FR3 layout: ``num_joints`` joints (limits +-2.8 rad, at most
    ``max_step`` rad per step) and a gripper (state: its opening 0..1; action: command 0..1).

    Defaults: one 24x32 camera ``"wrist"``, two 64x48 sensors ``"left"``/``"right"``.
    """
    joints = tuple(f"joint_{i}" for i in range(num_joints))
    return StationSpec(
        cameras=dict(cameras) if cameras is not None else {"wrist": (24, 32, 3)},
        tactile=dict(tactile)
        if tactile is not None
        else {"left": (64, 48, 3), "right": (64, 48, 3)},
        state_names=(*joints, "gripper_opening"),
        action_names=(*joints, "gripper"),
        action_low=(*([-2.8] * num_joints), 0.0),
        action_high=(*([2.8] * num_joints), 1.0),
        max_step=(*([max_step] * num_joints), 1.0),
        control_hz=control_hz,
        tactile_color_order=tactile_color_order,
    )
