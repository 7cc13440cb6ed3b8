from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.constants import GRIPPER_CLOSED_KEY, STATE_KEY
from tactile_zoo.sim.gym import ENV_IDS, register
from tactile_zoo.sim.scene import HOME_Q

gymnasium = pytest.importorskip("gymnasium")


def test_registered_env_resets_and_steps_with_the_station_keys() -> None:
    assert register() == ENV_IDS and register() == ENV_IDS  # idempotent
    assert "tactile_zoo/Wipe-v0" in gymnasium.registry
    env = gymnasium.make("tactile_zoo/PressHold-v0", seed=2, camera_hw=(24, 32))
    obs, info = env.reset(seed=5)
    keys = {
        "observation.images.front",
        "observation.images.wrist",
        "observation.tactile.left",
        "observation.tactile.right",
        STATE_KEY,
        GRIPPER_CLOSED_KEY,
    }
    assert set(obs) == keys
    assert env.observation_space.contains(obs)
    assert set(info["stages"]) == {
        "initialisation",
        "grasp",
        "task_attempt",
        "task_completion",
        "task_termination",
    }
    action = obs[STATE_KEY].astype(np.float64)
    action[7] = 0.006  # keep the peg held
    obs2, reward, terminated, truncated, info = env.step(action)
    assert env.observation_space.contains(obs2)
    assert reward == 0.0 and not terminated and not truncated
    assert "stiffness" in info["params"]
    # Same seed, same first observation.
    again, _ = env.reset(seed=5)
    np.testing.assert_array_equal(
        again["observation.tactile.left"], obs["observation.tactile.left"]
    )
    env.close()


def test_delta_actions_move_relative_to_the_state() -> None:
    register()
    env = gymnasium.make(
        "tactile_zoo/TouchSqueeze-v0", action_mode="delta", cameras=(), tactile=False
    )
    obs, _ = env.reset(seed=0)
    assert set(obs) == {STATE_KEY, GRIPPER_CLOSED_KEY}
    delta = np.zeros(8)
    delta[0] = 0.03
    delta[7] = 0.08
    for _ in range(8):
        obs, *_ = env.step(delta)
    # Each step targets state + delta: joint 1 keeps moving, the others hold.
    assert obs[STATE_KEY][0] > 0.05
    np.testing.assert_allclose(obs[STATE_KEY][1:7], HOME_Q[1:], atol=0.02)
    env.close()
