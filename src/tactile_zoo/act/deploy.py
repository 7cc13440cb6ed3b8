"""Deployment copies of a policy: frozen BatchNorms folded into their convolutions,
channels-last weights and opt-in low-precision (bf16 / fp16) weights."""

from __future__ import annotations

import copy
import logging
from typing import Any

import torch
from torch import nn

from .layers import MultiHeadAttention

logger = logging.getLogger(__name__)


def _frozen_bn_affine(bn: nn.Module) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Per-channel ``(scale, shift)`` of a BatchNorm that no longer learns statistics, or None.

    Covers torchvision's / timm's ``FrozenBatchNorm2d`` (buffers ``weight``, ``bias``,
    ``running_mean``, ``running_var``) and ``nn.BatchNorm2d`` in eval mode.
    """
    # FrozenBatchNorm2d has BatchNorm2d's attribute names but no common base class.
    norm: Any = bn
    if isinstance(bn, nn.BatchNorm2d):
        if bn.training or bn.running_mean is None or bn.running_var is None:
            return None
        weight = bn.weight if bn.weight is not None else torch.ones_like(bn.running_var)
        bias = bn.bias if bn.bias is not None else torch.zeros_like(bn.running_mean)
    elif type(bn).__name__ == "FrozenBatchNorm2d" and hasattr(bn, "running_var"):
        weight, bias = norm.weight, norm.bias
    else:
        return None
    scale = weight * (norm.running_var + norm.eps).rsqrt()
    return scale, bias - norm.running_mean * scale


def _fused_conv(conv: nn.Conv2d, scale: torch.Tensor, shift: torch.Tensor) -> nn.Conv2d:
    fused = copy.deepcopy(conv)
    with torch.no_grad():
        fused.weight.mul_(scale.view(-1, 1, 1, 1).to(fused.weight.dtype))
        bias = shift if conv.bias is None else conv.bias * scale + shift
        fused.bias = nn.Parameter(bias.to(fused.weight.dtype).clone())
    return fused


def fold_frozen_batchnorm(module: nn.Module) -> int:
    """Fold every frozen BatchNorm that directly follows a convolution into that convolution.

    ``y = bn(conv(x))`` becomes ``y = conv'(x)`` with ``W' = W * s`` and ``b' = b * s + t``
    (``s = gamma / sqrt(var + eps)``, ``t = beta - mean * s``): one pass over each activation
    instead of three. Pairs are found structurally: attributes ``convN`` / ``bnN`` of one module
    (ResNet stems and blocks) and consecutive ``Conv2d, BatchNorm`` children of an
    ``nn.Sequential`` (downsample branches). The BatchNorm becomes ``nn.Identity``. Changes
    ``module`` in place (its state dict changes: use it for inference only); returns the number
    of folded pairs.
    """
    folded = 0
    for parent in list(module.modules()):
        children = dict(parent.named_children())
        pairs: list[tuple[str, str]] = []
        if isinstance(parent, nn.Sequential):
            names = list(children)
            pairs += list(zip(names, names[1:], strict=False))
        pairs += [
            (name, "bn" + name[4:])
            for name in children
            if name.startswith("conv") and "bn" + name[4:] in children
        ]
        for conv_name, bn_name in pairs:
            conv, bn = children[conv_name], children[bn_name]
            if not isinstance(conv, nn.Conv2d) or isinstance(bn, nn.Identity):
                continue
            affine = _frozen_bn_affine(bn)
            if affine is None or affine[0].numel() != conv.out_channels:
                continue
            setattr(parent, conv_name, _fused_conv(conv, *affine))
            setattr(parent, bn_name, nn.Identity())
            children[bn_name] = nn.Identity()
            folded += 1
    return folded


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
