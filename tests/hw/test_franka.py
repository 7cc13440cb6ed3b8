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


def _arm(robot: _Robot, mode: str | None = "track") -> FrankaArm:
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


class _Starting(_Robot):
    """Reports the mode ``Move`` from its ``reads_to_start``-th state read after a ``move``
    (``None``: never), and ``fault`` instead once it has failed."""

    def __init__(self, reads_to_start: int | None, fault: bool = False) -> None:
        super().__init__(lost_stops=0)
        self.reads_to_start, self.fault = reads_to_start, fault
        self.reads = 0
        self.moved = False

    def move(self, motion: object, asynchronous: bool = False) -> None:
        self.moved, self.reads = True, 0

    @property
    def state(self) -> SimpleNamespace:
        self.reads += 1
        if self.fault:
            return SimpleNamespace(robot_mode="Reflex")
        started = self.reads_to_start is not None and self.reads >= self.reads_to_start
        return SimpleNamespace(robot_mode="Move" if self.moved and started else "Idle")


_MODES = SimpleNamespace(Move="Move", Idle="Idle")


def test_a_started_motion_is_waited_for_until_the_robot_runs_it() -> None:
    robot = _Starting(reads_to_start=5)
    arm = _arm(robot, mode=None)
    arm._franky.RobotMode = _MODES
    arm._start(robot, object(), "starting the tracking motion")
    # Returned only once running: a stop from now on cannot fall into the start-up window.
    assert robot.reads == 5


def test_a_motion_that_never_runs_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(franka_module, "_START_WAIT_S", 0.05)
    arm = _arm(_Starting(reads_to_start=None), mode=None)
    arm._franky.RobotMode = _MODES
    with pytest.raises(
        DeviceError, match=r"did not run the motion within 0.05 s \(robot mode Idle"
    ):
        arm._start(arm._robot, object(), "starting the torque motion")
    faulty = _Starting(reads_to_start=1, fault=True)
    arm = _arm(faulty, mode=None)
    arm._franky.RobotMode = _MODES
    with pytest.raises(DeviceError, match=r"robot mode Reflex"):
        arm._start(faulty, object(), "starting the torque motion")
    assert faulty.reads == 1  # a fault ends the wait at once
