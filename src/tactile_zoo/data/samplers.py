"""Frame samplers for tactile-encoder pretraining.

The paper (Section III-C) draws 95% of the pretraining frames from periods in which the gripper is
closed and 5% from periods in which it is open, so that no-contact frames do not dominate.
:class:`GripperGatedSampler` implements that draw over a set of episodes.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence

import numpy as np
from torch.utils.data import Sampler

logger = logging.getLogger(__name__)


class GripperGatedSampler(Sampler[tuple[int, int]]):
    """Draw ``(episode_index, frame_index)`` pairs, a fixed fraction of them from closed-gripper frames.

    Each epoch draws ``num_samples`` frames: exactly ``round(closed_fraction * num_samples)`` of
    them uniformly (with replacement) from the pooled closed-gripper frames of all episodes and
    the rest uniformly from the pooled open-gripper frames, in a random order. Pooling means every
    frame of the data set in a pool is equally likely, so long episodes contribute more frames.

    Fallback when a pool is empty: an episode without closed (or open) frames simply contributes
    nothing to that pool. If the whole data set has no closed frames, every sample is drawn from
    the open frames (and vice versa); a warning is logged once at construction. Only a data set
    without any frame at all is an error.

    Distributed use: every rank builds the same global sequence from ``seed`` and the epoch set by
    :meth:`set_epoch`, padded by wrapping to a multiple of ``world_size``; rank ``r`` takes
    positions ``r, r + world_size, ...``. The union over ranks is therefore the single-process
    sequence (plus padding), which keeps DDP runs comparable with one process.

    Args:
        gripper_masks: One ``(T_i,)`` bool array per episode, ``True`` where the gripper is closed.
        num_samples: Frames drawn per epoch over all ranks (> 0).
        closed_fraction: Fraction of the draws from closed-gripper frames, in ``[0, 1]``.
        seed: Base seed; the draw of epoch ``e`` uses ``seed + e``.
        rank: This process's rank in ``[0, world_size)``.
        world_size: Number of data-parallel processes.
    """

    def __init__(
        self,
        gripper_masks: Sequence[np.ndarray],
        num_samples: int,
        *,
        closed_fraction: float = 0.95,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples <= 0:
            raise ValueError(f"num_samples: expected a positive int, got {num_samples!r}")
        if not 0.0 <= float(closed_fraction) <= 1.0:
            raise ValueError(f"closed_fraction: expected a value in [0, 1], got {closed_fraction}")
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(
                f"rank/world_size: expected 0 <= rank < world_size, got rank={rank}, "
                f"world_size={world_size}"
            )
        if len(gripper_masks) == 0:
            raise ValueError("gripper_masks: expected at least one episode, got none")
        closed_parts: list[np.ndarray] = []
        open_parts: list[np.ndarray] = []
        for i, mask in enumerate(gripper_masks):
            m = np.asarray(mask)
            if m.ndim != 1:
                raise ValueError(f"gripper_masks[{i}]: expected shape (T,), got {m.shape}")
            if m.dtype != np.bool_:
                if not np.issubdtype(m.dtype, np.number):
                    raise TypeError(
                        f"gripper_masks[{i}]: expected bool values, got dtype {m.dtype}"
                    )
                m = m != 0
            frames = np.arange(len(m), dtype=np.int64)
            ep = np.full(len(m), i, dtype=np.int64)
            closed_parts.append(np.stack([ep[m], frames[m]], axis=1))
            open_parts.append(np.stack([ep[~m], frames[~m]], axis=1))
        self.closed_pool = np.concatenate(closed_parts).reshape(-1, 2)
        self.open_pool = np.concatenate(open_parts).reshape(-1, 2)
        if len(self.closed_pool) + len(self.open_pool) == 0:
            raise ValueError("gripper_masks: all episodes are empty (no frames to sample)")
        self.requested_closed_fraction = float(closed_fraction)
        if len(self.closed_pool) == 0 and closed_fraction > 0:
            logger.warning(
                "GripperGatedSampler: no closed-gripper frames in %d episode(s); drawing every "
                "sample from the open-gripper frames",
                len(gripper_masks),
            )
            closed_fraction = 0.0
        elif len(self.open_pool) == 0 and closed_fraction < 1:
            logger.warning(
                "GripperGatedSampler: no open-gripper frames in %d episode(s); drawing every "
                "sample from the closed-gripper frames",
                len(gripper_masks),
            )
            closed_fraction = 1.0
        self.closed_fraction = float(closed_fraction)
        self.num_samples = num_samples
        self.seed = int(seed)
        self.rank = rank
        self.world_size = world_size
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Select the draw of ``epoch`` (call before iterating, as with ``DistributedSampler``)."""
        self.epoch = int(epoch)

    @property
    def num_closed(self) -> int:
        """Closed-gripper draws per epoch (over all ranks, before padding)."""
        return int(round(self.closed_fraction * self.num_samples))

    def global_indices(self, epoch: int | None = None) -> np.ndarray:
        """The whole epoch's draw over all ranks: ``(num_samples, 2)`` int64 ``(episode, frame)``."""
        rng = np.random.default_rng([self.seed, self.epoch if epoch is None else int(epoch)])
        n_closed = self.num_closed
        n_open = self.num_samples - n_closed
        parts = []
        if n_closed:
            parts.append(self.closed_pool[rng.integers(0, len(self.closed_pool), n_closed)])
        if n_open:
            parts.append(self.open_pool[rng.integers(0, len(self.open_pool), n_open)])
        draws = np.concatenate(parts)
        return draws[rng.permutation(len(draws))]

    def __len__(self) -> int:
        return math.ceil(self.num_samples / self.world_size)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        draws = self.global_indices()
        total = len(self) * self.world_size
        if total > len(draws):
            draws = np.concatenate([draws, draws[: total - len(draws)]])
        for episode, frame in draws[self.rank : total : self.world_size]:
            yield int(episode), int(frame)

    def state_dict(self) -> dict[str, int]:
        """What resuming needs (the epoch; the draw itself is a pure function of seed and epoch)."""
        return {"epoch": self.epoch, "seed": self.seed}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.epoch = int(state["epoch"])
        self.seed = int(state["seed"])


def closed_fraction_of(
    draws: Sequence[tuple[int, int]], gripper_masks: Sequence[np.ndarray]
) -> float:
    """Fraction of ``draws`` that fall on closed-gripper frames (for checks and logging)."""
    if len(draws) == 0:
        raise ValueError("draws: expected at least one (episode, frame) pair, got none")
    hits = sum(bool(np.asarray(gripper_masks[e])[f]) for e, f in draws)
    return hits / len(draws)


__all__ = ["GripperGatedSampler", "closed_fraction_of"]
