"""Transformer building blocks of the ACT policy (DETR / ACT layout).

Positional embeddings are added to queries and keys, never to values. Layers are post-norm by
default (``config.pre_norm`` switches to pre-norm); parameter names and initialisation follow
``nn.TransformerEncoderLayer`` / ACT, so parameter counts match the original.

Dropout on the CPU draws its masks from 16-bit slices of 64-bit random words
(:func:`cpu_dropout`): torch's CPU ``bernoulli_`` draws one 32-bit number per element in a serial
loop, which made the dropout masks 13% of an ACT training step. The keep probability is
``1 - p`` rounded to a multiple of ``2**-16`` and the kept entries are scaled by its inverse, so
the output's expectation is the input, as with ``nn.Dropout``. On other devices the stock fused
kernels run.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from .config import ACTConfig


def cpu_dropout(x: torch.Tensor, p: float) -> torch.Tensor:
    """Inverted dropout of ``x`` (any shape) with drop probability ``p`` in ``[0, 1)``, its mask
    drawn from the default generator 16 bits per element (4 elements per 64-bit draw).

    ``p`` is rounded to ``round(p * 2**16) / 2**16`` (0.1 -> 0.1000061); kept entries are
    multiplied by ``1 / (1 - p_rounded)``.
    """
    if not 0.0 <= p < 1.0:
        raise ValueError(f"cpu_dropout: p must be in [0, 1), got {p}")
    dropped_codes = round(p * 65536)
    if dropped_codes == 0:
        return x
    n = x.numel()
    words = torch.empty((n + 3) // 4, dtype=torch.int64, device=x.device)
    words.random_(-(2**63), None)  # the full 64-bit range: every 16-bit slice is uniform
    keep = words.view(torch.int16)[:n].view(x.shape) >= dropped_codes - 32768
    return x.mul(keep).mul_(65536 / (65536 - dropped_codes))


class Dropout(nn.Dropout):
    """``nn.Dropout`` whose CPU masks come from :func:`cpu_dropout` (the same expectation,
    several times faster); elsewhere, and in eval mode, exactly ``nn.Dropout``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training and self.p > 0 and x.device.type == "cpu" and not self.inplace:
            return cpu_dropout(x, self.p)
        return super().forward(x)


