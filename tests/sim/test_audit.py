"""The leak audit's probe machinery and the clever-blind baselines (issue 22)."""

from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.sim import audit as audit_module
from tactile_zoo.sim.audit import FEATURE_SETS, NON_TACTILE, leak_audit, ridge_probe
from tactile_zoo.sim.baselines import make_clever_blind
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.tasks import Wipe


def _episodes(n: int, steps: int, features: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    groups = np.repeat(np.arange(n), steps)
    hidden = rng.normal(size=n)[groups]
    x = rng.normal(size=(n * steps, features))
    return x, hidden, groups


def test_probe_finds_a_planted_linear_leak() -> None:
    x, y, groups = _episodes(24, 10, 100, seed=0)
    x[:, 10:20] += 3.0 * y[:, None]  # 10 of 100 noisy features carry the hidden value
    result = ridge_probe(x, y, groups)
    assert result.r2 > 0.9
    assert result.test_episodes >= 2 and result.train_episodes + result.test_episodes == 24


def test_probe_of_noise_explains_nothing() -> None:
    x, y, groups = _episodes(20, 10, 200, seed=1)
    assert ridge_probe(x, y, groups).r2 < 0.15


def test_probe_splits_by_episode_not_by_step() -> None:
    # Each episode's features carry an episode-specific random code and nothing about the
    # hidden value: a probe split by step would memorise the codes (R^2 near 1); split by
    # episode it cannot.
    rng = np.random.default_rng(2)
    n, steps = 20, 10
    groups = np.repeat(np.arange(n), steps)
    y = rng.normal(size=n)[groups]
    x = rng.normal(size=(n, 50))[groups] + 0.01 * rng.normal(size=(n * steps, 50))
    result = ridge_probe(x, y, groups)
    assert result.r2 < 0.3
    assert result.train_samples + result.test_samples == n * steps
    assert result.test_samples == steps * result.test_episodes


def test_probe_blocks_keep_a_small_block_from_drowning() -> None:
    x, y, groups = _episodes(16, 6, 3000, seed=3)
    x[:, -1] += 0.5 * y  # a weak leak in a one-feature block beside 2999 noise pixels
    blocks = np.r_[np.zeros(2999, dtype=int), 1]
    assert ridge_probe(x, y, groups, blocks=blocks).r2 > ridge_probe(x, y, groups).r2


def test_probe_rejects_too_few_episodes() -> None:
    x, y, groups = _episodes(3, 4, 5, seed=4)
    with pytest.raises(ValueError, match="episodes"):
        ridge_probe(x, y, groups)


def test_leak_audit_runs_end_to_end() -> None:
    result = leak_audit(
        "TouchSqueeze", 4, 7, camera_hw=(24, 32), steps_per_episode=3, onset_steps=3, history=2
    )
    assert set(result["probes"]) == {"contact", "onset"}
    for probes in result["probes"].values():
        assert set(probes) == set(FEATURE_SETS)
        assert all(np.isfinite(p["r2"]) for p in probes.values())
    assert all(n > 0 for n in result["decision_steps_per_episode"])
    for window, probes in result["probes"].items():
        # The blind side of the criterion is the best of the non-tactile probes.
        best = max(probes[k]["r2"] for k in NON_TACTILE)
        assert result["criterion"][window]["non-tactile r2 <= 0.3"] == (best <= 0.3)
    assert result["samples"] == {"contact": 12, "onset": 12}
    # The same rows probed for the contact force the window is on.
    assert result["force"]["target"] == "contact force (N)"
    assert set(result["force"]["probes"]) == {"contact", "onset"}
    assert all(np.isfinite(p["r2"]) for p in result["force"]["probes"]["onset"].values())


def test_leak_audit_probes_the_wipe_board_height() -> None:
    result = leak_audit(
        "Wipe", 4, 7, camera_hw=(24, 32), steps_per_episode=3, onset_steps=3, history=2
    )
    assert result["target"] == "board_height"
    assert all(n > 0 for n in result["decision_steps_per_episode"])


def test_record_builds_the_task_with_its_options(monkeypatch: pytest.MonkeyPatch) -> None:
    # The audit of a variant (`--task-option jitter=0`) must probe that variant's episodes.
    built: list[object] = []

    class Built(Exception):
        pass

    def spy(task: object, **kwargs: object) -> SimStation:
        built.append(task)
        raise Built

    monkeypatch.setattr(audit_module, "SimStation", spy)
    with pytest.raises(Built):
        audit_module.record("Wipe", 1, 7, task_options={"jitter": 0.0})
    assert isinstance(built[0], Wipe) and built[0].jitter == 0.0
    with pytest.raises(Built):
        audit_module.record("Wipe", 1, 7)
    assert isinstance(built[1], Wipe) and built[1].jitter == Wipe().jitter > 0


@pytest.mark.parametrize("task", ["TouchSqueeze", "PressHold", "Wipe", "Insertion"])
def test_clever_blind_never_reads_touch(task: str, monkeypatch: pytest.MonkeyPatch) -> None:
    station = SimStation(task, cameras=(), tactile=False)
    policy = make_clever_blind(station)
    touch = station.touch
    acting = False

    def guarded() -> object:
        assert not acting, "the clever-blind baseline read the gels' contact forces"
        return touch()

    monkeypatch.setattr(station, "touch", guarded)
    obs = station.reset(seed=3)
    assert not any(k.startswith("observation.tactile") for k in obs)
    acting = True
    policy.reset(obs)
    acting = False
    while not station.done:
        acting = True
        action = policy(obs)
        acting = False
        station.apply(action)
        obs = station.observe()
    # It is a real policy, not a no-op: it reaches the contact the task is about.
    assert station.stages()["task_attempt"]


@pytest.mark.slow
def test_clever_blind_squeezer_fails_most_blocks() -> None:
    # Issue 22: reading the finger servo's offset from the state succeeded 60/60. With the
    # rigid servo, the quantised opening and the random block width, the best it can do is
    # the blind prior (seeds 0-5: stiffness 830-2650 N/m).
    station = SimStation("TouchSqueeze", cameras=(), tactile=False)
    policy = make_clever_blind(station)
    wins = 0
    for seed in range(6):
        obs = station.reset(seed=seed)
        policy.reset(obs)
        while not station.done:
            station.apply(policy(obs))
            obs = station.observe()
        wins += station.stages()["task_termination"]
    assert wins <= 3, wins
