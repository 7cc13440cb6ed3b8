"""Batch samplers of the two contrastive (CLIP) fusion variants, paper Section III-D.

Both samplers draw batches of ``(episode_index, frame_index)`` pairs over a set of demonstrations
described by one gripper mask and one task label per episode:

- :class:`ClipRSampler` (CLIP-R): ``N = 256`` samples per batch, split equally over the ``D``
  tasks, every sample from a different trajectory.
- :class:`ClipTSampler` (CLIP-T, VITaL's time-aware sampling): ``N = 32`` samples per batch,
  balanced over the tasks; all samples of a task come from one trajectory and lie pairwise at least
  ``min_stride`` frames apart.

In both, ``round(closed_fraction * N)`` samples (half by default, rounded half up) are drawn from
gripper-closed frames and the rest uniformly over the trajectory. The draw of batch ``step`` is a
pure function of ``(seed, step)``, so runs are reproducible, a resumed run continues with exactly
the batches it would have seen, and every data-parallel rank computes the same global batch and
keeps its own contiguous shard (rank ``r`` of ``w`` holds samples ``[r N / w, (r + 1) N / w)``), so
``w`` ranks together see the batch one process would.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Hashable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from torch.utils.data import Sampler

logger = logging.getLogger(__name__)

__all__ = ["ClipBatch", "ClipRSampler", "ClipTSampler", "stratified_min_gap"]


@dataclass(frozen=True)
class ClipBatch:
    """One batch of samples.

    Attributes:
        episode: ``(N,)`` int64 episode indices.
        frame: ``(N,)`` int64 frame indices within each episode.
        closed_draw: ``(N,)`` bool, ``True`` for the samples drawn from gripper-closed frames
            (the other samples are uniform over their trajectory and may be closed or open).
    """

    episode: np.ndarray
    frame: np.ndarray
    closed_draw: np.ndarray

    def __len__(self) -> int:
        return len(self.episode)

    def pairs(self) -> list[tuple[int, int]]:
        """The batch as ``[(episode_index, frame_index), ...]`` (what a dataset is indexed by)."""
        return [(int(e), int(t)) for e, t in zip(self.episode, self.frame, strict=True)]

    def shard(self, rank: int, world_size: int) -> ClipBatch:
        """Rank ``rank``'s contiguous ``1 / world_size`` share of the batch."""
        n = len(self) // world_size
        sl = slice(rank * n, (rank + 1) * n)
        return ClipBatch(self.episode[sl], self.frame[sl], self.closed_draw[sl])


def stratified_min_gap(
    rng: np.random.Generator, num_positions: int, count: int, min_gap: int
) -> np.ndarray:
    """Draw ``count`` sorted positions in ``[0, num_positions)`` pairwise ``>= min_gap`` apart.

    Write the positions as ``x_j = j * min_gap + y_j`` with ``0 <= y_0 <= ... <= y_{count-1} <=
    slack``, ``slack = num_positions - (count - 1) * min_gap - 1``: any such ``y`` is a valid draw.
    The ``y_j`` come from a jittered grid over ``[0, slack]`` (stratum ``j`` is the ``j``-th of
    ``count`` equal slices, ``y_j`` uniform within it), which keeps them ordered. So the draw is
    exact down to the shortest feasible range, spreads the positions over the whole range and never
    rejects.

    Returns:
        ``(count,)`` int64, strictly increasing.

    Raises:
        ValueError: fewer than ``(count - 1) * min_gap + 1`` positions.
    """
    if count < 0 or min_gap < 1:
        raise ValueError(f"count must be >= 0 and min_gap >= 1, got {count} and {min_gap}")
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    slack = num_positions - (count - 1) * min_gap - 1
    if slack < 0:
        raise ValueError(
            f"cannot place {count} positions {min_gap} apart in {num_positions} positions: "
            f"needs at least {(count - 1) * min_gap + 1}"
        )
    edges = (np.arange(count + 1, dtype=np.int64) * (slack + 1)) // count
    low = edges[:-1]
    high = np.maximum(edges[1:], low + 1)  # exclusive; an empty stratum pins y_j to its start
    y = rng.integers(low, high)
    return np.arange(count, dtype=np.int64) * min_gap + y


