"""GripperGatedSampler and the one rule that splits a global batch over ranks and micro-batches."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tactile_zoo.data import GripperGatedSampler
from tactile_zoo.data.samplers import EpochSampler, ShardedBatchSampler, closed_fraction_of, shard


def _draws(masks: list[np.ndarray], n: int, **kwargs: object) -> list[tuple[int, int]]:
    """One epoch of ``n`` draws, as the steps of batch 1 see it."""
    sampler = GripperGatedSampler(masks, 1, samples_per_epoch=n, **kwargs)  # type: ignore[arg-type]
    return [sampler.indices(step)[0] for step in range(n)]


masks_strategy = st.lists(
    st.lists(st.booleans(), min_size=1, max_size=60).map(lambda v: np.array(v, dtype=bool)),
    min_size=1,
    max_size=5,
).filter(lambda ms: any(m.any() for m in ms) and any((~m).any() for m in ms))


@given(masks=masks_strategy, seed=st.integers(0, 2**16))
def test_closed_fraction_converges_to_095(masks: list[np.ndarray], seed: int) -> None:
    n = 2000
    draws = _draws(masks, n, seed=seed)
    assert len(draws) == n
    # Exact per-epoch count: the fraction is 0.95 up to rounding of 0.95 * n.
    assert closed_fraction_of(draws, masks) == pytest.approx(0.95, abs=1.0 / n)
    for e, f in draws:
        assert 0 <= e < len(masks) and 0 <= f < len(masks[e])


@given(masks=masks_strategy, frac=st.floats(0.0, 1.0))
def test_configurable_fraction(masks: list[np.ndarray], frac: float) -> None:
    draws = _draws(masks, 500, closed_fraction=frac, seed=1)
    assert closed_fraction_of(draws, masks) == pytest.approx(frac, abs=1.0 / 500 + 1e-9)


def test_uniform_within_pool() -> None:
    # Two closed frames, one in each episode: both must be drawn about equally often.
    masks = [np.array([True, False, False]), np.array([False, True])]
    draws = _draws(masks, 4000, closed_fraction=1.0, seed=3)
    counts = {d: draws.count(d) for d in set(draws)}
    assert set(counts) == {(0, 0), (1, 1)}
    assert abs(counts[(0, 0)] - counts[(1, 1)]) < 300


def test_no_closed_frames_falls_back_to_open(caplog: pytest.LogCaptureFixture) -> None:
    masks = [np.zeros(10, dtype=bool), np.zeros(4, dtype=bool)]
    with caplog.at_level(logging.WARNING):
        sampler = GripperGatedSampler(masks, 100)
    assert "no closed-gripper frames" in caplog.text
    draws = sampler.indices(0)
    assert len(draws) == 100
    assert closed_fraction_of(draws, masks) == 0.0
    assert sampler.closed_fraction == 0.0 and sampler.requested_closed_fraction == 0.95


def test_no_open_frames_falls_back_to_closed() -> None:
    masks = [np.ones(7, dtype=bool)]
    draws = GripperGatedSampler(masks, 50).indices(0)
    assert closed_fraction_of(draws, masks) == 1.0


def test_episode_without_closed_frames_only_feeds_open_pool() -> None:
    masks = [np.zeros(20, dtype=bool), np.ones(5, dtype=bool)]
    draws = _draws(masks, 1000, seed=0)
    closed = [d for d in draws if masks[d[0]][d[1]]]
    assert all(e == 1 for e, _ in closed)
    assert closed_fraction_of(draws, masks) == pytest.approx(0.95, abs=1e-3)


def test_deterministic_and_epoch_dependent() -> None:
    masks = [np.array([True, False] * 20)]
    a = GripperGatedSampler(masks, 8, samples_per_epoch=64, seed=5)
    b = GripperGatedSampler(masks, 8, samples_per_epoch=64, seed=5)
    assert a.steps_per_epoch == 8
    assert [a.indices(s) for s in range(20)] == [b.indices(s) for s in reversed(range(20))][::-1]
    assert np.array_equal(a.epoch_draw(0)[:8], np.array(a.indices(0)))
    assert a.indices(8) == [tuple(r) for r in a.epoch_draw(1)[:8].tolist()]
    assert a.indices(0) != a.indices(8), "every epoch has its own draw"
    other = GripperGatedSampler(masks, 8, samples_per_epoch=64, seed=6)
    assert other.indices(0) != a.indices(0)


# --------------------------------------------------------------------------- the split rule


@given(
    world_size=st.integers(1, 4),
    grad_accum=st.integers(1, 3),
    per_shard=st.integers(1, 3),
    step=st.integers(0, 50),
)
def test_world_size_and_accumulation_are_interchangeable(
    world_size: int, grad_accum: int, per_shard: int, step: int
) -> None:
    batch = world_size * grad_accum * per_shard
    sampler = EpochSampler(13, batch, seed=1)
    ranks = [
        ShardedBatchSampler(sampler, rank=r, world_size=world_size, grad_accum=grad_accum,
                            end_step=step + 1).micro_batches(step)
        for r in range(world_size)
    ]  # fmt: skip
    shards = [micro for rank in ranks for micro in rank]
    # Rank-major contiguous shards: the global batch in order, every item once.
    assert [i for s in shards for i in s] == sampler.indices(step)
    assert all(len(s) == per_shard for s in shards)
    # W processes x A micro-batches == one process with W * A micro-batches.
    alone = ShardedBatchSampler(
        sampler, grad_accum=world_size * grad_accum, end_step=step + 1
    ).micro_batches(step)
    assert alone == shards


def test_sharded_sampler_resumes_and_refuses_uneven_splits() -> None:
    sampler = EpochSampler(10, 4, seed=0)
    full = list(ShardedBatchSampler(sampler, rank=1, world_size=2, end_step=5))
    assert len(full) == 5 and all(len(b) == 2 for b in full)
    assert (
        list(ShardedBatchSampler(sampler, rank=1, world_size=2, start_step=3, end_step=5))
        == (full[3:])
    )
    with pytest.raises(ValueError, match="divisible"):
        ShardedBatchSampler(sampler, world_size=3, end_step=1)
    with pytest.raises(ValueError, match="rank"):
        ShardedBatchSampler(sampler, rank=2, world_size=2, end_step=1)
    with pytest.raises(ValueError, match="equal shards"):
        shard([1, 2, 3], 0, 2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"batch_size": 0}, "batch_size"),
        ({"samples_per_epoch": 0}, "samples_per_epoch"),
        ({"closed_fraction": 1.5}, "closed_fraction"),
    ],
)
def test_bad_arguments(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"batch_size": 10} | kwargs
    num = args.pop("batch_size")
    with pytest.raises(ValueError, match=match):
        GripperGatedSampler([np.ones(3, dtype=bool)], num, **args)  # type: ignore[arg-type]


def test_bad_masks() -> None:
    with pytest.raises(ValueError, match="at least one episode"):
        GripperGatedSampler([], 10)
    with pytest.raises(ValueError, match=r"expected shape \(T,\)"):
        GripperGatedSampler([np.ones((3, 2), dtype=bool)], 10)
    with pytest.raises(ValueError, match="empty"):
        GripperGatedSampler([np.zeros(0, dtype=bool)], 10)
