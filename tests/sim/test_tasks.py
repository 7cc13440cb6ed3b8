"""Each task's scripted expert against its stage detectors (no rendering: the experts read the
simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.constants import STATE_KEY
from tactile_zoo.sim.catalog import SIM_TASKS
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.experts import WipeExpert, make_expert
from tactile_zoo.sim.scene import WIDTH_RESOLUTION, set_arm_servo
from tactile_zoo.sim.tasks import STAGES, TouchSqueeze, Wipe


def _episode(station: SimStation, expert, seed: int) -> dict[str, bool]:
    obs = station.reset(seed=seed)
    expert.reset(obs)
    while not station.done:
        station.apply(expert(obs))
        obs = station.observe()
    return station.stages()


@pytest.mark.parametrize("task", sorted(SIM_TASKS))
def test_expert_with_touch_passes_every_stage_in_order(task: str) -> None:
    # The insertion's touch expert reads the DIGIT frames; the others the solver's forces.
    station = SimStation(task, cameras=(), tactile=task == "Insertion")
    stages = _episode(station, make_expert(station), seed=0)
    assert stages == dict.fromkeys(STAGES, True), (stages, station.task.info)
    steps = [station.task.reached[s] for s in STAGES]
    assert steps == sorted(steps)


@pytest.mark.parametrize("task", ["TouchSqueeze", "PressHold", "Wipe"])
def test_touch_blind_expert_fails_some_hidden_stiffnesses(task: str) -> None:
    # Seeds 0-5 span the stiffness (board height) range; the blind script is right only near
    # the nominal one.
    station = SimStation(task, cameras=(), tactile=False)
    expert = make_expert(station, touch=False)
    results = [_episode(station, expert, seed)["task_termination"] for seed in range(6)]
    assert not all(results)


def test_wipe_clears_the_stain_only_where_the_sponge_pressed() -> None:
    station = SimStation("Wipe", cameras=(), tactile=False)
    task = station.task
    assert isinstance(task, Wipe)
    station.reset(seed=3)
    # Holding still over the board's centre, in the air, wipes nothing.
    for _ in range(10):
        station.apply(station.action)
    assert task.wiped_fraction == 0.0
    assert (station.model.geom_rgba[task._cells, 3] == 1.0).all()
    _episode(station, make_expert(station), seed=3)
    assert task.wiped_fraction >= task.coverage
    # Wiped patches are drawn transparent; the next episode restores them.
    wiped = station.model.geom_rgba[task._cells, 3] == 0.0
    assert wiped.mean() == pytest.approx(task.wiped_fraction)
    first = task.stain_xy()
    station.reset(seed=4)
    assert (station.model.geom_rgba[task._cells, 3] == 1.0).all()
    # A new episode puts the stain somewhere else.
    assert np.abs(task.stain_xy() - first).max() > 1e-3


def test_wipe_tells_a_stroke_that_missed_from_a_wrong_force() -> None:
    station = SimStation("Wipe", cameras=(), tactile=False)
    _episode(station, make_expert(station), seed=3)
    info = station.task.info
    assert info["missed"] + info["off_window"] + info["wiped"] == pytest.approx(1.0)
    assert info["missed"] == 0.0
    assert max(abs(info["press_dx"]), abs(info["press_dy"])) < 0.004

    # Strokes 8 mm off: the stain's lowest patch row is never under the sponge.
    _episode(station, make_expert(station, rows=(0.003, 0.013)), seed=3)
    info = station.task.info
    assert info["missed"] == pytest.approx(0.2)  # one row of the 6 x 5 grid
    assert info["press_dy"] == pytest.approx(0.008, abs=0.002)
    assert info["missed"] + info["off_window"] + info["wiped"] == pytest.approx(1.0)


def test_wipe_expert_strokes_each_row_it_is_given() -> None:
    station = SimStation("Wipe", cameras=(), tactile=False)
    three = make_expert(station, rows=(-0.008, 0.0, 0.008))
    assert isinstance(three, WipeExpert) and three.rows == (-0.008, 0.0, 0.008)
    assert _episode(station, three, seed=3)["task_termination"]
    lifts = []
    for expert in (make_expert(station), three):
        obs = station.reset(seed=3)
        expert.reset(obs)
        while expert._phase != "lift":
            station.apply(expert(obs))
            obs = station.observe()
        lifts.append(expert._t)
    # A third stroke and shift: 20 steps or more later, inside the horizon.
    assert lifts[0] + 20 <= lifts[1] < station.task.horizon, lifts
    assert make_expert(station, rows=0.0).rows == (0.0,)  # one row, as --expert-option rows=0


def test_make_expert_refuses_an_option_its_expert_does_not_take() -> None:
    with pytest.raises(
        TypeError, match=r"SqueezeExpert \(TouchSqueeze\) takes no option \['rows'\]"
    ):
        make_expert(SimStation("TouchSqueeze", cameras=(), tactile=False), rows=(0.0,))
    with pytest.raises(ValueError, match="at least one stroke"):
        make_expert(SimStation("Wipe", cameras=(), tactile=False), rows=())


def test_touch_squeeze_state_does_not_show_the_grip_force() -> None:
    # Issue 22: the finger servo's offset (command - opening) gave the force away (2.4 mm at
    # 6 N). With the rigid servo and the encoder's resolution the reported opening is the
    # command, rounded, at every force the touch expert holds.
    station = SimStation("TouchSqueeze", cameras=(), tactile=False)
    expert = make_expert(station)
    offsets, forces = [], []
    for seed in (0, 5):  # stiffness 1305 and 2654 N/m
        obs = station.reset(seed=seed)
        expert.reset(obs)
        while not station.done:
            station.apply(expert(obs))
            obs = station.observe()
            force = min(t.normal for t in station.touch().values())
            if force > 5.0:
                width = float(obs[STATE_KEY][7])
                assert width / WIDTH_RESOLUTION == pytest.approx(
                    round(width / WIDTH_RESOLUTION), abs=1e-3
                )
                offsets.append(station.action[7] - width)
                forces.append(force)
    assert len(offsets) > 60 and max(forces) > 5.9
    assert np.abs(offsets).max() <= 0.5 * WIDTH_RESOLUTION + 5e-5, np.abs(offsets).max()


def test_touch_squeeze_block_width_varies_and_looks_like_one_box() -> None:
    station = SimStation("TouchSqueeze", cameras=(), tactile=False)
    task = station.task
    assert isinstance(task, TouchSqueeze)
    widths = []
    for seed in range(12):
        station.reset(seed=seed)
        widths.append(task.params["width"])
    # The width spread exceeds the squeezes the window needs (2 x 6 N / k: 3.8-15 mm).
    assert max(widths) - min(widths) > 0.01, widths
    m = station.model
    core, plates = task._core, sorted(task._plate_geoms)
    # One colour; plates flush with the core's top and ends: a camera sees one box.
    assert all((m.geom_rgba[g] == m.geom_rgba[core]).all() for g in plates)
    station.reset(seed=0)
    top = station.data.geom_xpos[core][2] + m.geom_size[core][2]
    for g in plates:
        assert station.data.geom_xpos[g][2] + m.geom_size[g][2] == pytest.approx(top, abs=1e-6)
        assert m.geom_size[g][0] == pytest.approx(m.geom_size[core][0])
        # The plate covers its whole travel: the core never shows beyond it.
        assert 2 * m.geom_size[g][1] > task.TRAVEL


def test_wipe_board_height_is_hidden_and_varies() -> None:
    station = SimStation("Wipe", cameras=(), tactile=False)
    task = station.task
    assert isinstance(task, Wipe)
    tops, starts = [], []
    for seed in range(6):
        obs = station.reset(seed=seed)
        tops.append(task.board_top)
        starts.append(np.asarray(obs[STATE_KEY]).copy())
        # The board's surface is where the task says (the sponge rests on it there).
        board = station.data.geom_xpos[task._board][2] + station.model.geom_size[task._board][2]
        assert board == pytest.approx(task.board_top, abs=1e-9)
    assert max(tops) - min(tops) > 0.008, tops
    # The episode starts the same whatever the board: the state does not show its height.
    assert all(np.array_equal(starts[0], s) for s in starts[1:])


def test_arm_servo_scale_and_joint_resolution_are_per_task_options() -> None:
    # Off by default (every task runs franky-sim's gains and reports exact joints); a task
    # may stiffen the arm servo (kp times the scale, kv times its root: the damping ratio
    # kept) and quantise the joints in observation.state.
    plain = SimStation("PressHold", cameras=(), tactile=False)
    task = SIM_TASKS["PressHold"]()
    task.arm_servo_scale, task.joint_resolution = 10.0, 1e-4
    stiff = SimStation(task, cameras=(), tactile=False)
    acts = plain.scene.arm_actuators
    gain, bias = plain.model.actuator_gainprm[acts, 0], plain.model.actuator_biasprm[acts]
    np.testing.assert_allclose(stiff.model.actuator_gainprm[acts, 0], 10 * gain)
    np.testing.assert_allclose(stiff.model.actuator_biasprm[acts, 1], 10 * bias[:, 1])
    np.testing.assert_allclose(stiff.model.actuator_biasprm[acts, 2], np.sqrt(10) * bias[:, 2])
    for station in (plain, stiff):
        station.reset(seed=0)
        for _ in range(3):
            station.apply(station.action)
    q_plain = np.asarray(plain.observe()[STATE_KEY][:7], dtype=float)
    np.testing.assert_allclose(q_plain, plain.qpos, atol=1e-6)
    q_stiff = np.asarray(stiff.observe()[STATE_KEY][:7], dtype=float)
    np.testing.assert_allclose(q_stiff / 1e-4, np.round(q_stiff / 1e-4), atol=1e-2)
    assert np.abs(q_stiff - stiff.qpos).max() <= 0.5e-4 + 1e-6
    with pytest.raises(ValueError, match="scale > 0"):
        set_arm_servo(plain.scene, 0.0)
