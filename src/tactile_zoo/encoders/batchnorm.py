"""Frozen BatchNorm folded into the convolution before it, for inference and for training.

A frozen BatchNorm (timm's / torchvision's ``FrozenBatchNorm2d``, or ``nn.BatchNorm2d`` in eval
mode) is a per-channel affine map ``y = x * s + t`` with ``s = gamma / sqrt(var + eps)`` and
``t = beta - mean * s``. After a convolution it can be folded into the convolution's weight and
bias (``W' = W * s``, ``b' = b * s + t``), which saves two passes over the activation in the
forward and one in the backward. Two ways, one pairing rule (:func:`conv_bn_pairs`):

- :func:`fold_frozen_batchnorm` rewrites the module for inference: the convolution gets the
  folded weights and the BatchNorm becomes ``nn.Identity`` (the state dict changes).
- :func:`live_fold_frozen_batchnorm` folds on the fly for training: the convolution computes
  ``conv(x, W * s, b * s + t)`` from its own weights and the BatchNorm's buffers at every call
  and the BatchNorm passes its input through. Parameters, buffers, state-dict keys and values
  are unchanged; gradients reach ``W`` through the product (exact up to float rounding).
  :func:`unfold_live_batchnorm` (or the :func:`live_folded_batchnorm` context manager) undoes it.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import Any

import torch
from torch import nn

_FROZEN_NAME = "FrozenBatchNorm2d"


def frozen_bn_affine(bn: nn.Module) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Per-channel ``(scale, shift)`` of a BatchNorm that no longer learns statistics, or None.

    Covers torchvision's / timm's ``FrozenBatchNorm2d`` (buffers ``weight``, ``bias``,
    ``running_mean``, ``running_var``) and ``nn.BatchNorm2d`` in eval mode. Differentiable in
    a trainable ``nn.BatchNorm2d``'s ``weight`` and ``bias``.
    """
    # FrozenBatchNorm2d has BatchNorm2d's attribute names but no common base class.
    norm: Any = bn
    if isinstance(bn, nn.BatchNorm2d):
        if bn.training or bn.running_mean is None or bn.running_var is None:
            return None
        weight = bn.weight if bn.weight is not None else torch.ones_like(bn.running_var)
        bias = bn.bias if bn.bias is not None else torch.zeros_like(bn.running_mean)
    elif type(bn).__name__ == _FROZEN_NAME and hasattr(bn, "running_var"):
        weight, bias = norm.weight, norm.bias
    else:
        return None
    return _affine(weight, bias, norm.running_mean, norm.running_var, norm.eps)


def _affine(
    weight: torch.Tensor, bias: torch.Tensor, mean: torch.Tensor, var: torch.Tensor, eps: float
) -> tuple[torch.Tensor, torch.Tensor]:
    scale = weight * (var + eps).rsqrt()
    return scale, bias - mean * scale


def conv_bn_pairs(module: nn.Module) -> list[tuple[nn.Module, str, str]]:
    """``(parent, conv_name, bn_name)`` for every ``Conv2d`` directly followed by a BatchNorm
    of as many channels, found structurally: attributes ``convN`` / ``bnN`` of one module
    (ResNet stems and blocks) and consecutive ``Conv2d, BatchNorm`` children of an
    ``nn.Sequential`` (downsample branches)."""
    found: list[tuple[nn.Module, str, str]] = []
    for parent in module.modules():
        children = dict(parent.named_children())
        candidates: list[tuple[str, str]] = []
        if isinstance(parent, nn.Sequential):
            names = list(children)
            candidates += list(zip(names, names[1:], strict=False))
        candidates += [
            (name, "bn" + name[4:])
            for name in children
            if name.startswith("conv") and "bn" + name[4:] in children
        ]
        for conv_name, bn_name in candidates:
            conv, bn = children[conv_name], children[bn_name]
            norm: Any = bn
            channels = getattr(norm, "num_features", None)
            if channels is None and hasattr(norm, "running_var"):
                channels = norm.running_var.numel()
            if (
                isinstance(conv, nn.Conv2d)
                and channels == conv.out_channels
                and (isinstance(bn, nn.BatchNorm2d) or type(bn).__name__ == _FROZEN_NAME)
            ):
                found.append((parent, conv_name, bn_name))
    return found


# --------------------------------------------------------------------------- inference


