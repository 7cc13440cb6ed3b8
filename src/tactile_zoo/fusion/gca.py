"""Gated cross-attention (GCA) fusion: tactile tokens query the visual tokens.

The tactile tokens are first projected to the policy width (as in Concat), then updated by one
multi-head cross-attention layer in which they are the queries and the visual tokens are the keys
and values, with a pre-LayerNorm on the query stream and Flamingo's tanh gate::

    x = proj(tactile)                                   (B, Nt, D)
    x = x + tanh(alpha) * MHA(q=LN(x), k=visual, v=visual)
    out = [visual + e_visual, x_sensor_0 + e_0, x_sensor_1 + e_1, ...]

``alpha`` is a learned scalar initialised to 0, so GCA is exactly Concat at initialisation. No
proprioceptive input is used (paper Section III-D). The keys carry no positional embedding (a
fusion is not given the visual tokens' positions), so the attention picks visual tokens by
content only, not by place or camera; docs/fusion/gca.md says what that means and what a
switch would need. Set ``record_attention = True`` to keep the
attention weights of the last forward in :attr:`GCAFusion.last_attention`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ..registry import register_fusion
from ..validation import check_positive_int
from .base import FusionBase, TokenJoiner


@dataclass
class GCAConfig:
    """Arguments of :class:`GCAFusion`.

    Attributes:
        dim: Policy token width ``D`` (set by :func:`tactile_zoo.build`); must be divisible by
            ``num_heads``.
        tactile_dim: Tactile token width ``Dt`` (set by :func:`tactile_zoo.build`).
        num_tactile_sensors: Number of sensors whose tokens are concatenated (set by ``build``).
        num_heads: Attention heads of the cross-attention layer.
        dropout: Dropout on the attention weights during training.
    """

    dim: int = 512
    tactile_dim: int = 512
    num_tactile_sensors: int = 2
    num_heads: int = 8
    dropout: float = 0.0

    def __post_init__(self) -> None:
        check_positive_int(self.num_heads, "GCAConfig.num_heads")
        if isinstance(self.dim, int) and self.dim > 0 and self.dim % self.num_heads:
            raise ValueError(
                f"GCAConfig: dim ({self.dim}) must be divisible by num_heads ({self.num_heads})"
            )
        if not 0.0 <= float(self.dropout) < 1.0:
            raise ValueError(f"GCAConfig.dropout must be in [0, 1), got {self.dropout!r}")


class GCAFusion(FusionBase):
    """Tactile-queries-visual cross-attention added through a ``tanh(alpha)`` gate, then Concat.

    ``forward(visual: (B, Nv, dim), tactile: (B, Nt, tactile_dim), gripper_closed: (B,))
    -> (B, Nv + Nt, dim)``; ``gripper_closed`` is accepted for the common contract and unused.
    All sensors' tactile tokens attend jointly (one query set of ``Nt`` tokens).

    Attributes:
        record_attention: When ``True``, each forward stores the per-head attention weights in
            :attr:`last_attention`, ``(B, num_heads, Nt, Nv)``; rows sum to 1 in eval mode (in
            training mode with ``dropout > 0`` they are the dropped-out weights). Off by default
            because asking for the weights disables PyTorch's fused attention kernel.
        last_attention: Weights of the last recorded forward, or ``None``.
    """

    uses_gripper_state = False

    def __init__(self, config: GCAConfig | None = None) -> None:
        config = config or GCAConfig()
        super().__init__(config.dim, config.tactile_dim, config.num_tactile_sensors)
        self.config = config
        self.proj = self.tactile_projection()
        self.norm = nn.LayerNorm(config.dim)
        self.attn = nn.MultiheadAttention(
            config.dim, config.num_heads, dropout=config.dropout, batch_first=True
        )
        # Flamingo's gate: tanh(0) = 0 makes the layer the identity on the tactile tokens at start.
        self.gate = nn.Parameter(torch.zeros(()))
        self.joiner = TokenJoiner(config.dim, config.num_tactile_sensors)
        self.record_attention = False
        self.last_attention: torch.Tensor | None = None

    def cross_attend(
        self, tactile: torch.Tensor, visual: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The ungated update ``MHA(LN(tactile), visual, visual)``: ``(B, Nt, dim)``.

        Also returns the per-head weights ``(B, num_heads, Nt, Nv)`` when
        :attr:`record_attention` is set, else ``None``.
        """
        return self.attn(
            self.norm(tactile),
            visual,
            visual,
            need_weights=self.record_attention,
            average_attn_weights=False,
        )

    def forward(
        self, visual: torch.Tensor, tactile: torch.Tensor, gripper_closed: torch.Tensor
    ) -> torch.Tensor:
        self.check_inputs(visual, tactile, gripper_closed)
        x = self.proj(tactile)
        update, weights = self.cross_attend(x, visual)
        self.last_attention = weights.detach() if weights is not None else None
        return self.joiner(visual, x + torch.tanh(self.gate) * update)


@register_fusion("gca", licence="MIT")
def gca(**kwargs: int | float) -> GCAFusion:
    """GCA: tactile tokens cross-attend to visual tokens through a tanh(alpha) gate, then Concat."""
    return GCAFusion(GCAConfig(**kwargs))  # type: ignore[arg-type]
