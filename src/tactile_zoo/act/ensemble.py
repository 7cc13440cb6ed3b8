"""Temporal ensembling of overlapping action chunks (ACT, Algorithm 2), LeRobot's online rule.

A chunk predicted at step ``u`` holds actions for steps ``u .. u + k - 1``. The action executed
at step ``t`` is the normalised weighted mean of every prediction made for ``t``, with weights
``w_i = exp(-coeff * i)`` where ``i = 0`` is the *oldest* prediction: ``coeff > 0`` weighs old
predictions most, ``coeff = 0`` is a plain mean, ``coeff < 0`` favours new ones.

Online form (LeRobot's ``ACTTemporalEnsembler``; equal to the original's offline average): with
``W = cumsum(w)`` and ``c`` the number of predictions already averaged into an entry,
``avg <- (avg * W[c - 1] + a * w[c]) / W[c]``.
"""

from __future__ import annotations

from typing import Any

import torch

from ..deploy.ensemble import check_weights
from ..validation import check_float, check_positive_int, check_tensor


class TemporalEnsembler:
    """Online temporal ensembling over action chunks of length ``chunk_size``.

    ``update(chunk: (B, k, A)) -> (B, A)`` returns the action for the current step; call
    :meth:`reset` at every episode start.

    The running averages live in two preallocated ``(B, k, A)`` buffers used in turn (no
    per-step reallocation or shifting copies). The number of predictions behind each pending
    entry is a function of the step count alone (entry ``j`` at update ``n >= 1`` has
    ``min(n, k - 1 - j)``), so the factors ``W[c - 1]``, ``w[c]`` and ``W[c]`` are precomputed
    per step ``n < k`` as ``(k, k - 1, 1)`` tables; from step ``k - 1`` on they are constant.

    Args:
        coeff: Ensembling coefficient ``m`` (0.01 in the study; 0.1 for USB-C insertion).
        chunk_size: ``k``, the length of every chunk passed to :meth:`update`.
    """

    def __init__(self, coeff: float, chunk_size: int) -> None:
        check_positive_int(chunk_size, "TemporalEnsembler: chunk_size")
        self.coeff = float(coeff)
        self.chunk_size = chunk_size
        k = chunk_size
        check_weights(self.coeff, k)
        # float32 as in LeRobot (arange is int64; -coeff * int64 promotes to the default float).
        self.weights = torch.exp(-self.coeff * torch.arange(k)).float()
        self.weights_cumsum = torch.cumsum(self.weights, dim=0)
        # count[n, j]: predictions already averaged into pending entry j before update n.
        n = torch.arange(k)[:, None]
        j = torch.arange(max(k - 1, 0))[None, :]
        count = torch.minimum(n, k - 1 - j).clamp_min(1)
        self._prev_total = self.weights_cumsum[count - 1][..., None]  # W[c - 1]
        self._new_weight = self.weights[count][..., None]  # w[c]
        self._new_total = self.weights_cumsum[count][..., None]  # W[c]
        self._buffers: tuple[torch.Tensor, torch.Tensor] | None = None
        self._tables: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        self._scratch: torch.Tensor | None = None
        self._current = 0
        self._steps = 0

    @property
    def steps(self) -> int:
        """Updates since the last :meth:`reset`."""
        return self._steps

    def reset(self) -> None:
        """Forget all pending predictions (episode start); buffers are kept for reuse."""
        self._steps = 0

    def _allocate(self, chunk: torch.Tensor) -> None:
        b, k, a = chunk.shape
        buffers = self._buffers
        if (
            buffers is not None
            and buffers[0].shape == (b, k, a)
            and buffers[0].dtype == chunk.dtype
            and buffers[0].device == chunk.device
        ):
            return
        # Ordinary tensors even when the first call happens under torch.inference_mode, so the
        # ensembler keeps working if the caller later leaves inference mode.
        with torch.inference_mode(False):
            opts: dict[str, Any] = {"dtype": chunk.dtype, "device": chunk.device}
            self._buffers = (torch.empty(b, k, a, **opts), torch.empty(b, k, a, **opts))
            self._scratch = torch.empty(b, max(k - 1, 0), a, **opts)
            self._tables = (
                self._prev_total.to(**opts),
                self._new_weight.to(**opts),
                self._new_total.to(**opts),
            )

    def update(self, chunk: torch.Tensor) -> torch.Tensor:
        """Fold in the chunk predicted at this step and return this step's action.

        Args:
            chunk: ``(B, chunk_size, A)`` floating-point actions for steps ``t .. t + k - 1``.

        Returns:
            ``(B, A)`` ensembled action for step ``t`` (a new tensor the caller may keep).

        Raises:
            TypeError: ``chunk`` is not a floating-point tensor.
            ValueError: wrong shape, or the batch size / action size changed mid-episode.
        """
        check_tensor(chunk, "TemporalEnsembler.update chunk")
        check_float(chunk, "TemporalEnsembler.update chunk")
        k = self.chunk_size
        if chunk.dim() != 3 or chunk.shape[1] != k:
            raise ValueError(
                f"TemporalEnsembler.update: expected a chunk of shape (B, {k}, A), got "
                f"{tuple(chunk.shape)}"
            )
        if self._steps == 0:
            self._allocate(chunk)
            assert self._buffers is not None
            out = self._buffers[self._current]
            out.copy_(chunk)
        else:
            assert self._buffers is not None and self._tables is not None
            assert self._scratch is not None
            if self._buffers[0].shape != chunk.shape:
                raise ValueError(
                    "TemporalEnsembler.update: the chunk shape changed mid-episode from "
                    f"{tuple(self._buffers[0].shape)} to {tuple(chunk.shape)}; call reset() first"
                )
            old = self._buffers[self._current]
            self._current ^= 1
            out = self._buffers[self._current]
            row = min(self._steps, k - 1)
            prev_total, new_weight, new_total = (t[row] for t in self._tables)
            pending = out[:, : k - 1]
            # Same operation order as LeRobot: scale back to a sum, add, renormalise.
            torch.mul(old[:, 1:], prev_total, out=pending)
            torch.mul(chunk[:, :-1], new_weight, out=self._scratch)
            pending.add_(self._scratch)
            pending.div_(new_total)
            out[:, k - 1].copy_(chunk[:, -1])
        self._steps += 1
        return out[:, 0].clone()
