"""Patch embeddings as reshape + matmul, and a probe for the oneDNN bf16 patch-convolution bug.

A ViT's patch embedding is a convolution whose kernel equals its stride (16 x 16 here): every
output token is one patch, flattened, times a ``(D, C * p * p)`` matrix. Computing it as exactly
that (a reshape and one GEMM) gives the convolution's result to fp32 rounding, runs as a single
large matmul (the kernel CPUs run closest to peak), and steps around a bug of torch 2.14.1's
oneDNN backend: on Intel CPUs with AMX, a bf16 ``Conv2d`` with kernel = stride = 16 and an even
number of input channels >= 4 returns wrong values (relative error ~1; Sparsh's 6-channel patch
embedding hits it, T3's 3-channel one does not). :func:`bf16_patch_conv_broken` detects the bug
on the machine at hand; nothing here assumes which CPU it runs on.

:class:`MatmulPatchConv` is an ``nn.Conv2d`` (same ``weight`` / ``bias`` parameters, same
state-dict keys), so checkpoints, strict loading and code that inspects the layer are unchanged.
"""

from __future__ import annotations

import functools
import logging

import torch
import torch.nn.functional as F
from torch import nn

logger = logging.getLogger(__name__)

# Relative error (Frobenius) above which a bf16 result counts as wrong. bf16 rounding of a
# 6 x 16 x 16 dot product stays near 4e-3; the bug gives ~1.
BF16_CORRECT_RTOL = 2e-2


class MatmulPatchConv(nn.Conv2d):
    """A patchify ``Conv2d`` (kernel = stride, no padding, dilation 1, one group) computed as
    reshape + matmul.

    ``forward(x: (B, C, H, W)) -> (B, D, H // p, W // p)`` like the convolution (rows / columns
    past the last whole patch are dropped, as the convolution does). The result is a
    channels-last view of a contiguous ``(B, h, w, D)`` tensor, so timm's following
    ``flatten(2).transpose(1, 2)`` / NHWC permute costs no copy. The patch is flattened in the
    weight's memory order (``(C, p, p)`` for a contiguous weight, ``(p, p, C)`` for a
    channels-last one), so the weight is never copied either.
    """

    @classmethod
    def from_conv(cls, conv: nn.Conv2d) -> MatmulPatchConv:
        """The same layer, sharing ``conv``'s weight and bias parameters.

        Raises:
            ValueError: ``conv`` is not a patchify convolution (kernel != stride, padding,
                dilation, groups).
        """
        if not isinstance(conv, nn.Conv2d):
            raise TypeError(f"from_conv: expected an nn.Conv2d, got {type(conv).__name__}")
        if (
            tuple(conv.kernel_size) != tuple(conv.stride)
            or tuple(conv.dilation) != (1, 1)
            or conv.groups != 1
            or isinstance(conv.padding, str)
            or tuple(conv.padding) != (0, 0)
        ):
            raise ValueError(
                "from_conv: expected a patchify convolution (kernel = stride, no padding, "
                f"dilation 1, one group), got kernel {conv.kernel_size}, stride {conv.stride}, "
                f"padding {conv.padding}, dilation {conv.dilation}, groups {conv.groups}"
            )
        new = cls.__new__(cls)
        # Share every attribute and parameter: the new layer is the old one with a new forward.
        new.__dict__ = conv.__dict__.copy()
        new._parameters = dict(conv._parameters)
        new._buffers = dict(conv._buffers)
        new._modules = dict(conv._modules)
        return new

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 4 or x.shape[1] != self.in_channels:
            raise ValueError(
                f"patch embedding: expected (B, {self.in_channels}, H, W), got {tuple(x.shape)}"
            )
        ph, pw = self.kernel_size
        b, c, h, w = x.shape[0], x.shape[1], x.shape[2] // ph, x.shape[3] // pw
        if h == 0 or w == 0:
            raise ValueError(
                f"patch embedding: input {tuple(x.shape[2:])} is smaller than one {ph}x{pw} patch"
            )
        x = x[:, :, : h * ph, : w * pw]
        weight = self.weight
        if weight.is_contiguous():
            patches = x.reshape(b, c, h, ph, w, pw).permute(0, 2, 4, 1, 3, 5)
            matrix = weight.view(weight.shape[0], -1)
        else:  # channels-last weight (D, p, p, C) in memory, e.g. after fused_for_inference
            patches = x.permute(0, 2, 3, 1).reshape(b, h, ph, w, pw, c).permute(0, 1, 3, 2, 4, 5)
            matrix = weight.permute(0, 2, 3, 1).reshape(weight.shape[0], -1)
        out = F.linear(patches.reshape(b, h, w, -1), matrix, self.bias)  # (B, h, w, D)
        return out.permute(0, 3, 1, 2)


