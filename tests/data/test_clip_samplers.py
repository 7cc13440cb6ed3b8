from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tactile_zoo.data.samplers import ClipRSampler, ClipTSampler, stratified_min_gap


def _half(n: int) -> int:
    return math.floor(n * 0.5 + 0.5)


def _shares(n: int, d: int) -> list[int]:
    return [n // d + (1 if i < n % d else 0) for i in range(d)]


@st.composite
def clip_r_case(draw: st.DrawFn) -> tuple[list[np.ndarray], list[str], int]:
    num_tasks = draw(st.integers(1, 3))
    masks, tasks = [], []
    for d in range(num_tasks):
        for i in range(draw(st.integers(2, 6))):
            length = draw(st.integers(1, 40))
            mask = np.array(draw(st.lists(st.booleans(), min_size=length, max_size=length)))
            if i == 0:
                mask[draw(st.integers(0, length - 1))] = True  # every task can serve closed draws
            masks.append(mask)
            tasks.append(f"task{d}")
    per_task = [tasks.count(f"task{d}") for d in range(num_tasks)]
    with_closed = [
        sum(m.any() for m, t in zip(masks, tasks, strict=True) if t == f"task{d}")
        for d in range(num_tasks)
    ]
    # Largest batch every task can serve with distinct trajectories and its closed draws.
    limit = min(min(per_task), 2 * min(with_closed)) * num_tasks
    return masks, tasks, draw(st.integers(num_tasks, limit))


@settings(max_examples=40)
@given(case=clip_r_case(), seed=st.integers(0, 10), step=st.integers(0, 1000))
def test_clip_r_properties(case, seed: int, step: int) -> None:
    masks, tasks, n = case
    sampler = ClipRSampler(masks, tasks, batch_size=n, seed=seed)
    batch = sampler.global_batch(step)
    assert len(batch) == n
    # Balanced over tasks, each sample from a distinct trajectory.
    task_of = np.array([int(tasks[e][4:]) for e in batch.episode])
    num_tasks = len(set(tasks))
    assert sorted(np.bincount(task_of, minlength=num_tasks).tolist(), reverse=True) == sorted(
        _shares(n, num_tasks), reverse=True
    )
    assert len(set(batch.episode.tolist())) == n
    # Exactly half (rounded half up) drawn from closed-gripper frames, and those are closed.
    assert batch.closed_draw.sum() == _half(n)
    for e, t, c in zip(batch.episode, batch.frame, batch.closed_draw, strict=True):
        assert 0 <= t < len(masks[e])
        if c:
            assert masks[e][t]
    # Deterministic under the seed; indices() is the batch's pairs (what the runtime shards).
    again = ClipRSampler(masks, tasks, batch_size=n, seed=seed).global_batch(step)
    assert batch.pairs() == again.pairs() == sampler.indices(step)


@st.composite
def clip_t_case(draw: st.DrawFn) -> tuple[list[np.ndarray], list[str], int, int]:
    num_tasks = draw(st.integers(1, 3))
    stride = draw(st.integers(1, 6))
    n = draw(st.integers(num_tasks, 4 * num_tasks))
    masks, tasks = [], []
    for d in range(num_tasks):
        for _ in range(draw(st.integers(1, 3))):
            length = draw(st.integers(1, 120))
            start = draw(st.integers(0, length - 1))
            stop = draw(st.integers(start, length))
            mask = np.zeros(length, dtype=bool)
            mask[start:stop] = True
            # Sprinkle isolated closed frames too, so the closed set is not always one block.
            extra = draw(st.lists(st.integers(0, length - 1), max_size=5))
            mask[extra] = True
            masks.append(mask)
            tasks.append(f"task{d}")
    return masks, tasks, n, stride


def _feasible(masks, tasks, n: int, stride: int) -> bool:
    """The documented guarantee: (c - 1) s + 1 closed frames, c (2s - 1) + (u - 1) s + 1 frames."""
    names = list(dict.fromkeys(tasks))
    shares = _shares(n, len(names))
    closed_slots = np.diff(np.floor(np.arange(n + 1) * 0.5 + 0.5)).astype(bool)
    bounds = np.concatenate(([0], np.cumsum(shares)))
    for d, name in enumerate(names):
        c = int(closed_slots[bounds[d] : bounds[d + 1]].sum())
        u = shares[d] - c
        for m, t in zip(masks, tasks, strict=True):
            if t != name:
                continue
            if c and m.sum() < (c - 1) * stride + 1:
                return False
            if u and len(m) < c * (2 * stride - 1) + (u - 1) * stride + 1:
                return False
    return True


@settings(max_examples=40)
@given(case=clip_t_case(), seed=st.integers(0, 10), step=st.integers(0, 1000))
def test_clip_t_properties(case, seed: int, step: int) -> None:
    masks, tasks, n, stride = case
    if not _feasible(masks, tasks, n, stride):
        with pytest.raises(ValueError, match="too short"):
            ClipTSampler(masks, tasks, batch_size=n, min_stride=stride, seed=seed)
        return
    sampler = ClipTSampler(masks, tasks, batch_size=n, min_stride=stride, seed=seed)
    batch = sampler.global_batch(step)
    assert len(batch) == n
    assert batch.closed_draw.sum() == _half(n)
    num_tasks = len(set(tasks))
    per_task: dict[str, list[int]] = {}
    for e, t, c in zip(batch.episode, batch.frame, batch.closed_draw, strict=True):
        assert 0 <= t < len(masks[e])
        if c:
            assert masks[e][t]
        per_task.setdefault(tasks[e], []).append(int(e))
    assert sorted(len(v) for v in per_task.values()) == sorted(_shares(n, num_tasks))
    for eps in per_task.values():
        # One trajectory per task, samples pairwise at least min_stride apart.
        assert len(set(eps)) == 1
        frames = np.sort(batch.frame[batch.episode == eps[0]])
        assert np.all(np.diff(frames) >= stride)
    again = ClipTSampler(masks, tasks, batch_size=n, min_stride=stride, seed=seed)
    assert again.global_batch(step).pairs() == batch.pairs()


@given(
    count=st.integers(1, 12),
    gap=st.integers(1, 40),
    slack=st.integers(0, 50),
    seed=st.integers(0, 100),
)
def test_stratified_draw_is_exact_down_to_the_limit(
    count: int, gap: int, slack: int, seed: int
) -> None:
    m = (count - 1) * gap + 1 + slack
    x = stratified_min_gap(np.random.default_rng(seed), m, count, gap)
    assert len(x) == count and x[0] >= 0 and x[-1] < m
    assert np.all(np.diff(x) >= gap)
    if slack == 0:
        assert x.tolist() == [j * gap for j in range(count)]
    with pytest.raises(ValueError, match="needs at least"):
        stratified_min_gap(np.random.default_rng(seed), (count - 1) * gap, count, gap + 1)


def test_paper_sizes_and_the_length_check() -> None:
    # N = 32 over 4 tasks: 8 per task, 4 of them closed, 30 frames apart.
    def episode(length: int, closed: slice) -> np.ndarray:
        m = np.zeros(length, dtype=bool)
        m[closed] = True
        return m

    assert ClipTSampler.required_frames(4, 4, 30) == (91, 327)
    ok = [episode(327, slice(100, 191)) for _ in range(4)]
    tasks = ["board", "screw", "usb", "vase"]
    batch = ClipTSampler(ok, tasks).global_batch(0)
    assert len(batch) == 32 and batch.closed_draw.sum() == 16
    short = [*ok[:3], episode(326, slice(100, 191))]
    with pytest.raises(ValueError, match=r"episode 3 .*326 frames.*needs >= 327 frames"):
        ClipTSampler(short, tasks)
    few_closed = [*ok[:3], episode(400, slice(0, 90))]
    with pytest.raises(ValueError, match=r"90 closed.*>= 91 closed"):
        ClipTSampler(few_closed, tasks)
    # Skipping short episodes works while every task keeps one.
    sampler = ClipTSampler([*ok, short[3]], [*tasks, "vase"], skip_short_episodes=True)
    assert 4 not in sampler.global_batch(0).episode

    # CLIP-R: 256 over 4 tasks needs 64 distinct trajectories per task.
    masks = [episode(50, slice(10, 20)) for _ in range(4 * 64)]
    r_tasks = [t for t in tasks for _ in range(64)]
    batch = ClipRSampler(masks, r_tasks).global_batch(7)
    assert len(batch) == 256 and len(set(batch.episode.tolist())) == 256
    assert batch.closed_draw.sum() == 128
    with pytest.raises(ValueError, match="needs 64 distinct trajectories"):
        ClipRSampler(masks[:-1], r_tasks[:-1])


def test_determinism_and_validation() -> None:
    masks = [np.r_[np.zeros(5, bool), np.ones(5, bool)] for _ in range(4)]
    tasks = ["a", "a", "b", "b"]
    sampler = ClipRSampler(masks, tasks, batch_size=4)
    assert [sampler.indices(s) for s in range(5)] == [
        ClipRSampler(masks, tasks, batch_size=4).indices(s) for s in range(5)
    ]
    assert sampler.indices(0) != sampler.indices(1)
    with pytest.raises(ValueError, match="one task label per episode"):
        ClipRSampler(masks, tasks[:3], batch_size=2)
    with pytest.raises(ValueError, match="at least the number of tasks"):
        ClipRSampler(masks, ["a", "b", "c", "d"], batch_size=3)
    with pytest.raises(TypeError, match="bool"):
        ClipRSampler([np.zeros(4, dtype=np.float32)], ["a"], batch_size=1)
    with pytest.raises(ValueError, match="closed-gripper"):
        ClipRSampler([np.zeros(4, bool)] * 2, ["a", "a"], batch_size=2)
    with pytest.raises(ValueError, match="batch_size"):
        ClipRSampler(masks, tasks, batch_size=0)
