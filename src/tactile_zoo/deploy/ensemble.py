"""How predicted chunks become actions, shared by the PyTorch and the exported policy: the
execution rule (:class:`ChunkExecution`, its :meth:`~ChunkExecution.change`) and temporal
ensembling in numpy (:class:`tactile_zoo.act.TemporalEnsembler`'s online rule and operation
order, float32), so exported and PyTorch policies execute the same chunks alike."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

#: The ensembling coefficient ``set_execution(ensemble=True)`` turns on when none is set: the
#: paper's 0.01, ``ACTConfig.temporal_ensemble_coeff``'s default (tests/deploy keeps the two
#: equal; this module imports no torch, act/ does).
DEFAULT_ENSEMBLE_COEFF = 0.01


def check_weights(coeff: float, chunk_size: int) -> None:
    """Refuse ensembling weights whose sum overflows float32: ``sum_i exp(-coeff * i)`` over
    ``i < chunk_size``, a coefficient far below 0 over a long chunk (decided in float64
    arithmetic, so it needs no tensor: the policy may be built on the meta device).

    Raises:
        ValueError: naming the coefficient, the chunk size and the bound.
    """
    largest = max(0.0, -coeff * (chunk_size - 1))  # log of the largest weight
    if not largest + math.log(chunk_size) < math.log(float(np.finfo(np.float32).max)):
        raise ValueError(
            f"TemporalEnsembler: coeff {coeff} over chunk_size {chunk_size} gives weights beyond "
            f"float32 (exp({largest:.3g})); keep -coeff * (chunk_size - 1) below about 80"
        )


class ChunkExecution:
    """One action per control step from predicted chunks: a chunk every ``n_action_steps``
    steps, its first ``n_action_steps`` actions in turn; or, with ``coeff`` set, a chunk every
    step folded into ``ensembler_class(coeff, chunk_size)`` (the torch or the numpy
    :class:`TemporalEnsembler`). Arrays are the caller's kind (torch tensors or numpy arrays,
    ``(B, k, A)`` chunks, ``(B, A)`` actions); a queued action is a view of its chunk, which is
    never written again."""

    def __init__(
        self,
        coeff: float | None,
        n_action_steps: int,
        chunk_size: int,
        ensembler_class: Callable[[float, int], Any],
    ) -> None:
        self.chunk_size = chunk_size
        self._ensembler_class = ensembler_class
        self.configure(coeff, n_action_steps)

    def configure(self, coeff: float | None, n_action_steps: int) -> None:
        """New settings (checked by the caller); starts a new episode. The ensembler is built
        first, so one that refuses its weights leaves the settings as they were."""
        ensembler = self._ensembler_class(coeff, self.chunk_size) if coeff is not None else None
        self.n_action_steps, self.ensembler = n_action_steps, ensembler
        self.reset()

    def change(
        self,
        *,
        n_action_steps: int | None = None,
        ensemble: bool | float | None = None,
    ) -> tuple[float | None, int]:
        """``set_execution``'s rule, of the PyTorch and the exported policy alike; returns the
        new ``(coeff, n_action_steps)`` and starts a new episode. ``None`` keeps a setting.
        ``n_action_steps`` other than 1 turns ensembling off unless ``ensemble`` is given;
        ``ensemble=True`` keeps the current coefficient (:data:`DEFAULT_ENSEMBLE_COEFF` when
        there is none) and, without ``n_action_steps``, one action per forward; a number turns
        it on with that coefficient (the paper's 0.1 for insertion, 0.01 elsewhere).

        A negative coefficient weighs the newest predictions most (``w_i = exp(-coeff * i)``,
        ``i = 0`` the oldest), for a policy that must react within a chunk.

        Raises:
            ValueError: a coefficient that is not a finite number, ``n_action_steps`` outside
                ``[1, chunk_size]``, ensembling with ``n_action_steps > 1``, or weights beyond
                float32 (:func:`check_weights`); the settings are then unchanged.
        """
        coeff, steps = self.coeff, self.n_action_steps
        if not isinstance(ensemble, bool) and ensemble is not None:
            if not math.isfinite(float(ensemble)):
                raise ValueError(
                    f"the ensembling coefficient must be a finite number, got {ensemble}"
                )
            coeff, steps = float(ensemble), 1 if n_action_steps is None else int(n_action_steps)
        else:
            if ensemble is False or (ensemble is None and n_action_steps not in (None, 1)):
                coeff = None
            elif ensemble is True and coeff is None:
                coeff = DEFAULT_ENSEMBLE_COEFF
            steps = steps if n_action_steps is None else int(n_action_steps)
            if ensemble is True and n_action_steps is None:
                steps = 1
        if not 1 <= steps <= self.chunk_size:
            raise ValueError(f"n_action_steps must be in [1, {self.chunk_size}], got {steps}")
        if coeff is not None and steps != 1:
            raise ValueError(
                "temporal ensembling runs a forward at every control step, so n_action_steps "
                f"must be 1 (got {steps}); pass ensemble=False to execute chunks from a queue"
            )
        self.configure(coeff, steps)
        return coeff, steps

    @property
    def coeff(self) -> float | None:
        """The ensembling coefficient, ``None`` when chunks are queued."""
        return float(self.ensembler.coeff) if self.ensembler is not None else None

    def reset(self) -> None:
        """Episode start: forget the pending predictions and the queue."""
        if self.ensembler is not None:
            self.ensembler.reset()
        self._queue: Any = None
        self._index = 0

    def step(self, predict: Callable[[], Any]) -> Any:
        """This step's ``(B, A)`` action; ``predict()`` (a ``(B, k, A)`` chunk) is called only
        on the steps that need a forward."""
        if self.ensembler is not None:
            return self.ensembler.update(predict())
        if self._queue is None or self._index >= self._queue.shape[1]:
            self._queue = predict()[:, : self.n_action_steps]
            self._index = 0
        action = self._queue[:, self._index]
        self._index += 1
        return action


class TemporalEnsembler:
    """``update(chunk (B, k, A)) -> (B, A)``; :meth:`reset` at every episode start.

    Weights ``w_i = exp(-coeff * i)`` (``i = 0`` the oldest prediction); with ``W = cumsum(w)``
    and ``c`` predictions already in an entry: ``avg <- (avg * W[c - 1] + a * w[c]) / W[c]``.
    """

    def __init__(self, coeff: float, chunk_size: int) -> None:
        if chunk_size < 1:
            raise ValueError(f"TemporalEnsembler: chunk_size must be >= 1, got {chunk_size}")
        k = self.chunk_size = int(chunk_size)
        self.coeff = float(coeff)
        check_weights(self.coeff, k)
        self.weights = np.exp(np.float32(-self.coeff) * np.arange(k, dtype=np.float32))
        self.weights_cumsum = np.cumsum(self.weights, dtype=np.float32)
        n = np.arange(k)[:, None]
        j = np.arange(max(k - 1, 0))[None, :]
        count = np.maximum(np.minimum(n, k - 1 - j), 1)
        self._prev_total = self.weights_cumsum[count - 1][..., None]
        self._new_weight = self.weights[count][..., None]
        self._new_total = self.weights_cumsum[count][..., None]
        self._avg: np.ndarray | None = None
        self._steps = 0

    @property
    def steps(self) -> int:
        return self._steps

    def reset(self) -> None:
        self._steps = 0
        self._avg = None

    def update(self, chunk: np.ndarray) -> np.ndarray:
        k = self.chunk_size
        if chunk.ndim != 3 or chunk.shape[1] != k:
            raise ValueError(
                f"TemporalEnsembler.update: expected a chunk of shape (B, {k}, A), got "
                f"{chunk.shape}"
            )
        chunk = chunk.astype(np.float32, copy=False)
        if self._avg is None or self._steps == 0:
            self._avg = chunk.copy()
        else:
            if self._avg.shape != chunk.shape:
                raise ValueError(
                    f"TemporalEnsembler.update: the chunk shape changed mid-episode from "
                    f"{self._avg.shape} to {chunk.shape}; call reset() first"
                )
            row = min(self._steps, k - 1)
            out = np.empty_like(self._avg)
            pending = self._avg[:, 1:] * self._prev_total[row]
            pending += chunk[:, :-1] * self._new_weight[row]
            out[:, : k - 1] = pending / self._new_total[row]
            out[:, k - 1] = chunk[:, -1]
            self._avg = out
        self._steps += 1
        return self._avg[:, 0].copy()
