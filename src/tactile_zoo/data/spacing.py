"""Exact draws of frames spaced at least ``s`` apart in one trajectory (CLIP-T's batches).

One task's CLIP-T samples come from one trajectory of ``T`` frames: ``c`` on closed-gripper
frames and ``u`` uniform over the whole trajectory, all pairwise at least ``s`` frames apart
(paper Section III-D). :class:`SpacedDraw` draws them **uniform half first**:

1. the ``u`` uniform frames: uniform over every placement of ``u`` frames pairwise ``>= s``
   apart that leaves room for ``c`` closed frames;
2. the ``c`` closed frames: uniform over the placements on closed frames, pairwise ``>= s``
   apart and ``>= s`` from every uniform frame.

So the uniform half is as uniform over time as the stride allows (it avoids only placements
that would leave no room for the closed picks), and the closed half is uniform given it.

Both steps are sampled from exact counts, one frame at a time, so a draw never rejects and
never fails. The counting rests on one fact: the uniform frames ``p_1 < ... < p_u`` cut the
trajectory into the gaps ``[0, p_1 - s], [p_1 + s, p_2 - s], ..., [p_u + s, T - 1]``; closed
picks in different gaps are at least ``2 s`` apart, so the closed capacity of a placement is
the sum over the gaps of ``g(lo, hi)``, the most closed frames pairwise ``>= s`` apart in
``[lo, hi]``, which the greedy leftmost choice attains.
"""

from __future__ import annotations

import math

import numpy as np

# Counts are kept as float64 scaled per level; the largest must stay far from overflow.
_MAX_LOG_COUNT = 690.0


def _log_binomial(n: int, k: int) -> float:
    return math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1) if 0 <= k <= n else 0.0


def greedy_thresholds(closed: np.ndarray, count: int, min_gap: int) -> np.ndarray:
    """``(count + 1, T + 1)`` int64: entry ``[v, lo]`` is the ``v``-th greedy closed pick at or
    after frame ``lo`` (picks ``>= min_gap`` apart), ``T`` where there is none; row 0 is unused.

    ``g(lo, hi) >= v`` exactly when ``thresholds[v, lo] <= hi``.
    """
    length = len(closed)
    frames = np.arange(length, dtype=np.int64)
    following = np.full(length + 1, length, dtype=np.int64)  # next closed frame >= t
    following[:length] = np.minimum.accumulate(np.where(closed, frames, length)[::-1])[::-1]
    out = np.full((count + 1, length + 1), length, dtype=np.int64)
    pick = following.copy()
    for v in range(1, count + 1):
        out[v] = pick
        pick = following[np.minimum(pick + min_gap, length)]
    return out


