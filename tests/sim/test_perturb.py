"""DART-style bursts (a squeeze, a press): demonstrations that go past the force window,
labelled with the expert's way back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tactile_zoo.data import read_episode
from tactile_zoo.rollout import Recorder
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.experts import make_expert
from tactile_zoo.sim.perturb import PressBursts, SqueezeBursts, make_bursts


class _Executed:
    """Records what the wrapped source returned (the command the station executed)."""

    def __init__(self, source: SqueezeBursts | PressBursts) -> None:
        self.source, self.commands, self.label = source, [], source.label

    def reset(self, obs: object) -> None:
        self.commands = []
        self.source.reset(obs)  # type: ignore[arg-type]

    def __call__(self, obs: object) -> np.ndarray:
        command = self.source(obs)  # type: ignore[arg-type]
        self.commands.append(command.copy())
        return command


def _run(
    tmp_path: Path, task: str, bursts: type[SqueezeBursts | PressBursts], seed: int
) -> tuple[np.ndarray, np.ndarray, list[int], float, list[int]]:
    """One recorded episode of ``task``'s expert under ``bursts`` at rate 0.2: the stored and
    the executed actions, the burst steps, the peak force and the steps the guard clamped."""
    station = SimStation(task, seed=3, cameras=(), camera_hw=(48, 64))
    source = _Executed(bursts(make_expert(station), rate=0.2, seed=seed))
    rec = Recorder(station, tmp_path / str(seed), task=task).record_episode(
        source, station.task.horizon
    )
    peak = float(station.task.info["max_force"])
    station.close()
    stored, executed = read_episode(rec.path).action, np.stack(source.commands)
    return stored, executed, source.source.burst_steps, peak, rec.clamped_steps


def _record(
    tmp_path: Path, seed: int
) -> tuple[np.ndarray, np.ndarray, list[int], float, list[int]]:
    return _run(tmp_path, "TouchSqueeze", SqueezeBursts, seed)


def test_bursts_squeeze_past_the_window_and_the_file_keeps_the_experts_correction(
    tmp_path: Path,
) -> None:
    stored, executed, steps, peak, clamped = _record(tmp_path, seed=0)
    assert steps and peak > 6.5, "a burst drove the grip past the window"
    gap = stored[:, 7] - executed[:, 7]
    # During a burst the executed grip is closed further than the expert's own command.
    assert (gap[np.setdiff1d(steps, clamped)] > 0).all()
    # Elsewhere, and in the joints, the file holds what ran (float32; where the guard did not
    # clamp the source's command, which a test of the raw commands cannot see).
    free = np.setdiff1d(np.arange(len(gap)), clamped)
    np.testing.assert_allclose(gap[np.setdiff1d(free, steps)], 0.0, atol=1e-6)
    np.testing.assert_allclose(stored[free, :7], executed[free, :7], atol=1e-6)
    # The draws are seeded: the same seed bursts at the same steps, another seed elsewhere.
    assert _record(tmp_path / "again", seed=0)[2] == steps
    assert _record(tmp_path, seed=1)[2] != steps


def test_bad_settings_are_refused() -> None:
    station = SimStation("TouchSqueeze", seed=0, cameras=(), camera_hw=(48, 64))
    expert = make_expert(station)
    with pytest.raises(ValueError, match="rate"):
        SqueezeBursts(expert, rate=1.5)
    with pytest.raises(ValueError, match="depth"):
        SqueezeBursts(expert, depth=(0.004, 0.001))
    station.close()
    other = SimStation("PressHold", seed=0, cameras=(), camera_hw=(48, 64))
    with pytest.raises(TypeError, match="SqueezeExpert"):
        SqueezeBursts(make_expert(other))  # type: ignore[arg-type]
    other.close()


def test_press_bursts_press_past_the_window_and_the_file_keeps_the_experts_lift(
    tmp_path: Path,
) -> None:
    stored, executed, steps, peak, clamped = _run(tmp_path, "Wipe", PressBursts, seed=0)
    assert steps and peak > 9.0, "a burst pressed the sponge past the window's 9 N"
    free = np.setdiff1d(np.arange(len(stored)), clamped)
    bursts, rest = np.intersect1d(steps, free), np.setdiff1d(free, steps)
    # During a burst the executed joints differ from the expert's own (its TCP lower) and the
    # grip is the expert's; elsewhere the file holds what ran (float32; unclamped steps).
    moved = np.abs(stored[bursts, :7] - executed[bursts, :7]).max(axis=1)
    assert len(bursts) and (moved > 1e-4).all()
    np.testing.assert_allclose(stored[free, 7], executed[free, 7], atol=1e-6)
    np.testing.assert_allclose(stored[rest], executed[rest], atol=1e-6)
    assert _run(tmp_path / "again", "Wipe", PressBursts, seed=0)[2] == steps


def test_make_bursts_picks_the_burst_for_the_expert() -> None:
    for task, kind in (("TouchSqueeze", SqueezeBursts), ("Wipe", PressBursts)):
        station = SimStation(task, seed=0, cameras=(), camera_hw=(48, 64))
        assert type(make_bursts(make_expert(station), rate=0.1)) is kind
        station.close()
    station = SimStation("PressHold", seed=0, cameras=(), camera_hw=(48, 64))
    with pytest.raises(TypeError, match="PressExpert"):
        make_bursts(make_expert(station), rate=0.1)
    station.close()


def test_press_bursts_need_the_touch_expert() -> None:
    station = SimStation("Wipe", seed=0, cameras=(), camera_hw=(48, 64))
    with pytest.raises(ValueError, match="touch=True"):
        PressBursts(make_expert(station, touch=False))
    with pytest.raises(TypeError, match="WipeExpert"):
        PressBursts(object())  # type: ignore[arg-type]
    station.close()
