"""A user-written encoder that satisfies ``TactileEncoder`` structurally (type-checked by mypy).

Not collected by pytest: tests/test_typing.py runs mypy on this file and on ``bad_encoder.py``.
"""

from __future__ import annotations

import torch
from torch import nn

from tactile_zoo import InputSpec, TactileEncoder


class MeanPoolEncoder(nn.Module):
    """``(B, 3, H, W) -> (B, 1, 16)``: one token per image."""

    embed_dim: int = 16
    frozen_in_policy: bool = False
    num_prefix_tokens: int = 1

    def __init__(self) -> None:
        super().__init__()
        self.input_spec = InputSpec(channels=3, size=(32, 32))
        self.proj = nn.Linear(3, self.embed_dim)

    def token_grid(self, hw: tuple[int, int]) -> tuple[int, int] | None:
        return None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x.mean(dim=(2, 3)))[:, None]


def encode(encoder: TactileEncoder, frames: torch.Tensor) -> torch.Tensor:
    return encoder.forward(frames)


tokens: torch.Tensor = encode(MeanPoolEncoder(), torch.zeros(2, 3, 32, 32))
