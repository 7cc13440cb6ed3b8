"""Deployment copies of a policy: frozen BatchNorms folded into their convolutions,
channels-last weights and opt-in low-precision (bf16 / fp16) weights."""

from __future__ import annotations

import copy
import logging
from typing import Any

import torch
from torch import nn

from ..layers.batchnorm import fold_frozen_batchnorm
from .layers import MultiHeadAttention

logger = logging.getLogger(__name__)


def prepare_for_inference(
    backbone: nn.Module, transformer: nn.Module, *, channels_last: bool, dtype: torch.dtype | None
) -> int:
    """Fold the frozen BatchNorms of ``backbone`` (and store its 4-D weights channels-last if
    asked), then cast the convolution / linear / attention weights of both modules to ``dtype``
    unless it is ``None`` or float32. Changes the modules in place; returns the folded pairs."""
    if dtype not in (None, torch.float32, torch.bfloat16, torch.float16):
        raise ValueError(
            f"fused_for_inference: dtype must be bfloat16, float16 or None, got {dtype}"
        )
    count = fold_frozen_batchnorm(backbone)
    if channels_last:
        backbone.to(memory_format=torch.channels_last)
    if dtype is None or dtype == torch.float32:
        return count
    for part in (backbone, transformer):
        for module in part.modules():
            if isinstance(module, nn.Conv2d | nn.Linear | MultiHeadAttention):
                for param in module.parameters(recurse=False):
                    param.data = param.data.to(dtype)
    return count


def deployment_copy(
    policy: Any, *, channels_last: bool = True, dtype: torch.dtype | None = None
) -> Any:
    """An eval-mode, inference-only deep copy of ``policy`` (an ``ACTPolicy``; the policy module
    imports this one, hence no annotation) prepared by
    :func:`prepare_for_inference` (``dtype`` other than fp32: run under autocast), unchecked.
    ``policy`` itself is not changed."""
    fused: Any = copy.deepcopy(policy).eval()
    count = prepare_for_inference(
        fused.obs_encoder, fused.encoder, channels_last=channels_last, dtype=dtype
    )
    fused.requires_grad_(False)
    if dtype is not None and dtype != torch.float32:
        fused._low_precision = dtype
    fused._inference_only = True
    fused.reset()
    fused._inference_cache = {}
    logger.info("deployment copy: folded %d BatchNorm layers (dtype %s)", count, dtype)
    return fused