def _fused_conv(conv: nn.Conv2d, scale: torch.Tensor, shift: torch.Tensor) -> nn.Conv2d:
    fused = copy.deepcopy(conv)
    with torch.no_grad():
        fused.weight.mul_(scale.view(-1, 1, 1, 1).to(fused.weight.dtype))
        bias = shift if conv.bias is None else conv.bias * scale + shift
        fused.bias = nn.Parameter(bias.to(fused.weight.dtype).clone())
    return fused


def fold_frozen_batchnorm(module: nn.Module) -> int:
    """Fold every frozen BatchNorm that directly follows a convolution into that convolution.

    ``y = bn(conv(x))`` becomes ``y = conv'(x)``; the BatchNorm becomes ``nn.Identity``. Changes
    ``module`` in place (its state dict changes: use it for inference only); a live fold is
    undone first. Returns the number of folded pairs.
    """
    unfold_live_batchnorm(module)
    folded = 0
    with torch.no_grad():
        for parent, conv_name, bn_name in conv_bn_pairs(module):
            conv, bn = getattr(parent, conv_name), getattr(parent, bn_name)
            affine = frozen_bn_affine(bn)
            if affine is None:
                continue
            setattr(parent, conv_name, _fused_conv(conv, *affine))
            setattr(parent, bn_name, nn.Identity())
            folded += 1
    return folded


# --------------------------------------------------------------------------- training


class LiveFoldedConv2d(nn.Conv2d):
    """A ``Conv2d`` that applies its following frozen BatchNorm itself (class swapped in place
    by :func:`live_fold_frozen_batchnorm`; never constructed directly)."""

    # Held in a tuple: a module assigned directly would be registered as a child, and the
    # state dict would list the BatchNorm's buffers twice.
    _folded_bn: tuple[nn.Module]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        bn: Any = self._folded_bn[0]  # a FrozenBatchNorm2d: buffers only, no statistics update
        scale, shift = _affine(bn.weight, bn.bias, bn.running_mean, bn.running_var, bn.eps)
        weight = self.weight * scale.view(-1, 1, 1, 1).to(self.weight.dtype)
        bias = shift if self.bias is None else self.bias * scale + shift
        return self._conv_forward(x, weight, bias.to(weight.dtype))


_PASS_THROUGH: dict[type, type] = {}


def _pass_through_class(cls: type) -> type:
    """A subclass of BatchNorm class ``cls`` whose forward returns its input (cached)."""
    if cls not in _PASS_THROUGH:

        def forward(self: nn.Module, x: torch.Tensor) -> torch.Tensor:
            return x

        _PASS_THROUGH[cls] = type(f"LiveFolded{cls.__name__}", (cls,), {"forward": forward})
    return _PASS_THROUGH[cls]


def live_fold_frozen_batchnorm(module: nn.Module) -> int:
    """Fold every ``FrozenBatchNorm2d`` after a convolution on the fly, in place, keeping every
    parameter, buffer and state-dict key (see the module docstring). Trainable BatchNorms are
    left alone. Returns the number of folded pairs; undo with :func:`unfold_live_batchnorm`."""
    folded = 0
    for parent, conv_name, bn_name in conv_bn_pairs(module):
        conv, bn = getattr(parent, conv_name), getattr(parent, bn_name)
        if type(conv) is not nn.Conv2d or type(bn).__name__ != _FROZEN_NAME:
            continue
        conv.__class__ = LiveFoldedConv2d
        object.__setattr__(conv, "_folded_bn", (bn,))
        bn.__class__ = _pass_through_class(type(bn))
        folded += 1
    return folded


def unfold_live_batchnorm(module: nn.Module) -> int:
    """Undo :func:`live_fold_frozen_batchnorm` in ``module``; returns the number of pairs."""
    undone = 0
    for sub in module.modules():
        if type(sub) is LiveFoldedConv2d:
            bn = sub._folded_bn[0]
            bn.__class__ = bn.__class__.__bases__[0]
            object.__delattr__(sub, "_folded_bn")
            plain: Any = sub
            plain.__class__ = nn.Conv2d
            undone += 1
    return undone


@contextlib.contextmanager
def live_folded_batchnorm(module: nn.Module, enabled: bool = True) -> Iterator[int]:
    """Context manager: :func:`live_fold_frozen_batchnorm` on entry (if ``enabled``), undone
    on exit; yields the number of folded pairs."""
    count = live_fold_frozen_batchnorm(module) if enabled else 0
    try:
        yield count
    finally:
        if count:
            unfold_live_batchnorm(module)
