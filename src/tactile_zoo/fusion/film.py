"""FiLM fusion: the binary gripper state modulates the tactile tokens before they join the sequence.

A two-layer GELU MLP maps the gripper state ``g in {0, 1}`` to per-channel ``(gamma, beta)`` and
every tactile token of every sensor becomes ``(1 + gamma) * x + beta`` (paper Section III-D:
an explicit contact prior, since DIGIT deformation mostly happens while the gripper is closed).
The last MLP layer starts at zero, so at initialisation ``gamma = beta = 0`` and FiLM is exactly
the Concat path. The modulation acts on the encoder's channels (``tactile_dim``), before the
projection to the policy width, i.e. on the tactile representation itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import torch
from torch import nn

from ..registry import register_fusion
from ..validation import check_positive_int
from .base import FusionBase, TokenJoiner


@dataclass
class FiLMConfig:
    """Arguments of :class:`FiLMFusion`.

    Attributes:
        dim: Policy token width ``D`` (set by :func:`tactile_zoo.build`).
        tactile_dim: Tactile token width ``Dt`` (set by :func:`tactile_zoo.build`).
        num_tactile_sensors: Number of sensors whose tokens are concatenated (set by ``build``).
        hidden_dim: Width of the MLP's hidden layer.
    """

    dim: int = 512
    tactile_dim: int = 512
    num_tactile_sensors: int = 2
    hidden_dim: int = 128

    def __post_init__(self) -> None:
        check_positive_int(self.hidden_dim, "FiLMConfig.hidden_dim")


class FiLMFusion(FusionBase):
    """Gripper-conditioned feature-wise affine modulation of the tactile tokens, then Concat.

    ``forward(visual: (B, Nv, dim), tactile: (B, Nt, tactile_dim), gripper_closed: (B,) bool)
    -> (B, Nv + Nt, dim)``. The same ``(gamma, beta)`` (one value per tactile channel) applies to
    every tactile token of a sample, all sensors included.
    """

    uses_gripper_state = True

    def __init__(self, config: FiLMConfig | None = None) -> None:
        config = config or FiLMConfig()
        super().__init__(config.dim, config.tactile_dim, config.num_tactile_sensors)
        self.config = config
        self.film = nn.Sequential(
            nn.Linear(1, config.hidden_dim),
            nn.GELU(),
            nn.Linear(config.hidden_dim, 2 * config.tactile_dim),
        )
        # Zero last layer: gamma = beta = 0 at start, so training begins from plain Concat.
        last = cast(nn.Linear, self.film[2])
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.proj = self.tactile_projection()
        self.joiner = TokenJoiner(config.dim, config.num_tactile_sensors)

    def modulation(self, gripper_closed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(gamma, beta)``, each ``(B, 1, tactile_dim)``, for a ``(B,)`` bool gripper state."""
        g = gripper_closed.to(cast(nn.Linear, self.film[0]).weight.dtype)[:, None]
        gamma, beta = self.film(g).chunk(2, dim=-1)
        return gamma[:, None, :], beta[:, None, :]

    def modulate(self, tactile: torch.Tensor, gripper_closed: torch.Tensor) -> torch.Tensor:
        """``(1 + gamma) * tactile + beta`` on ``(B, Nt, tactile_dim)`` tokens (no projection)."""
        gamma, beta = self.modulation(gripper_closed)
        return tactile * (1.0 + gamma) + beta

    def forward(
        self, visual: torch.Tensor, tactile: torch.Tensor, gripper_closed: torch.Tensor
    ) -> torch.Tensor:
        closed = self.check_inputs(visual, tactile, gripper_closed)
        return self.joiner(visual, self.proj(self.modulate(tactile, closed)))


@register_fusion("film", licence="MIT")
def film(**kwargs: int) -> FiLMFusion:
    """FiLM: gripper state -> per-channel (1 + gamma, beta) on tactile tokens, then Concat."""
    return FiLMFusion(FiLMConfig(**kwargs))
