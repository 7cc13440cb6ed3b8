"""Vase wiping: the curve the experts follow is the vase's, patches wipe only under the
contact line, and the hidden height is what touch is needed for (no rendering)."""

from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.sim.catalog import make_task
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.experts import VaseExpert, make_expert, run_scripted_episode
from tactile_zoo.sim.tasks import STAGES
from tactile_zoo.sim.vase import VaseWipe


def _station(**options: float | tuple[float, ...]) -> SimStation:
    return SimStation(make_task("VaseWipe", **options), cameras=(), tactile=False)


def _vase(station: SimStation) -> VaseWipe:
    assert isinstance(station.task, VaseWipe)
    return station.task


@pytest.mark.parametrize("seed", [0, 7])
def test_the_vase_and_its_stain_are_where_the_experts_think(seed: int) -> None:
    station = _station()
    station.reset(seed=seed)
    task = _vase(station)
    m, d = station.model, station.data
    r = float(m.geom_size[task._board, 0])
    assert r == pytest.approx(task.vase_radius)
    assert task.radius[0] <= r <= task.radius[1]
    axis = d.geom_xpos[task._board]
    # The crown is at the hidden height, and the seen surface is the crown less the curve.
    assert axis[2] + r == pytest.approx(task.board_top)
    hidden = task.board_top - task.NOMINAL_TOP
    for x in np.linspace(-0.035, 0.035, 8) + task.BOARD_XY[0]:
        edge = max(0.0, abs(x - axis[0]) - task.SPONGE[0])
        true_top = axis[2] + np.sqrt(r * r - edge * edge)
        assert task.seen_surface_height(float(x)) + hidden == pytest.approx(true_top, abs=1e-9)
    # Each patch lies on the surface, facing out of it.
    for g in task._cells:
        rel = d.geom_xpos[g] - axis
        radial = np.array([rel[0], 0.0, rel[2]])
        assert np.linalg.norm(radial) == pytest.approx(r + 0.0005, abs=1e-9)
        normal = d.geom_xmat[g].reshape(3, 3)[:, 2]
        assert normal @ (radial / np.linalg.norm(radial)) == pytest.approx(1.0, abs=1e-9)


def test_a_flat_sponge_wipes_only_along_its_contact_line() -> None:
    station = _station()
    station.reset(seed=1)
    task = _vase(station)
    stain = task.stain_xy()
    crown = np.array([task.BOARD_XY[0], stain[1], task.board_top])
    cells = task._cell_xy + stain
    over_crown = task._under(crown)
    assert over_crown.any()
    assert (np.abs(cells[over_crown, 0] - crown[0]) <= task.REACH).all()
    # 20 mm to +x the sponge touches with its edge 8 mm from the crown: those patches only.
    off = task._under(crown + [0.02, 0.0, 0.0])
    line = crown[0] + 0.02 - task.SPONGE[0]
    assert off.any() and not (off & over_crown).any()
    assert (np.abs(cells[off, 0] - line) <= task.REACH).all()


def test_touch_expert_wipes_a_low_vase_that_the_blind_one_misses() -> None:
    # The vase 5 mm below its nominal height: the blind press depth never reaches it.
    station = _station(height=(-0.005, -0.005))
    touch = make_expert(station)
    assert isinstance(touch, VaseExpert)
    run_scripted_episode(station, touch, seed=2)
    assert station.stages() == dict.fromkeys(STAGES, True), station.task.info
    run_scripted_episode(station, make_expert(station, touch=False), seed=2)
    assert not station.stages()["task_completion"]
    assert _vase(station).wiped_fraction < 0.5
