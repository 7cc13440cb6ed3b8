"""The one conversion of a recorded camera frame into the tensor a policy sees.

Training (:class:`~tactile_zoo.data.EpisodeDataset`) and deployment (the policy's observation
processor, :mod:`tactile_zoo.act.processor`) both call :func:`camera_to_tensor`, so a frame read
from an episode file and the same frame from a live camera give bit-identical inputs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F


def uint8_frame(x: object, key: str) -> torch.Tensor:
    """A raw ``(H, W, 3)`` uint8 frame as a tensor (shared with numpy, no copy).

    Raises:
        TypeError: ``x`` is neither an array nor a tensor. ValueError: another dtype or shape.
    """
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(np.ascontiguousarray(x))
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{key}: expected a uint8 (H, W, 3) frame, got {type(x).__name__}")
    if x.dtype != torch.uint8 or x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(
            f"{key}: a raw observation holds one uint8 (H, W, 3) frame per input, got dtype "
            f"{x.dtype} and shape {tuple(x.shape)}"
        )
    return x


def camera_to_tensor(x: object, key: str, size: Sequence[int] | None = None) -> torch.Tensor:
    """uint8 ``(H, W, 3)`` RGB -> float32 ``(3, H, W)`` in [0, 1]; resized to ``size``
    ``(H', W')`` when given and different (bilinear with antialiasing: it stays in [0, 1], no
    overshoot, and matches downscaling a camera stream to the recorded size)."""
    image = uint8_frame(x, key).permute(2, 0, 1).float().div_(255.0)
    if size is not None and tuple(image.shape[1:]) != tuple(size):
        image = F.interpolate(image[None], size=tuple(size), mode="bilinear", antialias=True)[0]
    return image
