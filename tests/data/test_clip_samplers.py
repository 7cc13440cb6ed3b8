from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tactile_zoo.data.samplers import ClipRSampler, ClipTSampler
from tactile_zoo.data.spacing import SpacedDraw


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


def _max_closed(mask: np.ndarray, count: int, stride: int) -> int:
    """Most closed frames among ``count`` frames pairwise >= stride apart (-1: none fit), by a
    plain DP over frames (independent of the library's gap decomposition)."""
    length = len(mask)
    best = np.full((length + stride + 1, count + 1), -(10**9), dtype=np.int64)
    best[:, 0] = 0
    for t in range(length - 1, -1, -1):
        best[t, 1:] = np.maximum(best[t + 1, 1:], int(mask[t]) + best[t + stride, :-1])
    return int(max(best[0, count], -1))


def _feasible(masks, tasks, n: int, stride: int) -> bool:
    """An episode serves c closed + u uniform draws iff some n = c + u frames pairwise >= stride
    apart include c closed ones (the extra closed frames count as uniform draws)."""
    names = list(dict.fromkeys(tasks))
    shares = _shares(n, len(names))
    closed_slots = np.diff(np.floor(np.arange(n + 1) * 0.5 + 0.5)).astype(bool)
    bounds = np.concatenate(([0], np.cumsum(shares)))
    for d, name in enumerate(names):
        c = int(closed_slots[bounds[d] : bounds[d + 1]].sum())
        for m, t in zip(masks, tasks, strict=True):
            if t == name and _max_closed(m, shares[d], stride) < c:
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


def _spaced_subsets(frames, count: int, stride: int):
    return [
        c
        for c in itertools.combinations(frames, count)
        if all(b - a >= stride for a, b in itertools.pairwise(c))
    ]


@st.composite
def small_trajectory(draw: st.DrawFn) -> tuple[np.ndarray, int, int, int]:
    length = draw(st.integers(4, 18))
    mask = np.array(draw(st.lists(st.booleans(), min_size=length, max_size=length)))
    return mask, draw(st.integers(0, 2)), draw(st.integers(0, 2)), draw(st.integers(1, 4))


@settings(max_examples=12)
@given(case=small_trajectory(), seed=st.integers(0, 2**16))
def test_spaced_draw_matches_the_enumerated_distribution(case, seed: int) -> None:
    # The distribution written out by enumeration: the uniform frames U uniform over the spaced
    # placements that leave room for c closed frames, then the closed frames C uniform over the
    # spaced closed placements that keep the stride from U. Compared by chi-square on the
    # frame marginals of each half (and the joint feasibility, exactly).
    mask, closed, uniform, stride = case
    frames = range(len(mask))
    options = {}
    for u_set in _spaced_subsets(frames, uniform, stride):
        free = [t for t in frames if mask[t] and all(abs(t - p) >= stride for p in u_set)]
        compatible = _spaced_subsets(free, closed, stride)
        if compatible:
            options[u_set] = compatible
    draw = SpacedDraw(mask, closed, uniform, stride)
    assert draw.feasible == bool(options)
    if not options:
        with pytest.raises(ValueError, match="no placement"):
            draw.draw(np.random.default_rng(0))
        return
    expect_u, expect_c = np.zeros(len(mask)), np.zeros(len(mask))
    for u_set, compatible in options.items():
        expect_u[list(u_set)] += 1 / len(options)
        for c_set in compatible:
            expect_c[list(c_set)] += 1 / len(options) / len(compatible)
    rng = np.random.default_rng(seed)
    draws = 1000
    seen_u, seen_c = np.zeros(len(mask)), np.zeros(len(mask))
    for _ in range(draws):
        c_frames, u_frames = draw.draw(rng)
        assert len(c_frames) == closed and len(u_frames) == uniform
        assert mask[c_frames].all()
        both = np.sort(np.concatenate((c_frames, u_frames)))
        assert np.all(np.diff(both) >= stride)
        seen_u[u_frames] += 1
        seen_c[c_frames] += 1
    for seen, expect in ((seen_u, expect_u), (seen_c, expect_c)):
        assert np.all(seen[expect == 0] == 0)
        cells = expect > 0
        chi2 = float((((seen - draws * expect) ** 2)[cells] / (draws * expect[cells])).sum())
        dof = max(int(cells.sum()) - 1, 1)
        # Far in the tail (p < 1e-6 for a chi-square of that many degrees of freedom).
        assert chi2 <= dof + 7 * math.sqrt(2 * dof) + 15, (chi2, dof)


@st.composite
def long_grasp_case(draw: st.DrawFn) -> tuple[list[np.ndarray], list[str], int, int]:
    """Trajectories whose grasp leaves room for the closed picks wherever the uniform ones land
    (grasp >= u (2s - 1) + (c - 1) s + 1 frames), 1-2 tasks, 2-8 samples per task."""
    num_tasks = draw(st.integers(1, 2))
    per_task = draw(st.integers(2, 8))
    stride = draw(st.integers(1, 12))
    c = (per_task + 1) // 2
    need = (per_task - c) * (2 * stride - 1) + (c - 1) * stride + 1
    masks, tasks = [], []
    for d in range(num_tasks):
        for _ in range(draw(st.integers(1, 2))):
            grasp = draw(st.integers(need, need + 300))
            length = draw(st.integers(max(grasp + 20, (per_task - 1) * stride + 1), 3 * grasp + 60))
            start = draw(st.integers(0, length - grasp))
            mask = np.zeros(length, dtype=bool)
            mask[start : start + grasp] = True
            masks.append(mask)
            tasks.append(f"task{d}")
    return masks, tasks, per_task * num_tasks, stride


