from __future__ import annotations

import hashlib

import numpy as np
import pytest

from tactile_zoo.constants import GRIPPER_CLOSED_KEY, TACTILE_PREFIX
from tactile_zoo.rollout import Station, check_observation
from tactile_zoo.sim.digit import DIGIT_SHAPE
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.experts import make_expert
from tactile_zoo.sim.tasks import GRIP_STEPS
from tactile_zoo.transforms import DEFAULT_NUM_BACKGROUND_FRAMES
from tactile_zoo.validation import background_contact_message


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


@pytest.mark.parametrize("task", ["TouchSqueeze", "PressHold", "Wipe"])
def test_background_frames_touch_nothing_in_every_task(task: str) -> None:
    # Issue 22: the blank frames averaged into the tactile background (the recorder's first
    # num_background_frames, and the runner's observations before the first action) must not
    # contain the grasp. In-hand tasks start open around a floating object and grip after.
    station = SimStation(task, seed=1, cameras=())
    expert = make_expert(station)
    obs = station.reset()
    expert.reset(obs)
    closed = []
    for _ in range(DEFAULT_NUM_BACKGROUND_FRAMES):
        assert all(t.normal == 0 and not t.geoms for t in station.touch().values())
        for sensor in station.sensors:
            frame = obs[TACTILE_PREFIX + sensor].astype(np.float32)
            change = np.abs(frame - station._shaders[sensor].background)
            assert float(change.mean()) < 1.5 and float(change.max()) <= 10
        closed.append(obs[GRIPPER_CLOSED_KEY])
        station.apply(expert(obs))
        obs = station.observe()
    assert background_contact_message(np.array(closed), DEFAULT_NUM_BACKGROUND_FRAMES) is None
    if station.task.in_hand_body() is not None:
        for _ in range(GRIP_STEPS - DEFAULT_NUM_BACKGROUND_FRAMES):
            station.apply(expert(obs))
            obs = station.observe()
        # Gripped, and the object no longer floats.
        assert all(t.normal > 2.0 for t in station.touch().values())
        assert station.model.body_gravcomp[station.task.in_hand_body()] == 0.0
    station.close()


def test_grasped_start_keeps_the_old_hand_over() -> None:
    # The server mode's hand-over: the object already held at reset.
    station = SimStation("PressHold", seed=1, cameras=(), tactile=False, grasp_at_start=True)
    station.reset()
    assert all(t.normal > 2.0 for t in station.touch().values())
    station.close()


def test_the_gripper_flag_follows_the_close_command_whatever_the_width() -> None:
    # As on the real station (a close command sets it), not a width threshold: the wide blocks
    # of TouchSqueeze are held at openings above half the gripper's range.
    station = SimStation("TouchSqueeze", seed=0, cameras=())
    expert = make_expert(station)
    obs = station.reset()
    while station.task.rest_width < 0.055:  # a wide block
        obs = station.reset()
    expert.reset(obs)
    flags = [bool(obs[GRIPPER_CLOSED_KEY])]
    while not station.stages()["task_attempt"]:
        station.apply(expert(obs))
        obs = station.observe()
        flags.append(bool(obs[GRIPPER_CLOSED_KEY]))
        assert len(flags) < 300, "the expert never reached the window"
    assert station.action[7] > 0.045  # held wider than the old threshold (half the range)
    assert not flags[0] and flags[-1]
    assert flags == sorted(flags)  # open, then closed from the first close command on
    station.close()
