"""The Station protocol's static description rejects what a runner could not use safely."""

from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.rollout import StationSpec, check_observation, timestamp_key


def _spec(**kw: object) -> StationSpec:
    base: dict[str, object] = dict(
        cameras={"wrist": (4, 6, 3)},
        tactile={"left": (8, 6, 3)},
        state_names=("q0", "q1"),
        action_names=("q0", "g"),
        action_low=(-1.0, 0.0),
        action_high=(1.0, 1.0),
        max_step=(0.1, 1.0),
    )
    base.update(kw)
    return StationSpec(**base)  # type: ignore[arg-type]


def test_limits_must_match_the_action_layout() -> None:
    with pytest.raises(ValueError, match="action_low: expected 2"):
        _spec(action_low=(-1.0,))
    with pytest.raises(ValueError, match="low < high"):
        _spec(action_high=(1.0, 0.0))
    with pytest.raises(ValueError, match="max_step"):
        _spec(max_step=(0.1, 0.0))


def test_check_observation_names_the_bad_stream() -> None:
    spec = _spec()
    obs = {
        "observation.images.wrist": np.zeros((4, 6, 3), np.uint8),
        "observation.tactile.left": np.zeros((8, 6, 3), np.uint8),
        "observation.state": np.zeros(2, np.float32),
        "observation.gripper_closed": False,
        **{timestamp_key(s): 0 for s in spec.streams()},
    }
    check_observation(obs, spec)
    with pytest.raises(ValueError, match="observation.tactile.left: expected uint8"):
        check_observation({**obs, "observation.tactile.left": np.zeros((8, 6, 3))}, spec)
    del obs[timestamp_key("state")]
    with pytest.raises(KeyError, match="timestamp.state"):
        check_observation(obs, spec)
