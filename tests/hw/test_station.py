"""FR3Station on fake devices: the Station protocol, limits, device errors, recording."""

from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX
from tactile_zoo.hw import (
    DeviceReadError,
    FakeArm,
    FakeDigit,
    FakeRealSense,
    FR3Station,
    FR3StationConfig,
)
from tactile_zoo.hw.franka import FR3_HOME, FR3_Q_MAX, FR3_Q_MIN
from tactile_zoo.rollout import Recorder, Station, check_observation


def make_station(*, digit_fail_after: int | None = None, **kw) -> FR3Station:
    return FR3Station(
        FakeArm(tau_s=0.01),
        {"front": FakeRealSense(np.zeros((1, 24, 32, 3), np.uint8), fps=60)},
        {
            "left": FakeDigit(
                np.zeros((1, 16, 12, 3), np.uint8), fps=60, fail_after=digit_fail_after
            ),
            "right": FakeDigit(np.ones((1, 16, 12, 3), np.uint8), fps=60),
        },
        **kw,
    )


def test_observations_follow_the_station_contract() -> None:
    with make_station() as station:
        assert isinstance(station, Station)
        spec = station.spec
        assert spec.cameras == {"front": (24, 32, 3)}
        assert spec.tactile == {"left": (16, 12, 3), "right": (16, 12, 3)}
        assert spec.tactile_color_order == "BGR"
        assert spec.action_low[:7] == FR3_Q_MIN and spec.action_high[:7] == FR3_Q_MAX
        obs = station.reset()
        check_observation(obs, spec)
        assert obs[STATE_KEY].shape == (8,) and obs[STATE_KEY].dtype == np.float32
        np.testing.assert_allclose(obs[STATE_KEY][:7], FR3_HOME, atol=1e-6)
        assert obs[CAMERA_PREFIX + "front"].shape == (24, 32, 3)
        assert int(obs[TACTILE_PREFIX + "right"][0, 0, 0]) == 1
        assert obs[GRIPPER_CLOSED_KEY] is False


def test_apply_clips_to_the_joint_limits_and_drives_the_gripper() -> None:
    with make_station() as station:
        station.reset()
        arm = station.arm
        assert isinstance(arm, FakeArm)
        station.apply(np.array([9.0, -9.0, 0, -1.0, 0, 1.0, 0, 1.0]))
        sent = arm.targets[-1]
        assert (sent >= np.asarray(FR3_Q_MIN)).all() and (sent <= np.asarray(FR3_Q_MAX)).all()
        assert sent[0] == FR3_Q_MAX[0] and sent[1] == FR3_Q_MIN[1]
        assert station.observe()[GRIPPER_CLOSED_KEY] is True
        with pytest.raises(ValueError, match="non-finite"):
            station.apply(np.array([np.nan] * 8))
        assert arm.holds == 1  # a NaN action holds the arm
        with pytest.raises(ValueError, match=r"shape \(8,\)"):
            station.apply(np.zeros(7))


def test_wrong_colour_order_is_refused() -> None:
    with pytest.raises(ValueError, match="BGR"):
        FR3Station(FakeArm(), {}, {"left": FakeRealSense()})


def test_an_unplugged_digit_interrupts_the_recording_and_keeps_it_partial(tmp_path) -> None:
    from tactile_zoo.hw.commands import HoldSource

    station = make_station(digit_fail_after=30)
    try:
        recorder = Recorder(station, tmp_path, task="t", fps=30, max_age_s=0.5)
        first = recorder.record_episode(HoldSource(), 5)
        assert first.complete and first.path is not None and first.path.is_file()
        second = recorder.record_episode(HoldSource(), 200)
        assert not second.complete
        assert "unplugged" in (second.interrupted_by or "")
        with pytest.raises(DeviceReadError):  # the dead sensor keeps saying so
            station.observe()
    finally:
        station.close()
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["episode_000000.hdf5", "episode_000001.hdf5.partial"]


def test_from_config_builds_fakes_and_checks_serials() -> None:
    cfg = FR3StationConfig(fake_sensors=True, fake_arm=True, camera_width=32, camera_height=24)
    with FR3Station.from_config(cfg) as station:
        assert set(station.spec.cameras) == {"front", "wrist"}
        assert station.spec.tactile["left"] == (320, 240, 3)
        check_observation(station.observe(), station.spec)
    with pytest.raises(ValueError, match="no serial for"):
        FR3StationConfig(fake_sensors=False)
    with pytest.raises(ValueError, match="7 joint"):
        FR3StationConfig(fake_sensors=True, home=(0.0,) * 6)
