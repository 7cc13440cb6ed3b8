from __future__ import annotations

import hashlib

import numpy as np
import pytest

from tactile_zoo.rollout import Station, check_observation
from tactile_zoo.sim.digit import DIGIT_SHAPE
from tactile_zoo.sim.env import SimStation


def _run(seed: int, steps: int = 6) -> str:
    station = SimStation("PressHold", seed=seed, camera_hw=(48, 64), clock="sim")
    h = hashlib.sha256()
    obs = station.reset()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        action = station.action + np.r_[rng.normal(0, 0.01, 7), 0.0]
        station.apply(action)
        h.update(action.tobytes())
        obs = station.observe()
        for key in sorted(obs):
            h.update(key.encode() + np.asarray(obs[key]).tobytes())
    station.close()
    return h.hexdigest()


def test_same_seed_same_observations_and_actions() -> None:
    assert _run(3) == _run(3)
    assert _run(3) != _run(4)


def test_station_protocol_and_observation_shapes() -> None:
    station = SimStation("TouchSqueeze", seed=0, camera_hw=(48, 64))
    assert isinstance(station, Station)
    obs = station.reset()
    check_observation(obs, station.spec)
    assert obs["observation.tactile.left"].shape == DIGIT_SHAPE
    assert station.spec.tactile_color_order == "BGR"
    with pytest.raises(ValueError, match="expected a finite"):
        station.apply(np.zeros(3))
    station.close()