def _split(total: int, parts: int) -> np.ndarray:
    """``total`` split into ``parts`` integers differing by at most one (larger ones first)."""
    return np.array([total // parts + (1 if i < total % parts else 0) for i in range(parts)])


class _ClipBatchSampler(Sampler[list[tuple[int, int]]], ABC):
    """Shared validation, task balancing, seeding and sharding of the CLIP batch samplers."""

    def __init__(
        self,
        gripper_masks: Sequence[np.ndarray],
        tasks: Sequence[Hashable],
        *,
        batch_size: int,
        closed_fraction: float = 0.5,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        num_batches: int | None = None,
        start_step: int = 0,
    ) -> None:
        name = type(self).__name__
        if len(gripper_masks) != len(tasks):
            raise ValueError(
                f"{name}: expected one task label per episode, got {len(tasks)} labels for "
                f"{len(gripper_masks)} gripper masks"
            )
        if not gripper_masks:
            raise ValueError(f"{name}: expected at least one episode, got none")
        masks = []
        for i, mask in enumerate(gripper_masks):
            m = np.asarray(mask)
            if m.ndim != 1 or len(m) == 0:
                raise ValueError(
                    f"{name}: gripper mask of episode {i} must be a non-empty (T,) array, got "
                    f"shape {m.shape}"
                )
            if m.dtype != np.bool_ and not np.issubdtype(m.dtype, np.integer):
                raise TypeError(
                    f"{name}: gripper mask of episode {i} must be bool (or 0/1 integers), got "
                    f"dtype {m.dtype}"
                )
            masks.append(m.astype(bool))
        for label, value in (("batch_size", batch_size), ("world_size", world_size)):
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name}: {label} must be a positive int, got {value!r}")
        if not isinstance(rank, int) or not 0 <= rank < world_size:
            raise ValueError(f"{name}: rank must be in [0, {world_size}), got {rank!r}")
        if batch_size % world_size:
            raise ValueError(
                f"{name}: the global batch_size ({batch_size}) must be divisible by the "
                f"world_size ({world_size}) so every rank holds an equal shard"
            )
        if not 0.0 <= float(closed_fraction) <= 1.0:
            raise ValueError(f"{name}: closed_fraction must be in [0, 1], got {closed_fraction}")
        if num_batches is not None and (not isinstance(num_batches, int) or num_batches < 0):
            raise ValueError(
                f"{name}: num_batches must be an int >= 0 or None, got {num_batches!r}"
            )
        if not isinstance(start_step, int) or start_step < 0:
            raise ValueError(f"{name}: start_step must be an int >= 0, got {start_step!r}")

        self.gripper_masks = masks
        self.tasks = list(tasks)
        # First-appearance order: deterministic for a given episode list.
        self.task_names: list[Hashable] = list(dict.fromkeys(self.tasks))
        self.task_episodes: list[np.ndarray] = [
            np.array([i for i, t in enumerate(self.tasks) if t == name_], dtype=np.int64)
            for name_ in self.task_names
        ]
        if batch_size < len(self.task_names):
            raise ValueError(
                f"{name}: batch_size ({batch_size}) must be at least the number of tasks "
                f"({len(self.task_names)}) so that every task is in every batch"
            )
        self.batch_size = batch_size
        self.closed_fraction = float(closed_fraction)
        self.seed = int(seed)
        self.rank = rank
        self.world_size = world_size
        self.num_batches = num_batches
        self.start_step = start_step

        self.task_counts = _split(batch_size, len(self.task_names))
        # Closed slots spread over the task-ordered slot list like a Bresenham line: slot i is
        # closed when floor((i + 1) f + 1/2) steps up, which totals round-half-up(N f) and gives
        # every task its share of closed draws to within one.
        i = np.arange(batch_size + 1)
        steps = np.floor(i * self.closed_fraction + 0.5).astype(np.int64)
        closed_slots = np.diff(steps).astype(bool)
        bounds = np.concatenate(([0], np.cumsum(self.task_counts)))
        self.closed_counts = np.array(
            [int(closed_slots[a:b].sum()) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        )
        self.closed_frames = [np.flatnonzero(m) for m in masks]

    @property
    def num_closed(self) -> int:
        """Closed-gripper draws per global batch: ``floor(closed_fraction * batch_size + 1/2)``."""
        return int(self.closed_counts.sum())

    @property
    def local_batch_size(self) -> int:
        return self.batch_size // self.world_size

    @abstractmethod
    def _draw_task(
        self, rng: np.random.Generator, task: int, count: int, closed: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``count`` samples of task index ``task``, the first ``closed`` from closed frames:
        ``(episode (count,), frame (count,), closed_draw (count,))``."""

    def global_batch(self, step: int) -> ClipBatch:
        """The whole batch of ``step`` (identical on every rank), in a random order."""
        if not isinstance(step, int | np.integer) or step < 0:
            raise ValueError(f"step must be an int >= 0, got {step!r}")
        rng = np.random.default_rng([self.seed, int(step)])
        episodes, frames, closed = [], [], []
        for d in range(len(self.task_names)):
            e, t, c = self._draw_task(rng, d, int(self.task_counts[d]), int(self.closed_counts[d]))
            episodes.append(e)
            frames.append(t)
            closed.append(c)
        order = rng.permutation(self.batch_size)
        return ClipBatch(
            np.concatenate(episodes)[order],
            np.concatenate(frames)[order],
            np.concatenate(closed)[order],
        )

    def local_batch(self, step: int) -> ClipBatch:
        """This rank's shard of :meth:`global_batch` ``(step)``."""
        return self.global_batch(step).shard(self.rank, self.world_size)

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        """Local batches of steps ``start_step, start_step + 1, ...`` (endless without num_batches)."""
        step = self.start_step
        while self.num_batches is None or step < self.start_step + self.num_batches:
            yield self.local_batch(step).pairs()
            step += 1

    def __len__(self) -> int:
        if self.num_batches is None:
            raise TypeError(f"{type(self).__name__} without num_batches is endless")
        return self.num_batches

    def state_dict(self) -> dict[str, int]:
        return {"start_step": self.start_step, "seed": self.seed}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["seed"]) != self.seed:
            raise ValueError(
                f"{type(self).__name__}: checkpoint was drawn with seed {state['seed']}, this "
                f"sampler has seed {self.seed}"
            )
        self.start_step = int(state["start_step"])


class ClipRSampler(_ClipBatchSampler):
    """CLIP-R batches: ``batch_size`` samples split equally over the tasks, one per trajectory.

    Task ``d`` gets ``n_d`` samples (``batch_size / D``, the first ``batch_size mod D`` tasks one
    more) from ``n_d`` different episodes of that task. Its ``c_d`` closed-gripper samples come from
    randomly chosen episodes that have closed frames, each a uniform closed frame; its other samples
    from randomly chosen remaining episodes, each a uniform frame of the whole trajectory.

    Args:
        gripper_masks: One ``(T_i,)`` bool array per episode, ``True`` where the gripper is closed.
        tasks: One task label per episode (``Episode.task``).
        batch_size: Global batch size ``N`` over all ranks (paper: 256).
        closed_fraction: Share of closed-gripper draws (paper: half).
        seed: Seed; batch ``step`` is a function of ``(seed, step)`` only.
        rank: This process's data-parallel rank.
        world_size: Number of data-parallel processes (must divide ``batch_size``).
        num_batches: Batches per ``iter()``; ``None`` iterates forever.
        start_step: First step ``iter()`` yields (set it to resume).

    Raises:
        ValueError: a task has fewer episodes than its share of the batch, or fewer episodes with
            closed frames than its closed draws.
    """

    def __init__(
        self,
        gripper_masks: Sequence[np.ndarray],
        tasks: Sequence[Hashable],
        *,
        batch_size: int = 256,
        closed_fraction: float = 0.5,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        num_batches: int | None = None,
        start_step: int = 0,
    ) -> None:
        super().__init__(
            gripper_masks,
            tasks,
            batch_size=batch_size,
            closed_fraction=closed_fraction,
            seed=seed,
            rank=rank,
            world_size=world_size,
            num_batches=num_batches,
            start_step=start_step,
        )
        self.closed_episodes = [
            np.array([e for e in eps if len(self.closed_frames[e])], dtype=np.int64)
            for eps in self.task_episodes
        ]
        problems = []
        for d, name in enumerate(self.task_names):
            n, c = int(self.task_counts[d]), int(self.closed_counts[d])
            if len(self.task_episodes[d]) < n:
                problems.append(
                    f"task {name!r} has {len(self.task_episodes[d])} episodes but needs {n} "
                    "distinct trajectories per batch"
                )
            if len(self.closed_episodes[d]) < c:
                problems.append(
                    f"task {name!r} has {len(self.closed_episodes[d])} episodes with closed-gripper "
                    f"frames but needs {c} per batch"
                )
        if problems:
            raise ValueError(
                f"ClipRSampler (batch_size {batch_size}, {len(self.task_names)} tasks): "
                + "; ".join(problems)
                + ". Lower batch_size or add demonstrations."
            )

    def _draw_task(
        self, rng: np.random.Generator, task: int, count: int, closed: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        closed_eps = rng.permutation(self.closed_episodes[task])[:closed]
        rest = np.setdiff1d(self.task_episodes[task], closed_eps)
        uniform_eps = rng.permutation(rest)[: count - closed]
        frames = [int(rng.choice(self.closed_frames[e])) for e in closed_eps]
        frames += [int(rng.integers(len(self.gripper_masks[e]))) for e in uniform_eps]
        episodes = np.concatenate((closed_eps, uniform_eps)).astype(np.int64)
        flags = np.arange(count) < closed
        return episodes, np.array(frames, dtype=np.int64), flags


class ClipTSampler(_ClipBatchSampler):
    """CLIP-T batches: balanced over tasks, each task's samples from one trajectory, spread in time.

    For every batch and task ``d`` one eligible episode is picked at random. Its ``c_d`` closed
    samples are a stratified draw (:func:`stratified_min_gap`) over the episode's closed frames,
    indexed in order, so consecutive picks are at least ``min_stride`` frames apart in time. Its
    ``n_d - c_d`` uniform samples are a stratified draw over the frames at least ``min_stride``
    away from every closed pick, again pairwise ``min_stride`` apart. The draw never rejects.

    An episode can serve ``c`` closed and ``u`` uniform draws for sure when it has at least
    ``(c - 1) * min_stride + 1`` closed frames and ``T >= c * (2 * min_stride - 1) + (u - 1) *
    min_stride + 1`` frames (the closed picks block at most ``2 * min_stride - 1`` frames each). With
    the paper's numbers (32 samples, 4 tasks, stride 30) that is 91 closed frames and 327 frames.

    Args:
        gripper_masks: One ``(T_i,)`` bool array per episode, ``True`` where the gripper is closed.
        tasks: One task label per episode (``Episode.task``).
        batch_size: Global batch size ``N`` over all ranks (paper: 32).
        min_stride: Minimum distance in frames between two samples of a task (paper: 30, 1 s).
        closed_fraction: Share of closed-gripper draws (paper: half).
        skip_short_episodes: Leave out episodes too short for the request (logged) instead of
            raising; a task without any long enough episode still raises.
        seed, rank, world_size, num_batches, start_step: As in :class:`ClipRSampler`.

    Raises:
        ValueError: at construction, before any training, when an episode (or with
            ``skip_short_episodes`` a whole task) is too short, naming the episodes and what
            they would need.
    """

    def __init__(
        self,
        gripper_masks: Sequence[np.ndarray],
        tasks: Sequence[Hashable],
        *,
        batch_size: int = 32,
        min_stride: int = 30,
        closed_fraction: float = 0.5,
        skip_short_episodes: bool = False,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        num_batches: int | None = None,
        start_step: int = 0,
    ) -> None:
        super().__init__(
            gripper_masks,
            tasks,
            batch_size=batch_size,
            closed_fraction=closed_fraction,
            seed=seed,
            rank=rank,
            world_size=world_size,
            num_batches=num_batches,
            start_step=start_step,
        )
        if isinstance(min_stride, bool) or not isinstance(min_stride, int) or min_stride < 1:
            raise ValueError(f"ClipTSampler: min_stride must be an int >= 1, got {min_stride!r}")
        self.min_stride = min_stride
        short: list[str] = []
        eligible: list[np.ndarray] = []
        for d, name in enumerate(self.task_names):
            c = int(self.closed_counts[d])
            u = int(self.task_counts[d]) - c
            need_closed, need_frames = self.required_frames(c, u, min_stride)
            keep = []
            for e in self.task_episodes[d]:
                n_closed, n_frames = len(self.closed_frames[e]), len(self.gripper_masks[e])
                if n_closed >= need_closed and n_frames >= need_frames:
                    keep.append(e)
                else:
                    short.append(
                        f"episode {e} (task {name!r}: {n_frames} frames, {n_closed} closed; needs "
                        f">= {need_frames} frames and >= {need_closed} closed for {c} closed + "
                        f"{u} uniform samples at min_stride {min_stride})"
                    )
            eligible.append(np.array(keep, dtype=np.int64))
        empty = [str(self.task_names[d]) for d, eps in enumerate(eligible) if len(eps) == 0]
        if short and (not skip_short_episodes or empty):
            raise ValueError(
                "ClipTSampler: trajectories too short for the request: "
                + "; ".join(short[:10])
                + (f"; ... ({len(short)} in all)" if len(short) > 10 else "")
                + ". Lower batch_size or min_stride"
                + (", or pass skip_short_episodes=True." if not empty else ".")
            )
        if short:
            logger.warning("ClipTSampler: leaving out %d short episodes: %s", len(short), short)
        self.eligible_episodes = eligible

    @staticmethod
    def required_frames(closed: int, uniform: int, min_stride: int) -> tuple[int, int]:
        """``(closed frames, total frames)`` an episode needs for ``closed + uniform`` draws."""
        need_closed = (closed - 1) * min_stride + 1 if closed else 0
        if not uniform:
            return need_closed, max(need_closed, 1)
        return need_closed, closed * (2 * min_stride - 1) + (uniform - 1) * min_stride + 1

    def _draw_task(
        self, rng: np.random.Generator, task: int, count: int, closed: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        episode = int(rng.choice(self.eligible_episodes[task]))
        closed_frames = self.closed_frames[episode]
        picks = closed_frames[stratified_min_gap(rng, len(closed_frames), closed, self.min_stride)]
        length = len(self.gripper_masks[episode])
        blocked = np.zeros(length, dtype=bool)
        for p in picks:
            blocked[max(0, p - self.min_stride + 1) : p + self.min_stride] = True
        free = np.flatnonzero(~blocked)
        uniform = free[stratified_min_gap(rng, len(free), count - closed, self.min_stride)]
        frames = np.concatenate((picks, uniform)).astype(np.int64)
        flags = np.arange(count) < closed
        return np.full(count, episode, dtype=np.int64), frames, flags
