"""The OOD conditions (distractors, disco light): they change what the cameras see, not what
the DIGITs feel, are reproducible per seed, and leave the tasks solvable."""

from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.sim.catalog import SIM_TASKS
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.experts import make_expert
from tactile_zoo.sim.gym import make_env
from tactile_zoo.sim.ood import parse_ood
from tactile_zoo.sim.tasks import STAGES

pytestmark = pytest.mark.usefixtures("one_thread")

CAMERAS = ("observation.images.front", "observation.images.wrist")
DIGITS = ("observation.tactile.left", "observation.tactile.right")


def _frames(ood: tuple[str, ...], seed: int = 3, steps: int = 3) -> list[dict]:
    station = SimStation("PressHold", seed=seed, camera_hw=(48, 64), ood=ood)
    obs = station.reset()
    expert = make_expert(station)
    expert.reset(obs)
    seen = [obs]
    for _ in range(steps):
        station.apply(expert(obs))
        obs = station.observe()
        seen.append(obs)
    station.close()
    return seen


def _change(a: list[dict], b: list[dict], keys: tuple[str, ...]) -> np.ndarray:
    pairs = zip(a, b, strict=True)
    return np.array([[np.abs(x[k].astype(int) - y[k]).mean() for k in keys] for x, y in pairs])


def test_ood_conditions_change_the_cameras_and_disco_leaves_the_digits_alone() -> None:
    plain, distractors, disco = _frames(()), _frames(("distractors",)), _frames(("disco",))
    assert (_change(plain, distractors, CAMERAS) > 0.1).all()
    assert (_change(plain, disco, CAMERAS) > 5).all()
    # Room light never reaches a DIGIT's gel: identical tactile frames.
    assert (_change(plain, disco, DIGITS) == 0).all()
    # The disco light changes from step to step (beyond what the scene's motion changes).
    step_change = _change(disco[1:], disco[:-1], CAMERAS).mean()
    assert step_change > 3 * _change(plain[1:], plain[:-1], CAMERAS).mean()


def test_ood_conditions_are_reproducible_per_seed() -> None:
    both = ("distractors", "disco")
    first, again, other = _frames(both), _frames(both), _frames(both, seed=4)
    assert (_change(first, again, CAMERAS + DIGITS) == 0).all()
    assert (_change(first, other, CAMERAS) > 1).all()


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(SIM_TASKS))
def test_experts_pass_their_stage_gates_among_distractors(task: str) -> None:
    # The distractors are solid: the experts' paths must stay clear of them.
    # Insertion's touch expert reads the offset from the DIGIT frames; the others the solver.
    station = SimStation(task, cameras=(), tactile=task == "Insertion", ood=("distractors",))
    expert = make_expert(station)
    for seed in (0, 1):
        obs = station.reset(seed=seed)
        expert.reset(obs)
        while not station.done:
            station.apply(expert(obs))
            obs = station.observe()
        assert station.stages() == dict.fromkeys(STAGES, True), (seed, station.task.info)


def test_gym_env_takes_the_conditions_and_unknown_ones_are_refused() -> None:
    env = make_env(task="PressHold", camera_hw=(24, 32), ood=["disco"])
    assert env.station.spec.extras["ood"] == ["disco"]
    env.close()
    assert parse_ood("disco, distractors") == ("distractors", "disco")
    with pytest.raises(ValueError, match="unknown conditions \\['fog'\\]; known: distractors"):
        parse_ood("fog")
