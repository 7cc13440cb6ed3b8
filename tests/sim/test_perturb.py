"""DART-style squeeze bursts: demonstrations that go past the force window, labelled with the
expert's way back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tactile_zoo.data import read_episode
from tactile_zoo.rollout import Recorder
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.experts import make_expert
from tactile_zoo.sim.perturb import SqueezeBursts


class _Executed:
    """Records what the wrapped source returned (the command the station executed)."""

    def __init__(self, source: SqueezeBursts) -> None:
        self.source, self.commands, self.label = source, [], source.label

    def reset(self, obs: object) -> None:
        self.commands = []
        self.source.reset(obs)  # type: ignore[arg-type]

    def __call__(self, obs: object) -> np.ndarray:
        command = self.source(obs)  # type: ignore[arg-type]
        self.commands.append(command.copy())
        return command


def _record(
    tmp_path: Path, seed: int
) -> tuple[np.ndarray, np.ndarray, list[int], float, list[int]]:
    station = SimStation("TouchSqueeze", seed=3, cameras=(), camera_hw=(48, 64))
    bursts = SqueezeBursts(make_expert(station), rate=0.2, seed=seed)
    source = _Executed(bursts)
    rec = Recorder(station, tmp_path / str(seed), task="TouchSqueeze").record_episode(
        source, station.task.horizon
    )
    peak = float(station.task.info["max_force"])
    station.close()
    stored, executed = read_episode(rec.path).action, np.stack(source.commands)
    return stored, executed, bursts.burst_steps, peak, rec.clamped_steps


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
