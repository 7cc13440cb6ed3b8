"""The insertion task with a hidden in-hand offset (issue 22): the offset reaches a policy only
through the DIGIT frames, the touch expert inserts, the blind ones do not."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from tactile_zoo.constants import STATE_KEY, TACTILE_PREFIX
from tactile_zoo.sim.audit import leak_audit
from tactile_zoo.sim.baselines import InsertSearcher, make_clever_blind
from tactile_zoo.sim.catalog import SIM_TASKS
from tactile_zoo.sim.env import SimStation
from tactile_zoo.sim.experts import (
    InsertExpert,
    imprint_centroid,
    imprint_shift,
    make_expert,
    run_scripted_episode,
)
from tactile_zoo.sim.insertion import Insertion
from tactile_zoo.sim.tasks import GRIP_STEPS, STAGES
from tactile_zoo.transforms import DEFAULT_NUM_BACKGROUND_FRAMES


def _episode(station: SimStation, expert: Any, seed: int) -> dict[str, bool]:
    obs = station.reset(seed=seed)
    expert.reset(obs)
    while not station.done:
        station.apply(expert(obs))
        obs = station.observe()
    return station.stages()


def _fix_offset(station: SimStation, offset: float) -> None:
    """Make every episode of ``station`` draw ``offset`` (the rest of the episode as seeded)."""
    task = station.task
    draw = task.reset

    def reset(scene: Any, data: Any, rng: np.random.Generator) -> None:
        draw(scene, data, rng)
        task.params["offset"] = offset

    task.reset = reset  # type: ignore[method-assign]


def _gripped(offset: float) -> tuple[dict[str, Any], SimStation]:
    station = SimStation("Insertion", seed=5, cameras=(), tactile=True)
    _fix_offset(station, offset)
    obs = station.reset(seed=5)
    expert = make_expert(station, touch=False)
    expert.reset(obs)
    for _ in range(GRIP_STEPS + 5):
        station.apply(expert(obs))
        obs = station.observe()
    return obs, station


def test_registered_with_five_stages() -> None:
    assert SIM_TASKS["Insertion"] is Insertion
    task = Insertion()
    # The hole is narrower than the offset range: a plug assumed centred misses it.
    assert task.clearance < task.offset / 2
    assert task.touch_dependent and task.stages() == dict.fromkeys(STAGES, False)


def test_state_does_not_show_the_offset_but_the_gels_do() -> None:
    (obs_a, st_a), (obs_b, st_b) = _gripped(-0.0025), _gripped(0.0025)
    # Held, same episode otherwise: the plugs sit 5 mm apart in the hand ...
    for st in (st_a, st_b):
        assert all(st.task._plug_geom in t.geoms for t in st.touch().values())
    dx = [
        st.data.xpos[st.task._plug_body][0] - st.data.site_xpos[st.scene.tcp_site][0]
        for st in (st_a, st_b)
    ]
    assert dx[1] - dx[0] > 0.004
    # ... the state (joints + finger opening) is the same to float32 precision ...
    assert np.abs(obs_a[STATE_KEY] - obs_b[STATE_KEY]).max() < 1e-6
    # ... and each gel's imprint is 5 mm (~70 px) apart, mirrored between the fingers.
    shifts = {}
    for s in st_a.sensors:
        c = []
        for obs, st in ((obs_a, st_a), (obs_b, st_b)):
            change = np.abs(
                obs[TACTILE_PREFIX + s].astype(np.float32) - st._shaders[s].background
            ).mean(-1)
            c.append(imprint_centroid(change))
        shifts[s] = c[1] - c[0]
    assert shifts["left"] > 60 and shifts["right"] < -60


def test_background_frames_are_blank() -> None:
    station = SimStation("Insertion", seed=2, cameras=())
    expert = make_expert(station)
    obs = station.reset()
    expert.reset(obs)
    for _ in range(DEFAULT_NUM_BACKGROUND_FRAMES):
        assert all(t.normal == 0 and not t.geoms for t in station.touch().values())
        station.apply(expert(obs))
        obs = station.observe()


def test_imprint_centroid() -> None:
    change = np.zeros((8, 10))
    assert imprint_centroid(change) is None
    change[:, 6:8] = 50.0
    assert imprint_centroid(change) == pytest.approx(6.5)
    change[:, 0] = 5.0  # below the noise threshold: ignored
    assert imprint_centroid(change) == pytest.approx(6.5)


def test_imprint_shift_mirrors_the_right_gel_and_needs_both() -> None:
    blank = {s: np.full((8, 11, 3), 20.0, np.float32) for s in ("left", "right")}
    left, right = blank["left"].copy(), blank["right"].copy()
    left[:, 7] += 60.0  # 2 columns right of the centre (5) on the left gel ...
    right[:, 3] += 60.0  # ... and 2 left of it on the mirrored right one: the same shift
    assert imprint_shift({"left": left, "right": right}, blank) == pytest.approx(2.0)
    right[:, 3] -= 60.0
    right[:, 8] += 60.0  # the gels disagree (+2, -3): their mean
    assert imprint_shift({"left": left, "right": right}, blank) == pytest.approx(-0.5)
    assert imprint_shift({"left": left, "right": blank["right"]}, blank) is None


@pytest.mark.slow
def test_touch_expert_inserts_where_the_blind_ones_jam() -> None:
    # Seeds 0 and 3 have the plug 2.3 and 2.5 mm off centre: 4x the clearance.
    station = SimStation("Insertion", cameras=(), tactile=True)
    touch, blind = make_expert(station, touch=True), make_expert(station, touch=False)
    clever = make_clever_blind(station)
    assert isinstance(touch, InsertExpert) and isinstance(clever, InsertSearcher)
    for seed in (0, 3):
        assert _episode(station, touch, seed) == dict.fromkeys(STAGES, True), station.task.info
        assert abs(touch.estimate - station.task.params["offset"]) < station.task.clearance
        assert station.task.info["max_jam_force"] <= station.task.jam
        for policy in (blind, clever):
            stages = _episode(station, policy, seed)
            assert stages["task_attempt"] and not stages["task_completion"]
            assert station.task.info["max_jam_force"] > station.task.jam


def test_touch_expert_enters_the_hole_centred() -> None:
    # Untrimmed, every plug entered 0.39 mm off the centre, 0.2 mm inside the clearance: the
    # demos a policy learns from had that margin only. jitter=0: the experiment's setting.
    station = SimStation(Insertion(jitter=0.0), cameras=(), tactile=True)
    expert, task = make_expert(station, touch=True), station.task
    assert isinstance(task, Insertion)
    misses: list[float] = []

    def at_entry() -> None:  # plug x - hole x, the first step the plug is at the socket's top
        if len(misses) == episode and task.plug_bottom(station.data) < task.top + 0.001:
            misses.append(
                float(station.data.xpos[task.in_hand_body()][0] - task.socket_xy(station.scene)[0])
            )

    for episode, seed in enumerate((20000, 20001, 20002)):
        run_scripted_episode(station, expert, seed=seed, after_step=at_entry)
        assert len(misses) == episode + 1 and task.success
    assert max(abs(m) for m in misses) < 0.15e-3, misses


@pytest.mark.slow
def test_same_seed_same_episode() -> None:
    station = SimStation("Insertion", cameras=(), tactile=True)
    expert = make_expert(station)

    def run(seed: int) -> tuple[float, bytes]:
        obs = station.reset(seed=seed)
        expert.reset(obs)
        actions = []
        for _ in range(GRIP_STEPS + 2):
            actions.append(expert(obs))
            station.apply(actions[-1])
            obs = station.observe()
        frames = obs[TACTILE_PREFIX + "left"].tobytes() + obs[TACTILE_PREFIX + "right"].tobytes()
        return station.task.params["offset"], np.asarray(actions).tobytes() + frames

    first = run(11)
    assert run(11) == first
    assert run(12)[0] != first[0]


def test_touch_expert_needs_the_frames() -> None:
    station = SimStation("Insertion", cameras=(), tactile=False)
    expert = make_expert(station)
    obs = station.reset(seed=0)
    expert.reset(obs)
    with pytest.raises(KeyError, match="DIGIT frames"):
        expert(obs)


@pytest.mark.slow
def test_leak_audit_probe_on_a_small_set() -> None:
    # 24 episodes cut after the carry (the decision steps end about step 90), cameras at
    # 24x32, 7 held out: the tactile probe finds the offset, the blind ones do not (the
    # full-size numbers are in docs/sim.md). With 16 episodes (5 held out) the onset's tactile
    # R^2 was 0.54 (mujoco 4.1.0; 0.999 over 100 episodes): too few to train on.
    result = leak_audit(
        "Insertion",
        24,
        20_000,
        camera_hw=(24, 32),
        steps_per_episode=6,
        onset_steps=4,
        history=2,
        max_steps=95,
    )
    assert result["target"] == "offset"
    assert all(n > 10 for n in result["decision_steps_per_episode"])
    for window in ("contact", "onset"):
        assert result["criterion"][window] == {
            "non-tactile r2 <= 0.3": True,
            "tactile r2 >= 0.8": True,
        }, result["probes"][window]
