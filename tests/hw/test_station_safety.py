"""The safety invariants on the FR3 station with its fake arm, in the teleoperation, and the
joint limits of the record / run-policy configs (checked before anything connects)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tactile_zoo.cli import main
from tactile_zoo.hw import DeviceError, FakeArm, FakeDigit, FakeRealSense, FR3Station
from tactile_zoo.hw.franka import FR3_DQ_MAX, FR3_HOME, FR3_Q_MAX, FR3_Q_MIN
from tactile_zoo.hw.station import FR3StationConfig
from tactile_zoo.hw.teleop import BilateralTeleop, TeleopConfig
from tactile_zoo.rollout import FakeClock, PolicyRunner
from tactile_zoo.rollout.safety import STATE_TOLERANCE, joint_step_limits

LOW, HIGH = np.asarray(FR3_Q_MIN), np.asarray(FR3_Q_MAX)


class GlitchArm(FakeArm):
    """A fake FR3 whose joint readings can be scripted (``None``: the true position); it
    remembers, for every target it is sent, the reading that preceded it."""

    def __init__(self, readings: list[np.ndarray | None] | None = None, **kw: Any) -> None:
        super().__init__(tau_s=0.01, **kw)
        self.readings = list(readings or [])
        self.last_reading: np.ndarray | None = None
        self.sent: list[tuple[np.ndarray, np.ndarray]] = []

    def joint_positions(self) -> np.ndarray:
        q = super().joint_positions()
        if self.readings:
            scripted = self.readings.pop(0)
            if scripted is not None:
                q = np.asarray(scripted, np.float64)
        self.last_reading = q.copy()
        return q

    def track(self, q: np.ndarray) -> None:
        assert self.last_reading is not None
        self.sent.append((self.last_reading.copy(), np.array(q, np.float64)))
        super().track(q)


def _station(arm: FakeArm, **kw: Any) -> FR3Station:
    return FR3Station(
        arm,
        {"front": FakeRealSense(np.zeros((1, 4, 4, 3), np.uint8), fps=200)},
        {"left": FakeDigit(np.zeros((1, 4, 4, 3), np.uint8), fps=200)},
        **kw,
    )


def assert_fr3_invariants(sent: list[tuple[np.ndarray, np.ndarray]], max_step: Any) -> None:
    step = np.broadcast_to(np.asarray(max_step, np.float64), (7,))
    previous = None
    for i, (q, target) in enumerate(sent):
        assert np.isfinite(target).all() and np.isfinite(q).all(), (i, q, target)
        assert ((target >= LOW) & (target <= HIGH)).all(), (i, target)
        assert ((q >= LOW - STATE_TOLERANCE) & (q <= HIGH + STATE_TOLERANCE)).all(), (i, q)
        # The station reports its state in float32: the reference is the reading rounded so.
        assert (np.abs(target - q) <= step + 1e-6).all(), (i, q, target)
        if previous is not None:
            assert (np.abs(target - previous) <= step + 1e-9).all(), (i, target, previous)
        previous = target


class ScriptedPolicy:
    def __init__(self, actions: list[np.ndarray]) -> None:
        self.actions = actions
        self.calls = 0
        # The RolloutPolicy members besides select_action and reset (no cameras or sensors).
        self.cameras: tuple[str, ...] = ()
        self.tactile_sensors: tuple[str, ...] = ()
        self.tactile_color_order = "BGR"
        self.num_background_frames = 1
        self.ready = True
        self.add_blank = lambda obs: True

    def reset(self) -> None:
        self.calls = 0

    def select_action(self, obs: Any) -> np.ndarray:
        a = self.actions[self.calls % len(self.actions)]
        self.calls += 1
        return a


_GLITCH = st.sampled_from([np.nan, np.inf, -np.inf, 3.6, -3.6, 1e9]) | st.floats(-2.7, 2.7)
_VALUE = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1e9, -1e9, 2.7437])


@st.composite
def _readings(draw: st.DrawFn) -> list[np.ndarray | None]:
    """Joint readings per call: true ones (None) with glitches on chosen joints."""
    out: list[np.ndarray | None] = []
    for _ in range(draw(st.integers(0, 10))):
        if draw(st.booleans()):
            out.append(None)
            continue
        q = np.array(FR3_HOME, np.float64)
        q[draw(st.integers(0, 6))] = draw(_GLITCH)
        out.append(q)
    return out


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    readings=_readings(),
    actions=st.lists(st.lists(_VALUE, min_size=8, max_size=8), min_size=1, max_size=6),
)
def test_fr3_station_with_the_fake_arm_only_receives_safe_targets(
    readings: list[np.ndarray | None], actions: list[list[float]]
) -> None:
    arm = GlitchArm(readings)
    with _station(arm) as station:
        # A fake clock: the steps do not wait for real 30 Hz ticks.
        runner = PolicyRunner(
            ScriptedPolicy([np.array(a) for a in actions]), station, clock=FakeClock()
        )
        log = runner.run(8)
    assert_fr3_invariants(arm.sent, station.spec.max_step[:7])
    if log.held_reason is not None:
        assert arm.holds >= 1


def test_an_inf_joint_reading_does_not_send_the_arm_to_its_limit() -> None:
    # The audit's case: 0.0 -> 2.7437 rad in one step through FR3Station with the fake arm.
    home = np.array(FR3_HOME)
    glitch = home.copy()
    glitch[0] = np.inf
    arm = GlitchArm([None, None, glitch])  # reset, background, step 0
    with _station(arm) as station:
        target = home.copy()
        target[0] = FR3_Q_MAX[0]
        log = PolicyRunner(
            ScriptedPolicy([np.array([*target, 0.0])]), station, clock=FakeClock()
        ).run(5)
    assert arm.sent == [] and arm.holds >= 1
    assert str(log.held_reason).startswith("unsafe measured state at step 0: non-finite")


def test_fr3_max_joint_step_is_derived_from_the_velocity_limits() -> None:
    assert joint_step_limits(FR3_DQ_MAX, 30.0)[0] == pytest.approx(2.62 / 30)
    FR3StationConfig(fake_sensors=True, max_joint_step=0.08)
    FR3StationConfig(fake_sensors=True, max_joint_step=0.25, control_hz=10.0)
    with pytest.raises(ValueError, match=r"FR3StationConfig\.max_joint_step: 1\.0 rad per step.*"):
        FR3StationConfig(fake_sensors=True, max_joint_step=1.0)
    with pytest.raises(ValueError, match=r"2\.62 rad/s; at most 0\.0873 rad per step"):
        FR3StationConfig(fake_sensors=True, max_joint_step=0.1)
    with pytest.raises(ValueError, match="max_joint_step"):
        _station(FakeArm(), max_joint_step=1.0)
    with pytest.raises(ValueError, match=r"FR3StationConfig\.home: outside the FR3 joint limits"):
        FR3StationConfig(fake_sensors=True, home=(3.0, 0, 0, -1.57, 0, 1.57, 0.785))


def _config(tmp_path: Path, **extra: Any) -> Path:
    cfg = {
        "station": {
            "fake_sensors": True,
            "fake_arm": True,
            "camera_width": 8,
            "camera_height": 6,
            "cameras": {"front": ""},
            "digits": {"left": ""},
        },
        **extra,
    }
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_record_and_run_policy_refuse_a_joint_step_beyond_the_velocity_limit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = _config(tmp_path, output_dir="eps", source="hold", episodes=1, steps=2)
    assert main(["record", str(rec), "--set", "station.max_joint_step=1.0"]) == 2
    err = capsys.readouterr().err
    assert "max_joint_step: 1.0 rad per step" in err and "2.62 rad/s" in err
    assert not (tmp_path / "eps").exists()  # nothing recorded, nothing connected
    # run-policy: refused before the (missing) policy is loaded.
    run = _config(tmp_path, policy="no_such_policy", steps=2)
    assert main(["run-policy", str(run), "--set", "station.max_joint_step=1.0"]) == 2
    err = capsys.readouterr().err
    assert "max_joint_step" in err and "no_such_policy" not in err


def test_teleop_feedback_gain_is_checked_before_anything_connects(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = _config(tmp_path, output_dir="eps", source="teleop", episodes=1, steps=2)
    # An unreachable leader: if anything connected first, the error would name it instead.
    argv = ["record", str(rec), "--set", "leader.host=127.0.0.254"]
    assert main([*argv, "--set", "teleop.feedback_gain=3.0"]) == 2
    err = capsys.readouterr().err
    assert "feedback_gain" in err and "3.0" in err and "leader" not in err


@settings(max_examples=60, deadline=None)
@given(lead=_readings(), fol=_readings())
def test_teleop_targets_satisfy_the_invariants(
    lead: list[np.ndarray | None], fol: list[np.ndarray | None]
) -> None:
    leader, follower = GlitchArm(lead, name="leader"), GlitchArm(fol, name="follower")
    leader.connect()
    follower.connect()
    teleop = BilateralTeleop(leader, follower, TeleopConfig(force_feedback=False))
    e_max = np.asarray(teleop.config.follower_torque_limit) / np.asarray(teleop.config.kp)
    for _ in range(10):
        reads_before = len(follower.sent)
        try:
            teleop.step()
        except DeviceError as err:
            assert "teleoperation held: unsafe measured state" in str(err)
            assert len(follower.sent) == reads_before  # nothing sent on that step
            assert follower.holds >= 1 and leader.holds >= 1
            break
    # The law's own bound (follower_torque_limit / kp) is its max_step from the follower.
    for q, target in follower.sent:
        assert np.isfinite(target).all()
        assert ((target >= LOW) & (target <= HIGH)).all()
        assert (np.abs(target - q) <= e_max + 1e-9).all()
        assert ((q >= LOW - STATE_TOLERANCE) & (q <= HIGH + STATE_TOLERANCE)).all()
