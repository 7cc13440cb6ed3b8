"""Tactile preprocessing: raw uint8 sensor frames -> the tensor an encoder expects.

Every step is a small ``nn.Module`` working on batched tensors, so the same pipeline runs in the
dataset reader and on the robot. :func:`for_encoder` assembles the pipeline an encoder's
:class:`~tactile_zoo.protocols.InputSpec` asks for.

Frames enter as ``uint8`` ``(B, H, W, 3)`` (or one ``(H, W, 3)`` frame) in the sensor's colour
order (``"BGR"`` from digit-interface and OpenCV, ``"RGB"`` otherwise) and leave as float
``(B, C, H', W')``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .protocols import ColorOrder, InputSpec, TactileEncoder


def as_frame_batch(frames: torch.Tensor | np.ndarray) -> torch.Tensor:
    """``(H, W, 3)`` or ``(B, H, W, 3)`` uint8 frames (array or tensor) -> ``(B, H, W, 3)`` uint8 tensor."""
    x = torch.from_numpy(np.ascontiguousarray(frames)) if isinstance(frames, np.ndarray) else frames
    if not isinstance(x, torch.Tensor):
        raise TypeError(
            f"frames: expected a numpy array or torch.Tensor, got {type(frames).__name__}"
        )
    if x.dim() == 3:
        x = x[None]
    if x.dim() != 4 or x.shape[-1] != 3:
        raise ValueError(f"frames: expected (H, W, 3) or (B, H, W, 3), got shape {tuple(x.shape)}")
    if x.dtype != torch.uint8:
        raise TypeError(f"frames: expected raw uint8 sensor frames, got dtype {x.dtype}")
    return x


class ToFloat(nn.Module):
    """``(B, H, W, 3)`` uint8 -> ``(B, 3, H, W)`` float in ``[0, 1]``, reordered to ``target`` colours."""

    def __init__(self, source: ColorOrder, target: ColorOrder) -> None:
        super().__init__()
        for order in (source, target):
            if order not in ("RGB", "BGR"):
                raise ValueError(f"colour order must be 'RGB' or 'BGR', got {order!r}")
        self.flip = source != target

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = as_frame_batch(frames)
        if self.flip:
            x = x.flip(-1)
        return x.permute(0, 3, 1, 2).float().div_(255.0)


class Resize(nn.Module):
    """Bilinear (antialiased) resize of ``(B, C, H, W)`` to ``size = (H', W')``."""

    def __init__(self, size: tuple[int, int]) -> None:
        super().__init__()
        self.size = (int(size[0]), int(size[1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if tuple(x.shape[-2:]) == self.size:
            return x
        return F.interpolate(
            x, size=self.size, mode="bilinear", align_corners=False, antialias=True
        )


class RescaleRange(nn.Module):
    """Map values from ``[0, 1]`` to ``value_range = (low, high)``."""

    def __init__(self, value_range: tuple[float, float]) -> None:
        super().__init__()
        self.low, self.high = float(value_range[0]), float(value_range[1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if (self.low, self.high) == (0.0, 1.0):
            return x
        return x * (self.high - self.low) + self.low


class Normalize(nn.Module):
    """Per-channel ``(x - mean) / std`` on ``(B, C, H, W)``."""

    def __init__(self, mean: Sequence[float], std: Sequence[float]) -> None:
        super().__init__()
        self.register_buffer(
            "mean", torch.tensor(mean, dtype=torch.float32).view(1, -1, 1, 1), persistent=False
        )
        self.register_buffer(
            "std", torch.tensor(std, dtype=torch.float32).view(1, -1, 1, 1), persistent=False
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[1] != self.mean.shape[1]:
            raise ValueError(
                f"Normalize: expected {self.mean.shape[1]} channels, got shape {tuple(x.shape)}"
            )
        return (x - self.mean) / self.std


class Pipeline(nn.Sequential):
    """A sequence of transforms applied in order (an ``nn.Sequential`` with a readable repr)."""


def for_spec(spec: InputSpec, *, color_order: ColorOrder = "BGR") -> Pipeline:
    """The single-frame pipeline for ``spec``: colour order, resize, value range, mean/std."""
    steps: list[nn.Module] = [ToFloat(color_order, spec.color_order), Resize(spec.size)]
    steps.append(RescaleRange(spec.value_range))
    if spec.mean is not None and spec.std is not None:
        steps.append(Normalize(spec.mean, spec.std))
    return Pipeline(*steps)


def for_encoder(encoder: TactileEncoder, *, color_order: ColorOrder = "BGR") -> Pipeline:
    """The preprocessing pipeline ``encoder`` expects, for frames in ``color_order``."""
    return for_spec(encoder.input_spec, color_order=color_order)