def use_matmul_patchify(module: nn.Module) -> int:
    """Replace, in place, every timm ``PatchEmbed``'s ``proj`` convolution under ``module`` by a
    :class:`MatmulPatchConv` sharing its parameters; returns how many were replaced.

    Patch embeddings whose ``proj`` is not a patchify convolution are left as they are.
    """
    from timm.layers import PatchEmbed

    replaced = 0
    for sub in module.modules():
        proj = getattr(sub, "proj", None)
        if isinstance(sub, PatchEmbed) and type(proj) is nn.Conv2d:
            try:
                sub.proj = MatmulPatchConv.from_conv(proj)
            except ValueError:
                continue
            replaced += 1
    return replaced


def cpu_supports_bf16() -> bool:
    """Whether this CPU runs a bf16 matmul correctly (natively or emulated by the backend)."""
    return _bf16_matmul_ok()


@functools.cache
def _bf16_matmul_ok() -> bool:
    try:
        gen = torch.Generator().manual_seed(0)
        a = torch.randn(64, 96, generator=gen)
        b = torch.randn(96, 32, generator=gen)
        got = (a.bfloat16() @ b.bfloat16()).float()
    except RuntimeError:
        return False
    ref = a @ b
    return bool((got - ref).norm() <= BF16_CORRECT_RTOL * ref.norm())


def bf16_conv_relative_error(
    channels: int = 6, kernel: int = 16, *, device: str | torch.device = "cpu"
) -> float:
    """Relative error (Frobenius) of a bf16-autocast patchify ``Conv2d`` against fp32.

    One small convolution: input ``(1, channels, 2 * kernel, 2 * kernel)``, 8 output channels,
    kernel = stride = ``kernel``, fixed random values. Healthy backends give ~4e-3 (bf16
    rounding); the oneDNN bug described in this module gives ~1.
    """
    if channels < 1 or kernel < 1:
        raise ValueError(
            f"bf16_conv_relative_error: channels and kernel must be >= 1, got {channels}, {kernel}"
        )
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(1, channels, 2 * kernel, 2 * kernel, generator=gen).to(device)
    w = (torch.randn(8, channels, kernel, kernel, generator=gen) / kernel).to(device)
    with torch.inference_mode():
        ref = F.conv2d(x, w, stride=kernel)
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16):
            got = F.conv2d(x, w, stride=kernel).float()
    return float((got - ref).norm() / ref.norm())


@functools.cache
def bf16_patch_conv_broken(device: str = "cpu") -> bool:
    """Whether bf16 patchify convolutions (kernel = stride = 16, 6 channels: Sparsh's) are wrong
    on ``device``: relative error against fp32 above 2e-2. Measured once per process.

    ``False`` where bf16 itself is unavailable (nothing runs in bf16 there). True on the Intel
    AMX CPU this library was developed on with torch 2.14.1 (oneDNN bug); tactile_zoo's own
    patch embeddings are immune either way (:class:`MatmulPatchConv`).
    """
    if torch.device(device).type == "cpu" and not cpu_supports_bf16():
        return False
    try:
        error = bf16_conv_relative_error(device=device)
    except RuntimeError as err:  # no bf16 convolution on this backend at all
        logger.info("bf16_patch_conv_broken: bf16 conv unavailable on %s (%s)", device, err)
        return False
    broken = error > BF16_CORRECT_RTOL
    if broken:
        logger.info(
            "bf16 patchify Conv2d is wrong on %s (relative error %.3g, torch %s); tactile_zoo's "
            "patch embeddings use reshape + matmul instead",
            device,
            error,
            torch.__version__,
        )
    return broken