@settings(max_examples=12)
@given(case=long_grasp_case(), seed=st.integers(0, 2**16))
def test_clip_t_uniform_half_is_uniform_over_the_trajectory(case, seed: int) -> None:
    masks, tasks, n, stride = case
    sampler = ClipTSampler(masks, tasks, batch_size=n, min_stride=stride, seed=seed)
    times, on_closed, share = [], [], []
    for step in range(200):
        batch = sampler.global_batch(step)
        assert batch.closed_draw.sum() == _half(n)
        for e in np.unique(batch.episode):
            rows = batch.episode == e
            assert np.all(np.diff(np.sort(batch.frame[rows])) >= stride)
            assert masks[e][batch.frame[rows & batch.closed_draw]].all()
            uniform = batch.frame[rows & ~batch.closed_draw]
            times.extend((uniform + 0.5) / len(masks[e]))
            on_closed.extend(masks[e][uniform])
            share.extend([masks[e].mean()] * len(uniform))
    # Time: Kolmogorov-Smirnov distance of the uniform draws' relative times from U(0, 1).
    # The draws of one batch are spaced, not independent, so the bound is the 1e-4 KS quantile
    # for n independent draws widened by the spacing's edge effect (about stride / length).
    x = np.sort(np.array(times))
    k = len(x)
    ks = np.max(np.maximum(np.arange(1, k + 1) / k - x, x - np.arange(k) / k))
    edge = max(stride / len(m) for m in masks)
    assert ks <= 2.2 / math.sqrt(k) + edge, (ks, k)
    # Closed share: as often on closed frames as the trajectories are closed (within 4 sigma).
    expected = float(np.mean(share))
    sigma = math.sqrt(expected * (1 - expected) / k)
    assert abs(float(np.mean(on_closed)) - expected) <= 4 * sigma + edge


def test_clip_t_uniform_half_at_the_paper_sizes() -> None:
    # The case: N = 32 over 4 tasks, T = 400, frames 100-249 closed (37.5%), stride 30.
    # The 150 closed frames hold at most 5 samples 30 apart and 4 are the closed draws, so at
    # most 1 of a task's 4 uniform draws can be closed (25%); the draw puts them there as often
    # as the stride allows (about 19%, before this sampler: none), and at 600 frames with the
    # same share of closed frames about as often as the share (about 36%).
    for length, closed, low, high in (
        (400, slice(100, 250), 0.15, 0.25),
        (600, slice(150, 375), 0.32, 0.40),
    ):
        mask = np.zeros(length, dtype=bool)
        mask[closed] = True
        tasks = ["board", "screw", "usb", "vase"]
        sampler = ClipTSampler([mask] * 4, tasks, batch_size=32, min_stride=30)
        frames = np.concatenate(
            [(b := sampler.global_batch(s)).frame[~b.closed_draw] for s in range(150)]
        )
        assert low <= mask[frames].mean() <= high
        # Every 50-frame stretch gets uniform draws, the grasp included.
        density = np.bincount(frames // 50, minlength=length // 50) / len(frames)
        assert density.min() > 0.03, density


def test_paper_sizes_and_the_length_check() -> None:
    # N = 32 over 4 tasks: 8 per task, 4 of them closed, 30 frames apart.
    def episode(length: int, closed: slice) -> np.ndarray:
        m = np.zeros(length, dtype=bool)
        m[closed] = True
        return m

    # Lower bounds: 91 closed frames for 4 closed draws 30 apart, 211 frames for 8 draws.
    assert ClipTSampler.required_frames(4, 4, 30) == (91, 211)
    # At 211 frames the 8 draws sit exactly 30 apart: a grasp over frames 60-150 serves them.
    ok = [episode(211, slice(60, 151)) for _ in range(4)]
    tasks = ["board", "screw", "usb", "vase"]
    batch = ClipTSampler(ok, tasks).global_batch(0)
    assert len(batch) == 32 and batch.closed_draw.sum() == 16
    assert sorted(batch.frame[batch.episode == 0].tolist()) == list(range(0, 211, 30))
    # The check is exact: the same length with the grasp at 100-190 holds only 3 of the 8 spots.
    short = [*ok[:3], episode(211, slice(100, 191))]
    with pytest.raises(ValueError, match=r"episode 3 .*211 frames, 91 closed.*no placement"):
        ClipTSampler(short, tasks)
    with pytest.raises(ValueError, match=r"210 frames.*needs >= 211 frames"):
        ClipTSampler([*ok[:3], episode(210, slice(0, 210))], tasks)
    few_closed = [*ok[:3], episode(400, slice(0, 90))]
    with pytest.raises(ValueError, match=r"90 closed.*spanning >= 91"):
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
