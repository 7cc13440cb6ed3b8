"""GripperGatedSampler: closed fraction, fallbacks, determinism and rank sharding."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tactile_zoo.data import GripperGatedSampler
from tactile_zoo.data.samplers import closed_fraction_of

masks_strategy = st.lists(
    st.lists(st.booleans(), min_size=1, max_size=60).map(lambda v: np.array(v, dtype=bool)),
    min_size=1,
    max_size=5,
).filter(lambda ms: any(m.any() for m in ms) and any((~m).any() for m in ms))


@given(masks=masks_strategy, seed=st.integers(0, 2**16))
def test_closed_fraction_converges_to_095(masks: list[np.ndarray], seed: int) -> None:
    n = 2000
    sampler = GripperGatedSampler(masks, n, seed=seed)
    draws = list(sampler)
    assert len(draws) == n
    # Exact per-epoch count: the fraction is 0.95 up to rounding of 0.95 * n.
    assert closed_fraction_of(draws, masks) == pytest.approx(0.95, abs=1.0 / n)
    for e, f in draws:
        assert 0 <= e < len(masks) and 0 <= f < len(masks[e])


@given(masks=masks_strategy, frac=st.floats(0.0, 1.0))
def test_configurable_fraction(masks: list[np.ndarray], frac: float) -> None:
    sampler = GripperGatedSampler(masks, 500, closed_fraction=frac, seed=1)
    assert closed_fraction_of(list(sampler), masks) == pytest.approx(frac, abs=1.0 / 500 + 1e-9)


def test_uniform_within_pool() -> None:
    # Two closed frames, one in each episode: both must be drawn about equally often.
    masks = [np.array([True, False, False]), np.array([False, True])]
    draws = list(GripperGatedSampler(masks, 4000, closed_fraction=1.0, seed=3))
    counts = {d: draws.count(d) for d in set(draws)}
    assert set(counts) == {(0, 0), (1, 1)}
    assert abs(counts[(0, 0)] - counts[(1, 1)]) < 300


def test_no_closed_frames_falls_back_to_open(caplog: pytest.LogCaptureFixture) -> None:
    masks = [np.zeros(10, dtype=bool), np.zeros(4, dtype=bool)]
    with caplog.at_level(logging.WARNING):
        sampler = GripperGatedSampler(masks, 100)
    assert "no closed-gripper frames" in caplog.text
    draws = list(sampler)
    assert len(draws) == 100
    assert closed_fraction_of(draws, masks) == 0.0
    assert sampler.closed_fraction == 0.0 and sampler.requested_closed_fraction == 0.95


def test_no_open_frames_falls_back_to_closed() -> None:
    masks = [np.ones(7, dtype=bool)]
    draws = list(GripperGatedSampler(masks, 50))
    assert closed_fraction_of(draws, masks) == 1.0


def test_episode_without_closed_frames_only_feeds_open_pool() -> None:
    masks = [np.zeros(20, dtype=bool), np.ones(5, dtype=bool)]
    draws = list(GripperGatedSampler(masks, 1000, seed=0))
    closed = [d for d in draws if masks[d[0]][d[1]]]
    assert all(e == 1 for e, _ in closed)
    assert closed_fraction_of(draws, masks) == pytest.approx(0.95, abs=1e-3)


def test_deterministic_and_epoch_dependent() -> None:
    masks = [np.array([True, False] * 20)]
    a = GripperGatedSampler(masks, 64, seed=5)
    b = GripperGatedSampler(masks, 64, seed=5)
    assert list(a) == list(b)
    first = list(a)
    a.set_epoch(1)
    assert list(a) != first
    b.load_state_dict(a.state_dict())
    assert list(a) == list(b)


@pytest.mark.parametrize("world_size", [2, 3])
def test_ranks_partition_the_global_draw(world_size: int) -> None:
    masks = [np.array([True, True, False, True, False] * 8)]
    single = GripperGatedSampler(masks, 30, seed=2)
    shards = [
        list(GripperGatedSampler(masks, 30, seed=2, rank=r, world_size=world_size))
        for r in range(world_size)
    ]
    assert all(len(s) == len(shards[0]) for s in shards)
    interleaved = [shards[i % world_size][i // world_size] for i in range(30)]
    assert interleaved == list(single)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_samples": 0}, "num_samples"),
        ({"closed_fraction": 1.5}, "closed_fraction"),
        ({"rank": 2, "world_size": 2}, "rank"),
    ],
)
def test_bad_arguments(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"num_samples": 10} | kwargs
    num = args.pop("num_samples")
    with pytest.raises(ValueError, match=match):
        GripperGatedSampler([np.ones(3, dtype=bool)], num, **args)  # type: ignore[arg-type]


def test_bad_masks() -> None:
    with pytest.raises(ValueError, match="at least one episode"):
        GripperGatedSampler([], 10)
    with pytest.raises(ValueError, match=r"expected shape \(T,\)"):
        GripperGatedSampler([np.ones((3, 2), dtype=bool)], 10)
    with pytest.raises(ValueError, match="empty"):
        GripperGatedSampler([np.zeros(0, dtype=bool)], 10)
