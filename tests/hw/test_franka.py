"""FrankaArm's motion bookkeeping against a scripted robot (no franky needed).

franky-sim drives the adapter end to end in test_franka_sim.py; here a stand-in robot loses
stops on purpose, which a live server does only now and then.
"""

from __future__ import annotations

import logging
from types import SimpleNamespace

import pytest

from tactile_zoo.hw import DeviceError, FrankaArm
from tactile_zoo.hw import franka as franka_module


class _FrankyError(Exception):
    pass


class _Robot:
    """Ends its motion after ``lost_stops`` stops were ignored; ``fail`` makes the join
    raise the motion's error instead."""

    def __init__(self, lost_stops: int, fail: bool = False) -> None:
        self.lost_stops, self.fail = lost_stops, fail
        self.stops = 0
        self.has_errors = False
        self.waits: list[float | None] = []

    def stop(self) -> None:
        self.stops += 1

    def join_motion(self, timeout: float | None = None) -> bool:
        self.waits.append(timeout)
        if self.fail:
            raise _FrankyError("torque signal timed out")
        return self.stops > self.lost_stops


def _arm(robot: _Robot, mode: str = "track") -> FrankaArm:
    arm = FrankaArm("127.0.0.2")
    arm._robot, arm._franky, arm._mode = robot, SimpleNamespace(Exception=_FrankyError), mode
    return arm


def test_a_lost_stop_is_repeated_until_the_motion_ends() -> None:
    robot = _Robot(lost_stops=3)
    arm = _arm(robot)
    arm._stop_motion()
    assert robot.stops == 4 and arm._mode is None
    # Every wait is bounded: an unbounded join is what hung on a lost stop.
    assert all(w is not None and w > 0 for w in robot.waits)


def test_a_motion_that_never_stops_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(franka_module, "_STOP_WAIT_S", 0.0)
    robot = _Robot(lost_stops=10**9)
    arm = _arm(robot)
    with pytest.raises(DeviceError, match=r"FR3@127.0.0.2: the running motion did not stop"):
        arm._stop_motion()
    assert robot.stops == franka_module._STOP_TRIES


def test_close_drops_the_connection_even_when_the_motion_will_not_stop(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(franka_module, "_STOP_WAIT_S", 0.0)
    arm = _arm(_Robot(lost_stops=10**9))
    with caplog.at_level(logging.WARNING, logger=franka_module.__name__):
        arm.close()
    assert arm._robot is None and arm._mode is None
    assert "stop on close failed" in caplog.text


def test_a_motion_error_at_the_stop_is_logged_not_raised(
    caplog: pytest.LogCaptureFixture,
) -> None:
    robot = _Robot(lost_stops=0, fail=True)
    arm = _arm(robot, mode="torque")
    with caplog.at_level(logging.INFO, logger=franka_module.__name__):
        arm._stop_motion()
    assert robot.stops == 1 and arm._mode is None
    assert "torque signal timed out" in caplog.text
