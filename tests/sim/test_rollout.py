"""The sim through the rollout stack: expert demos via the Recorder, a policy via the runner."""

from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.data import EpisodeDataset
from tactile_zoo.rollout import PolicyRunner, Recorder
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.experts import make_expert
from tactile_zoo.sim.tasks import STAGES

from .tiny import sim_policy

pytestmark = pytest.mark.usefixtures("one_thread")


def test_recorded_expert_episodes_are_readable(tmp_path) -> None:
    station = SimStation("PressHold", seed=0, cameras=("wrist",), camera_hw=(24, 32))
    expert = make_expert(station)
    recorder = Recorder(station, tmp_path, task="PressHold")
    for _ in range(2):
        record = recorder.record_episode(expert, 12)
        assert record.complete and record.num_written == 12
    ds = EpisodeDataset(tmp_path, chunk_size=4)
    assert len(ds) == 24
    item = ds[(1, 5)]
    assert item["observation.images.wrist"].shape == (3, 24, 32)
    assert item["action"].shape == (4, 8)
    # The recorded actions are the expert's absolute joint targets + finger opening.
    np.testing.assert_array_less(item["action"][:, 7].numpy(), 0.081)


def test_tiny_policy_closed_loop_30_steps() -> None:
    policy = sim_policy("wrist")
    station = SimStation("TouchSqueeze", seed=1, cameras=("wrist",), camera_hw=(32, 32))
    log = PolicyRunner(policy, station).run(30)
    assert log.held_reason is None and log.num_steps == 30
    assert set(station.stages()) == set(STAGES)
    # An untrained policy stays inside the station's limits (the runner clamps).
    low, high = np.asarray(station.spec.action_low), np.asarray(station.spec.action_high)
    for step in log.steps:
        assert (step.action >= low - 1e-9).all() and (step.action <= high + 1e-9).all()
