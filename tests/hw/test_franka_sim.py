"""FrankaArm and BilateralTeleop against franky-sim robots in subprocesses (loopback addresses).

Two servers (leader, follower) start once for the module. franky-sim steps MuJoCo in a Python
1 kHz loop, slower than real time on a loaded machine, hence the generous tolerance.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

pytest.importorskip("franky", reason="franky-control (tactile-zoo[hw]) not installed")
pytest.importorskip("franky_sim", reason="franky-sim (tactile-zoo[hw]) not installed")

from tactile_zoo.hw import (  # noqa: E402
    BilateralTeleop,
    DeviceNotFoundError,
    FrankaArm,
    TeleopConfig,
    franky_sim_server,
)
from tactile_zoo.hw.franka import FR3_HOME  # noqa: E402

pytestmark = pytest.mark.slow

#: Largest follower-leader joint error (rad) while the leader moves along the script.
TRACKING_TOLERANCE = 0.1
#: How long (s) a wait for the simulated robot may take: franky-sim's Python loop can run
#: several times slower than real time when the machine is busy (a gripper close took over 5 s
#: beside six CPU-bound processes on 2 cores). Only a failing test waits this long.
PATIENCE_S = 20.0

# A loopback block of our own: other test runs on the machine may hold 127.0.0.x.
_BLOCK = 100 + os.getpid() % 150


@pytest.fixture(scope="module")
def arms() -> Iterator[tuple[FrankaArm, FrankaArm]]:
    with (
        franky_sim_server(f"127.{_BLOCK}.0.2") as leader_host,
        franky_sim_server(f"127.{_BLOCK}.0.3") as follower_host,
    ):
        leader = FrankaArm(leader_host, speed_factor=0.5, torque_timeout_s=0.5).connect()
        follower = FrankaArm(follower_host, speed_factor=0.5).connect()
        yield leader, follower
        leader.close()
        follower.close()


def _script(t: float) -> np.ndarray:
    q = np.asarray(FR3_HOME, np.float64).copy()
    q[0] += 0.12 * np.sin(2 * np.pi * t / 8.0)
    q[3] += 0.08 * np.sin(2 * np.pi * t / 8.0)
    return q


def test_follower_tracks_a_scripted_leader(arms) -> None:
    leader, follower = arms
    stop = threading.Event()

    def human() -> None:  # the operator's hand: the leader follows the script
        t0 = time.monotonic()
        while not stop.is_set():
            leader.track(_script(time.monotonic() - t0))
            stop.wait(0.01)

    hand = threading.Thread(target=human, daemon=True)
    teleop = BilateralTeleop(leader, follower, TeleopConfig(rate_hz=100, force_feedback=False))
    errors, moved = [], []
    hand.start()
    teleop.start()
    try:
        t0 = time.monotonic()
        # 4 s, longer where the simulated leader lags its script (a busy machine).
        while time.monotonic() - t0 < 4.0 or (
            max(moved) < 0.08 and time.monotonic() - t0 < PATIENCE_S
        ):
            time.sleep(0.05)
            q_lead, q_fol = leader.joint_positions(), follower.joint_positions()
            errors.append(np.abs(q_lead - q_fol).max())
            moved.append(np.abs(q_lead - np.asarray(FR3_HOME)).max())
    finally:
        stop.set()
        hand.join()
        teleop.stop()
    assert max(moved) > 0.06  # the leader did move along the script
    late = errors[len(errors) // 4 :]  # after the start-up transient
    assert max(late) < TRACKING_TOLERANCE, f"max error {max(late):.3f} rad"
    assert teleop.stats.steps > 20


def test_leader_receives_the_scaled_external_torque(arms) -> None:
    leader, follower = arms
    cfg = TeleopConfig(rate_hz=100, feedback_gain=1.5, leader_torque_limit=(5.0,) * 7)
    teleop = BilateralTeleop(leader, follower, cfg)
    sent, applied, tau_ext = [], [], []
    try:
        for _ in range(10):
            cmd = teleop.step()
            time.sleep(0.02)
            sent.append(cmd.leader_torque)
            applied.append(leader.commanded_torques())
            tau_ext.append(follower.external_torques())
    finally:
        leader.hold()
        follower.hold()
    sent_a, tau_a = np.asarray(sent), np.asarray(tau_ext)
    # The law: -G_h tau_ext, within the leader's limit (franky-sim reports applied torques,
    # so this checks the plumbing, not a contact force).
    assert np.abs(sent_a).max() > 0.5
    assert (np.abs(sent_a) <= 5.0 + 1e-9).all()
    np.testing.assert_allclose(sent_a[-1], np.clip(-1.5 * tau_a[-2], -5, 5), atol=2.0)
    # ... and it reaches the leader robot as its commanded torque. libfranka limits the torque
    # rate and franky-sim's 1 kHz loop runs slower than real time on a loaded machine, so keep
    # sending the last command until the robot reports it (or give up).
    deadline = time.monotonic() + PATIENCE_S
    while time.monotonic() < deadline:
        leader.command_torque(sent_a[-1])
        time.sleep(0.02)
        if np.abs(leader.commanded_torques() - sent_a[-1]).max() < 0.5:
            break
    np.testing.assert_allclose(leader.commanded_torques(), sent_a[-1], atol=0.5)
    assert len(applied) == len(sent)
    leader.hold()
    leader.move_to(np.asarray(FR3_HOME))


def test_arm_hold_move_and_gripper(arms) -> None:
    _, arm = arms
    target = np.asarray(FR3_HOME) + np.array([0.1, 0, 0, 0, 0, 0, 0])
    arm.move_to(target)
    np.testing.assert_allclose(arm.joint_positions(), target, atol=0.01)
    arm.hold()
    time.sleep(0.2)
    np.testing.assert_allclose(arm.joint_positions(), target, atol=0.02)
    arm.set_gripper(True)
    deadline = time.monotonic() + PATIENCE_S
    while arm.gripper_width() > 0.01 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert arm.gripper_closed() and arm.gripper_width() < 0.01
    # Opening must not wait for the grasp to end: franky-sim's gripper never reports a command
    # as finished, and a blocking call here would stall the control loop forever.
    opener = threading.Thread(target=arm.set_gripper, args=(False,), daemon=True)
    opener.start()
    opener.join(timeout=PATIENCE_S)
    assert not opener.is_alive(), "set_gripper(False) blocked the caller"
    assert not arm.gripper_closed()


def test_policy_runner_drives_the_simulated_follower_within_the_limits(arms, one_thread) -> None:
    from tactile_zoo.hw import FakeDigit, FakeRealSense, FR3Station
    from tactile_zoo.rollout import PolicyRunner

    from ..act.tiny import station_policy

    _, follower = arms
    follower.move_to(np.asarray(FR3_HOME))
    policy = station_policy().eval()
    # The station is not closed here: the module's last test closes the follower with it.
    station = FR3Station(
        follower,
        {"front": FakeRealSense(np.zeros((1, 24, 32, 3), np.uint8))},
        {
            "left": FakeDigit(np.zeros((1, 16, 12, 3), np.uint8)),
            "right": FakeDigit(np.zeros((1, 16, 12, 3), np.uint8)),
        },
    )
    log = PolicyRunner(policy, station, max_deadline_misses=1000).run(6)
    spec = station.spec
    assert log.num_steps == 6 and not log.held, log.summary()
    targets = log.actions()
    assert (targets >= np.asarray(spec.action_low) - 1e-9).all()
    assert (targets <= np.asarray(spec.action_high) + 1e-9).all()
    # An untrained policy's targets are far from home: the max-step clamp kept them near it,
    # and the simulated arm followed (impedance tracking) without a fault.
    assert log.num_clamped >= 1
    q = follower.joint_positions()
    assert np.abs(q - np.asarray(FR3_HOME)).max() < 6 * max(spec.max_step[:7]) + 0.05
    follower.hold()


def test_teleoperated_recording_keeps_the_episode(arms, tmp_path) -> None:
    # Last in the module: closing the station closes the follower.
    from tactile_zoo.hw import FakeDigit, FakeRealSense, FR3Station
    from tactile_zoo.rollout import Recorder

    leader, follower = arms
    station = FR3Station(
        follower,
        {"front": FakeRealSense(np.zeros((1, 24, 32, 3), np.uint8))},
        {"left": FakeDigit(np.zeros((1, 16, 12, 3), np.uint8))},
    )
    teleop = BilateralTeleop(leader, follower, TeleopConfig(rate_hz=100, force_feedback=False))
    try:
        record = Recorder(station, tmp_path, task="teleop", fps=10, max_age_s=1.0).record_episode(
            teleop, 5
        )
    finally:
        teleop.stop()
        station.close()
    assert record.complete, record.interrupted_by
    assert record.path is not None and record.path.is_file()
    assert record.num_written == 5


def test_unreachable_robot_is_not_found() -> None:
    with pytest.raises(DeviceNotFoundError, match="cannot reach"):
        FrankaArm(f"127.{_BLOCK}.0.9").connect()
