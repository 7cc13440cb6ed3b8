"""CLIP-R and CLIP-T fusion (paper Section III-D): a frozen, contrastively pretrained tactile
projection, then Concat joining.

The projection (a per-token linear map, a 1x1 convolution over the token grid) is trained by
the ``clip_r`` / ``clip_t`` training tasks (:mod:`tactile_zoo.training.clip`), which export this
fusion; in the policy its projection is frozen and the fusion asks the observation encoder to
keep the tactile encoder frozen too (``freezes_tactile_encoder``). CLIP-R and CLIP-T differ only
in how their pretraining batches are sampled.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torch import nn

from ..registry import register_fusion
from .base import FusionBase, TokenJoiner

logger = logging.getLogger(__name__)


@dataclass
class CLIPFusionConfig:
    """Arguments of :class:`CLIPFusion` (all set by :func:`tactile_zoo.build`).

    Attributes:
        dim: Policy token width ``D`` the projection maps to (ACT's ``dim_model``).
        tactile_dim: Width ``Dt`` of the tactile encoder's tokens.
        num_tactile_sensors: Sensors whose tokens are joined (one modality embedding each).
    """

    dim: int = 512
    tactile_dim: int = 512
    num_tactile_sensors: int = 2


class CLIPFusion(FusionBase):
    """Frozen contrastively trained 1x1 projection of the tactile tokens, then Concat joining.

    ``forward(visual: (B, Nv, dim), tactile: (B, Nt, tactile_dim), gripper_closed: (B,))
    -> (B, Nv + Nt, dim)``; ``gripper_closed`` is accepted for the common contract and unused.
    The projection is a per-token linear map (a 1x1 convolution over the token grid), present even
    when ``tactile_dim == dim`` because pretraining learns it. Its parameters have
    ``requires_grad=False``; the modality embeddings of the joiner stay trainable.

    Load pretrained weights with ``create_fusion("clip_r", ..., checkpoint=out / "fusion")``;
    ``pretrained_steps`` (a buffer saved with the weights) records how many contrastive steps the
    projection saw, and a forward with an untrained projection logs a warning once.
    """

    uses_gripper_state = False
    pretrained_steps: torch.Tensor  # () int64 buffer
    # Read by ObservationEncoder: the paper freezes the tactile encoder + projection after CLIP.
    freezes_tactile_encoder = True

    def __init__(self, config: CLIPFusionConfig | None = None) -> None:
        config = config or CLIPFusionConfig()
        super().__init__(config.dim, config.tactile_dim, config.num_tactile_sensors)
        self.config = config
        self.proj = nn.Linear(config.tactile_dim, config.dim)
        self.proj.requires_grad_(False)
        self.joiner = TokenJoiner(config.dim, config.num_tactile_sensors)
        self.register_buffer("pretrained_steps", torch.zeros((), dtype=torch.int64))
        self._warned_untrained = False

    def forward(
        self, visual: torch.Tensor, tactile: torch.Tensor, gripper_closed: torch.Tensor
    ) -> torch.Tensor:
        self.check_inputs(visual, tactile, gripper_closed)
        if not self._warned_untrained:
            self._warned_untrained = True
            if int(self.pretrained_steps) == 0:
                logger.warning(
                    "%s: the tactile projection was never contrastively pretrained; load one with "
                    "create_fusion(..., checkpoint=<pretrain output>/fusion)",
                    type(self).__name__,
                )
        return self.joiner(visual, self.proj(tactile))


@register_fusion("clip_r", licence="MIT")
def clip_r(**kwargs: int) -> CLIPFusion:
    """CLIP-R: frozen contrastive 1x1 projection (random cross-trajectory batches), then Concat."""
    return CLIPFusion(CLIPFusionConfig(**kwargs))


@register_fusion("clip_t", licence="MIT")
def clip_t(**kwargs: int) -> CLIPFusion:
    """CLIP-T: frozen contrastive 1x1 projection (time-aware one-trajectory batches), then Concat."""
    return CLIPFusion(CLIPFusionConfig(**kwargs))


__all__ = ["CLIPFusion", "CLIPFusionConfig"]
