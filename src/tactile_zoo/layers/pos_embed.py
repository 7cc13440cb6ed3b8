"""Fixed sinusoidal position embeddings shared by the observation encoder and ACT."""

from __future__ import annotations

import math

import torch


def sine_2d(
    h: int,
    w: int,
    dim: int,
    *,
    temperature: float = 10000.0,
    scale: float = 2 * math.pi,
    eps: float = 1e-6,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """DETR's normalised 2-D sine embedding of an ``h x w`` grid, row-major: ``(h * w, dim)``.

    Positions 1..h and 1..w are normalised to ``(0, scale]``; the first ``dim / 2`` channels
    encode the row, the last ``dim / 2`` the column, each as interleaved ``sin``/``cos`` pairs of
    frequencies ``temperature ** (-2 floor(i / 2) / (dim / 2))``. This is the embedding ACT adds
    to camera feature tokens (``normalize=True``).
    """
    if dim % 2:
        raise ValueError(f"sine_2d needs an even dim, got {dim}")
    half = dim // 2
    ys = torch.arange(1, h + 1, device=device, dtype=torch.float32)
    xs = torch.arange(1, w + 1, device=device, dtype=torch.float32)
    ys = ys / (ys[-1] + eps) * scale
    xs = xs / (xs[-1] + eps) * scale
    freq = temperature ** (2 * (torch.arange(half, device=device) // 2).float() / half)

    def encode(pos: torch.Tensor) -> torch.Tensor:
        angles = pos[:, None] / freq  # (n, half)
        return torch.stack((angles[:, 0::2].sin(), angles[:, 1::2].cos()), dim=-1).flatten(1)

    pos_y = encode(ys)[:, None, :].expand(h, w, half)
    pos_x = encode(xs)[None, :, :].expand(h, w, half)
    return torch.cat((pos_y, pos_x), dim=-1).reshape(h * w, dim).to(dtype)


def sine_1d(n: int, dim: int, *, device: torch.device | str | None = None) -> torch.Tensor:
    """Transformer sinusoid table ``(n, dim)``: ``sin`` on even, ``cos`` on odd channels,
    angle ``p / 10000 ** (2 floor(i / 2) / dim)``."""
    pos = torch.arange(n, device=device, dtype=torch.float64)[:, None]
    idx = torch.arange(dim, device=device)
    angles = pos / torch.pow(10000.0, (2 * (idx // 2)).double() / dim)
    table = torch.where(idx % 2 == 0, angles.sin(), angles.cos())
    return table.float()