class MultiHeadAttention(nn.Module):
    """Multi-head attention on batch-first tensors through ``F.scaled_dot_product_attention``.

    Parameters are laid out like ``nn.MultiheadAttention`` (``in_proj_weight (3D, D)``,
    ``in_proj_bias (3D,)``, ``out_proj``), so parameter counts and initialisation match ACT's.
    When the query and key inputs are the same tensor (self-attention, both ``x + pos``), their
    projections run as one matmul.

    ``forward(query (B, Nq, D), key (B, Nk, D), value (B, Nk, D), key_padding_mask (B, Nk) bool
    or None, True = ignore) -> (B, Nq, D)``.
    """

    def __init__(self, dim: int, n_heads: int, dropout: float) -> None:
        super().__init__()
        self.dim = dim
        self.n_heads = n_heads
        self.head_dim = dim // n_heads
        self.dropout = dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * dim, dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * dim))
        self.out_proj = nn.Linear(dim, dim)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.n_heads, self.head_dim).transpose(1, 2)

    def _project(
        self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        w, bias, d = self.in_proj_weight, self.in_proj_bias, self.dim
        if query is key:
            q, k = F.linear(query, w[: 2 * d], bias[: 2 * d]).chunk(2, dim=-1)
        else:
            q = F.linear(query, w[:d], bias[:d])
            k = F.linear(key, w[d : 2 * d], bias[d : 2 * d])
        v = F.linear(value, w[2 * d :], bias[2 * d :])
        return self._split(q), self._split(k), self._split(v)

    def _merge(self, x: torch.Tensor) -> torch.Tensor:
        b, _, n, _ = x.shape
        return self.out_proj(x.transpose(1, 2).reshape(b, n, self.dim))

    def forward(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor,
        key_padding_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        q, k, v = self._project(query, key, value)
        mask = None if key_padding_mask is None else ~key_padding_mask[:, None, None, :]
        if self.training and self.dropout > 0 and q.device.type == "cpu":
            # Attention dropout on the CPU runs torch's unfused math path anyway; spelled out
            # here so that its mask comes from the fast generator.
            scores = (q * self.head_dim**-0.5) @ k.transpose(-2, -1)
            if mask is not None:
                scores = scores.masked_fill(~mask, float("-inf"))
            probs = cpu_dropout(scores.softmax(dim=-1), self.dropout)
            return self._merge(probs.to(v.dtype) @ v)
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )
        return self._merge(out)

    def forward_with_weights(
        self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Explicit-softmax path for analysis: output ``(B, Nq, D)`` and attention probabilities
        ``(B, heads, Nq, Nk)``, no dropout."""
        q, k, v = self._project(query, key, value)
        scores = (q.float() @ k.float().transpose(-2, -1)) / math.sqrt(self.head_dim)
        probs = scores.softmax(dim=-1)
        return self._merge((probs @ v.float()).to(v.dtype)), probs


class _Layer(nn.Module):
    """What encoder and decoder layers share: self-attention, feed-forward, a LayerNorm and a
    dropout per sub-layer, and the residual rule. Modules are created in ACT's order, so the
    parameter order and the random initialisation match it."""

    def __init__(self, config: ACTConfig, *, cross_attention: bool = False) -> None:
        super().__init__()
        d, p = config.dim_model, config.dropout
        self.self_attn = MultiHeadAttention(d, config.n_heads, p)
        if cross_attention:
            self.cross_attn = MultiHeadAttention(d, config.n_heads, p)
        self.linear1 = nn.Linear(d, config.dim_feedforward)
        self.linear2 = nn.Linear(config.dim_feedforward, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        if cross_attention:
            self.norm3 = nn.LayerNorm(d)
        self.dropout = Dropout(p)
        self.dropout1 = Dropout(p)
        self.dropout2 = Dropout(p)
        if cross_attention:
            self.dropout3 = Dropout(p)
        self.activation = F.relu if config.feedforward_activation == "relu" else F.gelu
        self.pre_norm = config.pre_norm

    def _self_attend(
        self, x: torch.Tensor, pos: torch.Tensor, key_padding_mask: torch.Tensor | None
    ) -> torch.Tensor:
        qk = x + pos  # one tensor for query and key: their projections run as one matmul
        return self.self_attn(qk, qk, x, key_padding_mask)

    def _residual(
        self,
        x: torch.Tensor,
        norm: nn.Module,
        dropout: nn.Module,
        fn: Callable[[torch.Tensor], torch.Tensor],
    ) -> torch.Tensor:
        """``x + dropout(fn(norm(x)))`` (pre-norm) or ``norm(x + dropout(fn(x)))`` (post-norm)."""
        if self.pre_norm:
            return x + dropout(fn(norm(x)))
        return norm(x + dropout(fn(x)))

    def _feedforward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear2(self.dropout(self.activation(self.linear1(x))))


class EncoderLayer(_Layer):
    """Transformer encoder layer: self-attention, then feed-forward.

    ``forward(x (B, N, D), pos (1 or B, N, D), key_padding_mask (B, N) or None) -> (B, N, D)``.
    """

    def forward(
        self, x: torch.Tensor, pos: torch.Tensor, key_padding_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        x = self._residual(
            x, self.norm1, self.dropout1, lambda h: self._self_attend(h, pos, key_padding_mask)
        )
        return self._residual(x, self.norm2, self.dropout2, self._feedforward)


class TransformerEncoder(nn.Module):
    """A stack of :class:`EncoderLayer`; a final LayerNorm only with pre-norm (as in ACT)."""

    def __init__(self, config: ACTConfig, num_layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(config) for _ in range(num_layers))
        self.norm: nn.Module = nn.LayerNorm(config.dim_model) if config.pre_norm else nn.Identity()

    def forward(
        self, x: torch.Tensor, pos: torch.Tensor, key_padding_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x, pos, key_padding_mask)
        return self.norm(x)


class DecoderLayer(_Layer):
    """Transformer decoder layer: self-attention over the queries, cross-attention to the
    encoder output, feed-forward.

    ``forward(x (B, k, D), memory (B, N, D), (query_pos (1, k, D), memory_pos (1, N, D)),
    weights) -> (B, k, D)``; with a list as ``weights``, the cross-attention probabilities
    ``(B, heads, k, N)`` are appended to it.
    """

    def __init__(self, config: ACTConfig) -> None:
        super().__init__(config, cross_attention=True)

    def forward(
        self,
        x: torch.Tensor,
        memory: torch.Tensor,
        pos: tuple[torch.Tensor, torch.Tensor],
        weights: list[torch.Tensor] | None = None,
    ) -> torch.Tensor:
        query_pos, memory_pos = pos

        def cross_attend(h: torch.Tensor) -> torch.Tensor:
            query, key = h + query_pos, memory + memory_pos
            if weights is None:
                return self.cross_attn(query, key, memory)
            out, w = self.cross_attn.forward_with_weights(query, key, memory)
            weights.append(w)
            return out

        x = self._residual(
            x, self.norm1, self.dropout1, lambda h: self._self_attend(h, query_pos, None)
        )
        x = self._residual(x, self.norm2, self.dropout2, cross_attend)
        return self._residual(x, self.norm3, self.dropout3, self._feedforward)


class TransformerDecoder(nn.Module):
    """A stack of :class:`DecoderLayer` followed by a LayerNorm (always, as in ACT)."""

    def __init__(self, config: ACTConfig) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(config) for _ in range(config.n_decoder_layers))
        self.norm = nn.LayerNorm(config.dim_model)

    def forward(
        self,
        x: torch.Tensor,
        memory: torch.Tensor,
        query_pos: torch.Tensor,
        memory_pos: torch.Tensor,
        *,
        need_weights: bool = False,
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        weights: list[torch.Tensor] = []
        for layer in self.layers:
            x = layer(x, memory, (query_pos, memory_pos), weights if need_weights else None)
        return self.norm(x), weights
