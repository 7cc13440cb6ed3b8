"""Fixtures of the rollout tests: a tiny station spec, a fake clock, a scripted action source."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from tactile_zoo.rollout import FakeClock, StationSpec, fake_spec


@pytest.fixture()
def spec() -> StationSpec:
    """Two joints and a gripper, one 6x8 camera, two 8x6 tactile sensors, 30 Hz."""
    return fake_spec({"wrist": (6, 8, 3)}, {"left": (8, 6, 3), "right": (8, 6, 3)}, num_joints=2)


@pytest.fixture()
def clock() -> FakeClock:
    return FakeClock(start_ns=10**12)


class Scripted:
    """An action source: a slow sine around the middle of the limits; ``done`` after
    ``stop_after`` steps when given. Remembers every action and reset it saw."""

    def __init__(self, spec: StationSpec, stop_after: int | None = None) -> None:
        self.spec = spec
        self.stop_after = stop_after
        self.steps = 0
        self.resets = 0
        self.actions: list[np.ndarray] = []

    def reset(self, obs: Any) -> None:
        self.resets += 1
        self.steps = 0

    def __call__(self, obs: Any) -> np.ndarray:
        low, high = np.asarray(self.spec.action_low), np.asarray(self.spec.action_high)
        a = (low + high) / 2 + 0.01 * np.sin(self.steps + np.arange(len(low)))
        self.steps += 1
        self.actions.append(a)
        return a

    def done(self) -> bool:
        return self.stop_after is not None and self.steps >= self.stop_after
