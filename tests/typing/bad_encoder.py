"""An encoder missing ``input_spec``: mypy must reject passing it as a ``TactileEncoder``."""

from __future__ import annotations

import torch
from torch import nn

from tactile_zoo import TactileEncoder


class NoSpecEncoder(nn.Module):
    embed_dim: int = 16
    frozen_in_policy: bool = False
    num_prefix_tokens: int = 0

    def token_grid(self, hw: tuple[int, int]) -> tuple[int, int] | None:
        return None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x


def encode(encoder: TactileEncoder, frames: torch.Tensor) -> torch.Tensor:
    return encoder.forward(frames)


encode(NoSpecEncoder(), torch.zeros(1, 3, 8, 8))
