"""Server mode: the hardware adapter (FrankaArm over franky) against the simulated scene.

The grasp-and-lift test is the check that the child serves *our* scene and not franky-sim's
empty one: the fingers stop at the block's width, the gels feel it, the task's stage detectors
fire, and the block rises with the hand.
"""

from __future__ import annotations

import multiprocessing
import os
import threading

import numpy as np
import pytest

from tactile_zoo.sim.catalog import make_task
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.ik import TcpIK
from tactile_zoo.sim.scene import GRIPPER_MAX, HOME_Q, build_scene
from tactile_zoo.sim.server import STATUS_PREFIX, SimServer, _status, main
from tactile_zoo.sim.tasks import TouchSqueeze

# A loopback block of our own (the hardware tests use 100..249).
_HOST = f"127.{250 + os.getpid() % 5}.{os.getpid() % 250}.9"


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown task 'Juggle'"):
        SimServer("Juggle")
    with pytest.raises(ValueError, match="realtime must be > 0"):
        SimServer(realtime=0)
    with pytest.raises(ValueError, match="server mode: tactile_zoo.sim.server.SimServer"):
        SimStation(mode="server", cameras=(), tactile=False)
    with pytest.raises(SystemExit):
        main(["--task", "Juggle"])


def test_status_reports_what_the_stage_detectors_see() -> None:
    station = SimStation(cameras=(), tactile=False)
    station.reset(seed=3)
    status = _status(station.task, station.scene, station.data, station.touch())
    assert status["task"] == "TouchSqueeze"
    assert set(status["stages"]) == set(station.stages()) and not any(status["stages"].values())
    np.testing.assert_allclose(status["q"], HOME_Q, atol=1e-9)
    assert status["gripper_width"] == pytest.approx(GRIPPER_MAX)
    assert status["object"] == pytest.approx(list(station.task.object_position(station.data)))
    assert status["normal"] == {"left": 0.0, "right": 0.0}
    assert not STATUS_PREFIX.strip().startswith("{")


def _grasp_and_lift() -> None:
    from tactile_zoo.hw import FrankaArm

    task = make_task("TouchSqueeze")
    assert isinstance(task, TouchSqueeze)
    ik = TcpIK(build_scene(task.add_objects))
    with SimServer("TouchSqueeze", host=_HOST, seed=5) as server:
        start = server.status()
        low, high = task.stiffness
        assert low <= start["params"]["stiffness"] <= high
        block = np.asarray(start["object"])
        arm = FrankaArm(server.host, speed_factor=0.5).connect()
        try:
            np.testing.assert_allclose(arm.joint_positions(), HOME_Q, atol=1e-3)
            above = ik.solve(np.asarray(HOME_Q), block + [0.0, 0.0, 0.10])
            arm.move_to(above)
            arm.move_to(ik.solve(above, block + [0.0, 0.0, 0.004]))
            server.wait_for(lambda s: s["stages"]["initialisation"], timeout_s=5)
            arm.set_gripper(True)
            held = server.wait_for(
                lambda s: s["stages"]["grasp"] and min(s["normal"].values()) > 5.0, timeout_s=15
            )
            # The block (its rest width, random per episode) keeps the fingers apart.
            width = start["params"]["width"]
            assert 0.01 < held["gripper_width"] < width
            assert 0.01 < arm.gripper_width() < width
            arm.move_to(above)
            lifted = server.wait_for(lambda s: s["object"][2] - block[2] > 0.05, timeout_s=10)
            assert lifted["stages"]["grasp"] and min(lifted["normal"].values()) > 1.0
        finally:
            arm.close()
    # close() ends the gripper thread: franky-sim answers a grasp once the fingers settle and
    # its stop answers none, so a grasp that never settles keeps the thread blocked.
    assert not [t for t in threading.enumerate() if t.name.startswith("gripper-")]


@pytest.mark.slow
def test_franka_arm_grasps_and_lifts_the_block_in_the_served_scene() -> None:
    pytest.importorskip("franky", reason="franky-control (tactile-zoo[hw]) not installed")
    # In a process of its own: after franky has driven a served-scene robot, other robots
    # driven from the same process tracked badly (errors of 1-5 rad in
    # tests/hw/test_franka_sim.py; see docs/sim.md). The child's traceback goes to stderr.
    child = multiprocessing.get_context("spawn").Process(target=_grasp_and_lift)
    child.start()
    child.join(timeout=180)
    if child.is_alive():
        child.kill()
        child.join()
        pytest.fail("the grasp-and-lift run did not finish within 180 s")
    assert child.exitcode == 0, f"the grasp-and-lift run failed (exit code {child.exitcode})"


@pytest.mark.slow
@pytest.mark.parametrize("task", ["PressHold", "Wipe"])
def test_an_in_hand_start_keeps_the_object_held(task: str) -> None:
    with SimServer(task, host=_HOST, seed=2) as server:
        held = server.wait_for(lambda s: s["time"] >= 1.0, timeout_s=20)
    assert held["stages"]["initialisation"] and held["stages"]["grasp"]
    assert min(held["normal"].values()) > 2.0