class SpacedDraw:
    """``c`` closed + ``u`` uniform frames of one trajectory, pairwise ``>= min_gap`` apart.

    See the module docstring for the distribution. Building costs ``O(u c T)`` vectorised work
    and keeps ``O(u c T)`` counts (:attr:`nbytes`); a draw costs ``O((u + c) T)``.

    Args:
        closed_mask: ``(T,)`` bool, ``True`` on closed-gripper frames.
        closed: Closed picks ``c >= 0``.
        uniform: Uniform picks ``u >= 0``.
        min_gap: Minimum distance ``s >= 1`` between any two picks.

    Attributes:
        feasible: Whether any placement exists (else :meth:`draw` raises).
    """

    def __init__(self, closed_mask: np.ndarray, closed: int, uniform: int, min_gap: int) -> None:
        mask = np.asarray(closed_mask, dtype=bool)
        if mask.ndim != 1 or min(closed, uniform) < 0 or min_gap < 1:
            raise ValueError(
                f"SpacedDraw: expected a (T,) mask, counts >= 0 and min_gap >= 1, got shape "
                f"{mask.shape}, closed={closed}, uniform={uniform}, min_gap={min_gap}"
            )
        length = len(mask)
        if max(_log_binomial(length, closed), _log_binomial(length, uniform)) > _MAX_LOG_COUNT:
            raise ValueError(
                f"SpacedDraw: {closed} + {uniform} samples of one {length}-frame trajectory are "
                "too many to count exactly; lower the batch size per task"
            )
        self.mask, self.closed, self.uniform, self.min_gap = mask, closed, uniform, min_gap
        self.thresholds = greedy_thresholds(mask, closed, min_gap)
        self._bounds_all = self._bounds()
        self._levels = self._count_uniform()
        self.feasible = bool(self._levels[uniform][0, closed] > 0)

    @property
    def nbytes(self) -> int:
        """Memory held by the counts (what keeping this object costs)."""
        return sum(a.nbytes for a in (self.thresholds, self._bounds_all, *self._levels))

    def _bounds(self) -> np.ndarray:
        """``(c + 2, T)`` int64: column ``lo`` holds, for ``v = 0..c``, the first uniform pick
        ``p`` from which the gap ``[lo, p - s]`` holds ``v`` closed picks, then ``T``; a pick in
        ``[b_v, b_{v+1})`` leaves ``v`` closed picks in the gap before it (``c``: at least ``c``)."""
        length, s = len(self.mask), self.min_gap
        lo = np.arange(length)
        rows = [
            lo,
            *(
                np.clip(self.thresholds[v, :length] + s, lo, length)
                for v in range(1, self.closed + 1)
            ),
        ]
        return np.stack([*rows, np.full(length, length)])

    def _count_uniform(self) -> list[np.ndarray]:
        """Level ``k``: ``(T + s + 1, c + 1)``, entry ``[lo, h]`` proportional to the number of
        placements of ``k`` more uniform picks at frames ``>= lo`` whose gaps from ``lo`` on hold
        ``>= h`` closed picks (each level scaled by its own maximum)."""
        length, s, c = len(self.mask), self.min_gap, self.closed
        size = length + s + 1
        level = np.ones((size, c + 1))
        # No uniform pick left: the last gap [lo, T - 1] alone must hold h closed picks.
        tail = np.minimum(np.arange(size), length)
        level[:, 1:] = (self.thresholds[1:, tail] <= length - 1).T
        levels = [level]
        still_needed = [np.maximum(0, np.arange(c + 1) - v) for v in range(c + 1)]
        for _ in range(self.uniform):
            # suffix[x, h] = sum over first picks p >= x of levels[-1][p + s, h], x in [0, T].
            suffix = np.zeros((length + 1, c + 1))
            suffix[:length] = np.cumsum(levels[-1][s : length + s][::-1], axis=0)[::-1]
            level = np.zeros((size, c + 1))
            for v in range(c + 1):
                # First picks in [b_v, b_{v+1}) bank v closed picks and need h - v more.
                ranged = suffix[self._bounds_all[v]] - suffix[self._bounds_all[v + 1]]
                level[:length] += ranged[:, still_needed[v]]
            peak = level.max()
            levels.append(level / peak if peak > 0 else level)
        return levels

    def draw(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``(closed frames (c,), uniform frames (u,))``, each sorted int64."""
        if not self.feasible:
            raise ValueError("SpacedDraw: no placement exists for this trajectory")
        length, s = len(self.mask), self.min_gap
        lo, need = 0, self.closed
        uniform: list[int] = []
        for k in range(self.uniform, 0, -1):
            picks = np.arange(lo, length)
            gained = (picks[None, :] >= self._bounds_all[1:-1, lo, None]).sum(axis=0)
            weights = self._levels[k - 1][picks + s, np.maximum(0, need - gained)]
            i = _pick(rng, weights)
            uniform.append(int(picks[i]))
            need, lo = max(0, need - int(gained[i])), int(picks[i]) + s
        allowed = self.mask.copy()
        for p in uniform:
            allowed[max(0, p - s + 1) : p + s] = False
        return _spaced_subset(rng, allowed, self.closed, s), np.array(uniform, dtype=np.int64)


def _pick(rng: np.random.Generator, weights: np.ndarray) -> int:
    """An index drawn with probability proportional to ``weights`` (non-negative, not all 0)."""
    cumulative = np.cumsum(weights)
    i = int(np.searchsorted(cumulative, rng.random() * cumulative[-1], side="right"))
    # The product can round up to the total: that draw belongs to the last positive weight.
    return i if i < len(weights) else int(np.flatnonzero(weights)[-1])


def _spaced_subset(
    rng: np.random.Generator, allowed: np.ndarray, count: int, gap: int
) -> np.ndarray:
    """A uniform ``count``-subset of the ``allowed`` frames, pairwise ``>= gap`` apart (sorted).

    Column ``a`` of the table counts (scaled) the placements of ``a`` picks at frames ``>= t``:
    ``N[t, a] = sum_{t' >= t} allowed[t'] N[t' + gap, a - 1]``; the picks are then drawn in order.
    """
    length = len(allowed)
    table = np.zeros((length + gap + 1, count + 1))
    table[:, 0] = 1.0
    for a in range(1, count + 1):
        terms = allowed * table[gap : length + gap, a - 1]
        column = np.cumsum(terms[::-1])[::-1]
        peak = column.max(initial=0.0)
        table[:length, a] = column / peak if peak > 0 else column
    if count and table[0, count] <= 0:
        raise ValueError(f"no {count} allowed frames pairwise >= {gap} apart")
    out, t = [], 0
    for a in range(count, 0, -1):
        weights = allowed[t:] * table[t + gap : length + gap, a - 1]
        i = _pick(rng, weights)
        out.append(t + i)
        t += i + gap
    return np.array(out, dtype=np.int64)


__all__ = ["SpacedDraw", "greedy_thresholds"]
