"""Concat fusion: tactile tokens join the visual token sequence.

The tactile tokens of every sensor are projected to the visual width (a linear map per token,
i.e. a 1x1 / 1-D convolution; identity when the widths already agree), each source gets a learned
modality embedding so the policy can tell the cameras' tokens from each sensor's, and the result
is ``[visual, tactile_sensor_0, tactile_sensor_1, ...]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..registry import register_fusion
from .base import FusionBase, TokenJoiner


@dataclass
class ConcatConfig:
    """Arguments of :class:`ConcatFusion` (all set by :func:`tactile_zoo.build`).

    Attributes:
        dim: Policy token width ``D`` (ACT's ``dim_model``); tactile tokens are projected to it.
        tactile_dim: Width ``Dt`` of the tactile encoder's tokens.
        num_tactile_sensors: Sensors whose tokens are joined (one modality embedding each).
    """

    dim: int = 512
    tactile_dim: int = 512
    num_tactile_sensors: int = 2


class ConcatFusion(FusionBase):
    """Project tactile tokens to ``dim`` and append them to the visual tokens.

    ``forward(visual: (B, Nv, dim), tactile: (B, Nt, tactile_dim), gripper_closed: (B,))
    -> (B, Nv + Nt, dim)``; ``gripper_closed`` is accepted for the common contract and unused.
    """

    def __init__(self, config: ConcatConfig | None = None) -> None:
        config = config or ConcatConfig()
        super().__init__(config.dim, config.tactile_dim, config.num_tactile_sensors)
        self.config = config
        self.proj = self.tactile_projection()
        self.joiner = TokenJoiner(config.dim, config.num_tactile_sensors)

    def forward(
        self, visual: torch.Tensor, tactile: torch.Tensor, gripper_closed: torch.Tensor
    ) -> torch.Tensor:
        self.check_inputs(visual, tactile, gripper_closed)
        return self.joiner(visual, self.proj(tactile))


@register_fusion("concat", licence="MIT")
def concat(**kwargs: int) -> ConcatFusion:
    """Concat: tactile tokens projected to the visual width and appended (paper III-D)."""
    return ConcatFusion(ConcatConfig(**kwargs))
