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

**The live fold probes itself.** Before a pair is folded, :func:`live_fold_probe` runs the fold
once on a small random convolution of the same geometry, dtype, device and weight memory format
(one probe per distinct key, cached per process: 11 keys for a ResNet-18) and compares its
output and its input, weight and bias gradients with the unfolded layer in fp64
(:data:`LIVE_FOLD_TOLERANCE`). A pair whose probe fails keeps its unfolded BatchNorm (a WARNING
names the shape and the errors), as :func:`~tactile_zoo.layers.patchify.bf16_patch_conv_broken`
does for the bf16 patch convolution. The probe checks one linear layer, so it measures the
kernels alone, free of the network's kinks (below).

**What issue 21's "2.4 % wrong gradient" was.** On an AMD EPYC (AVX2) the live-folded
ResNet-18's ``conv1`` gradient differed from fp64 by 2.4 % of its largest entry. No kernel is
wrong. One max-pool window after the stem had its two largest inputs 1.2e-7 apart in fp32
(1 ulp at 0.53). The fold rounds differently but not worse (output rms error against fp64
1.47e-7 folded, 1.36e-7 unfolded), picked the other argmax, and that window's gradient (0.0059)
went to the neighbouring pixel. A ReLU input within rounding of zero does the same. The
unfolded model does it as often on other draws, with oneDNN on or off. Minimal reproduction,
plain torch::

    # a ResNet stem: conv 7x7/2 -> frozen BN (s, t) -> ReLU -> max-pool 3/2, x (2, 3, 64, 96)
    w32 = w.float().requires_grad_()
    y = F.conv2d(x, w32 * s.view(-1, 1, 1, 1), t, stride=2, padding=3)  # folded, or
    # y = F.conv2d(x, w32, None, 2, 3) * s.view(1, -1, 1, 1) + t.view(1, -1, 1, 1)  # unfolded
    F.max_pool2d(F.relu(y), 3, 2, 1).square().mean().backward()  # w32.grad vs fp64

Over 200 random draws, worst ``w32.grad`` error against fp64, relative to its largest entry:

==========================  ==================  ===============
path                        conv + BN only      + ReLU, max-pool
==========================  ==================  ===============
folded, oneDNN              2.5e-6              1.5e-2
unfolded, oneDNN            2.7e-6              1.1e-6
folded, oneDNN off          3.6e-7              7.0e-3
unfolded, oneDNN off        3.0e-7              5.7e-3
==========================  ==================  ===============

Each large number comes from one flipped argmax or ReLU sign. The unfolded oneDNN path had no
flip in those 200 draws by chance; on another ResNet-18 draw it is the one that is off, by
1.2e-2. In seven ResNet-18 draws (folded and unfolded, oneDNN on and off), every layer above
2e-6 had exactly one flipped branch, and every run without a flip stayed within 1.6e-6. A
gradient test through ReLU / max-pool must hold the branches fixed: the tests replay the fp64
run's ReLU masks and argmaxes
(``tests/layers/test_batchnorm.py::test_stem_gradient_jumps_come_from_ties_not_the_fold``).
"""

from __future__ import annotations

import contextlib
import copy
import functools
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

logger = logging.getLogger(__name__)

_FROZEN_NAME = "FrozenBatchNorm2d"

#: Largest accepted deviation of the live fold from the unfolded layer in fp64 on the probe, as
#: a fraction of the reference's largest entry (output and each gradient), by the weights' dtype.
#: fp32 rounding of the probe's sums stays near 1e-6; a wrong kernel gives errors of order 1.
LIVE_FOLD_TOLERANCE: dict[torch.dtype, float] = {
    torch.float64: 1e-9,
    torch.float32: 1e-4,
    torch.bfloat16: 3e-2,
    torch.float16: 3e-2,
}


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


def live_fold_forward(conv: nn.Conv2d, bn: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``bn(conv(x))`` computed as ``conv(x, W * s, b * s + t)``: what a live-folded convolution
    runs (``bn`` is a frozen BatchNorm: its buffers are read, its forward is not called)."""
    norm: Any = bn
    scale, shift = _affine(norm.weight, norm.bias, norm.running_mean, norm.running_var, norm.eps)
    weight = conv.weight * scale.view(-1, 1, 1, 1).to(conv.weight.dtype)
    bias = shift if conv.bias is None else conv.bias * scale + shift
    return conv._conv_forward(x, weight, bias.to(weight.dtype))


#: A live-fold implementation ``(conv, bn, x) -> bn(conv(x))`` (:func:`live_fold_forward`).
FoldForward = Callable[[nn.Conv2d, nn.Module, torch.Tensor], torch.Tensor]


class LiveFoldedConv2d(nn.Conv2d):
    """A ``Conv2d`` that applies its following frozen BatchNorm itself (class swapped in place
    by :func:`live_fold_frozen_batchnorm`; never constructed directly)."""

    # Held in a tuple: a module assigned directly would be registered as a child, and the
    # state dict would list the BatchNorm's buffers twice.
    _folded_bn: tuple[nn.Module]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return live_fold_forward(self, self._folded_bn[0], x)


@dataclass(frozen=True)
class FoldKey:
    """What the live fold's kernels depend on besides the data: a convolution's geometry, its
    weights' dtype, device and memory format (:func:`fold_key`)."""

    in_channels: int
    out_channels: int
    kernel_size: tuple[int, ...]
    stride: tuple[int, ...]
    padding: tuple[int, ...] | str
    dilation: tuple[int, ...]
    groups: int
    bias: bool
    padding_mode: str
    dtype: torch.dtype
    device: str
    channels_last: bool

    def __str__(self) -> str:
        fmt = "channels_last" if self.channels_last else "contiguous"
        return (
            f"conv {self.in_channels}->{self.out_channels} k{self.kernel_size} s{self.stride} "
            f"p{self.padding} d{self.dilation} g{self.groups}{' +bias' if self.bias else ''} "
            f"{str(self.dtype).removeprefix('torch.')} {self.device} {fmt}"
        )


def fold_key(conv: nn.Conv2d) -> FoldKey:
    """The :class:`FoldKey` of ``conv``."""
    padding = conv.padding if isinstance(conv.padding, str) else tuple(conv.padding)
    return FoldKey(
        in_channels=conv.in_channels,
        out_channels=conv.out_channels,
        kernel_size=tuple(conv.kernel_size),
        stride=tuple(conv.stride),
        padding=padding,
        dilation=tuple(conv.dilation),
        groups=conv.groups,
        bias=conv.bias is not None,
        padding_mode=conv.padding_mode,
        dtype=conv.weight.dtype,
        device=str(conv.weight.device),
        channels_last=conv.weight.dim() == 4
        and not conv.weight.is_contiguous()
        and conv.weight.is_contiguous(memory_format=torch.channels_last),
    )


@dataclass(frozen=True)
class FoldProbe:
    """What :func:`probe_live_fold` measured for one :class:`FoldKey`.

    ``errors`` / ``unfolded_errors``: largest ``|got - fp64|`` over the reference's largest
    ``|entry|`` for ``output``, ``grad_input``, ``grad_weight`` (and ``grad_bias``), of the fold
    and of the unfolded layer in the key's dtype; ``inf`` where the fold raised.
    """

    key: FoldKey
    errors: dict[str, float]
    unfolded_errors: dict[str, float]
    tolerance: float
    failure: str | None = field(default=None)

    @property
    def worst(self) -> float:
        return max(self.errors.values())

    @property
    def ok(self) -> bool:
        return self.failure is None and self.worst <= self.tolerance


def _relative_error(got: torch.Tensor, ref: torch.Tensor) -> float:
    diff = (got.double() - ref).abs().max()
    if not bool(torch.isfinite(diff)):
        return float("inf")
    return float(diff / ref.abs().max().clamp_min(torch.finfo(torch.float64).tiny))


def _probe_layers(key: FoldKey) -> tuple[nn.Conv2d, nn.BatchNorm2d, torch.Tensor, torch.Tensor]:
    """An fp64 convolution of ``key``'s geometry, an eval-mode BatchNorm far from the identity,
    an input and an upstream gradient, all drawn from a fixed seed on the CPU."""
    gen = torch.Generator().manual_seed(0)
    # Weights drawn below; torch's own init of 2.4M fp64 weights would cost more than the probe.
    conv: nn.Conv2d = nn.utils.skip_init(  # type: ignore[no-untyped-call]
        nn.Conv2d,
        key.in_channels,
        key.out_channels,
        key.kernel_size,
        key.stride,
        key.padding,
        key.dilation,
        key.groups,
        key.bias,
        key.padding_mode,
        dtype=torch.float64,
    )
    bn = nn.BatchNorm2d(key.out_channels, dtype=torch.float64).eval()
    norm: Any = bn  # running statistics are Optional in the stubs; present in eval mode
    with torch.no_grad():
        for tensor in (conv.weight, *([conv.bias] if conv.bias is not None else [])):
            tensor.copy_(torch.randn(tensor.shape, generator=gen, dtype=torch.float64) * 0.2)
        channels = key.out_channels
        norm.running_mean.copy_(torch.randn(channels, generator=gen, dtype=torch.float64) * 0.3)
        norm.running_var.copy_(torch.rand(channels, generator=gen, dtype=torch.float64) + 0.5)
        bn.weight.copy_(torch.rand(channels, generator=gen, dtype=torch.float64) + 0.5)
        bn.bias.copy_(torch.randn(channels, generator=gen, dtype=torch.float64) * 0.2)
    # Two images, a few output positions per axis, unequal sides (a transposition shows).
    span = [conv.dilation[i] * (conv.kernel_size[i] - 1) + 1 for i in range(2)]
    size = (span[0] + 3 * conv.stride[0], span[1] + 4 * conv.stride[1])
    x = torch.randn(2, key.in_channels, *size, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        out_shape = bn(conv(x)).shape
    grad = torch.randn(out_shape, generator=gen, dtype=torch.float64)
    return conv, bn, x, grad


def _run_probe(
    conv: nn.Conv2d,
    bn: nn.Module,
    x: torch.Tensor,
    grad: torch.Tensor,
    forward: Callable[[nn.Conv2d, nn.Module, torch.Tensor], torch.Tensor],
) -> dict[str, torch.Tensor]:
    conv.zero_grad(set_to_none=True)
    x = x.detach().requires_grad_(True)
    out = forward(conv, bn, x)
    torch.autograd.backward(out, grad.to(out.dtype))
    assert x.grad is not None and conv.weight.grad is not None
    got = {"output": out.detach(), "grad_input": x.grad, "grad_weight": conv.weight.grad}
    if conv.bias is not None and conv.bias.grad is not None:
        got["grad_bias"] = conv.bias.grad
    return got


def _unfolded(conv: nn.Conv2d, bn: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return bn(conv(x))


def probe_live_fold(key: FoldKey, fold_forward: FoldForward = live_fold_forward) -> FoldProbe:
    """Run ``fold_forward`` once on a small random layer of ``key`` and compare it with the
    unfolded layer in fp64 (uncached; :func:`live_fold_probe` is the cached one).

    The fold and the unfolded layer run in ``key``'s dtype, on its device, with channels-last
    weights and input where ``key`` says so, gradients enabled and autocast off. Spatial size and
    batch (2) are the probe's own: the kernels' choice can depend on them too, so this checks the
    layer's geometry and dtype, not every activation size.
    """
    tolerance = LIVE_FOLD_TOLERANCE.get(key.dtype, LIVE_FOLD_TOLERANCE[torch.bfloat16])
    weight_format = torch.channels_last if key.channels_last else torch.contiguous_format
    errors: dict[str, float] = {}
    unfolded_errors: dict[str, float] = {}
    device_type = torch.device(key.device).type
    with (
        torch.inference_mode(False),
        torch.enable_grad(),
        torch.autocast(device_type, enabled=False),
    ):
        ref_conv, ref_bn, x64, grad64 = _probe_layers(key)
        reference = _run_probe(ref_conv, ref_bn, x64, grad64, _unfolded)
        conv = copy.deepcopy(ref_conv).to(key.device, key.dtype)
        conv = conv.to(memory_format=weight_format)
        bn = copy.deepcopy(ref_bn).to(key.device, key.dtype)
        # Activations arrive in either layout (a 1x1 weight is both), so both are probed.
        for fmt in (torch.contiguous_format, torch.channels_last):
            x = x64.to(key.device, key.dtype).contiguous(memory_format=fmt)
            grad = grad64.to(key.device, key.dtype).contiguous(memory_format=fmt)
            unfolded = _run_probe(conv, bn, x, grad, _unfolded)
            try:
                folded = _run_probe(conv, bn, x, grad, fold_forward)
            except (RuntimeError, ValueError, TypeError) as err:  # no such fold on the backend
                infinite = dict.fromkeys(reference, float("inf"))
                return FoldProbe(key, infinite, unfolded_errors, tolerance, failure=repr(err))
            for name, ref in reference.items():
                unfolded_errors[name] = max(
                    unfolded_errors.get(name, 0.0), _relative_error(unfolded[name], ref)
                )
                if name not in folded:
                    return FoldProbe(
                        key, errors, unfolded_errors, tolerance, failure=f"no {name} from the fold"
                    )
                errors[name] = max(errors.get(name, 0.0), _relative_error(folded[name], ref))
    return FoldProbe(key, errors, unfolded_errors, tolerance)


@functools.cache
def live_fold_probe(key: FoldKey) -> FoldProbe:
    """:func:`probe_live_fold` of ``key`` with the library's fold, measured once per process
    and per key; a failed probe logs a WARNING (once), a passed one a DEBUG line."""
    result = probe_live_fold(key)
    worst_unfolded = max(result.unfolded_errors.values())
    if result.ok:
        logger.debug(
            "live BatchNorm fold probe passed for %s: error %.2g (unfolded %.2g, tolerance %.0e)",
            key,
            result.worst,
            worst_unfolded,
            result.tolerance,
        )
    else:
        logger.warning(
            "live BatchNorm fold is WRONG on this machine for %s (torch %s): errors %s against "
            "fp64 (unfolded layer: %.2g, tolerance %.0e)%s; such layers keep their unfolded "
            "BatchNorm (correct, slower)",
            key,
            torch.__version__,
            {k: float(f"{v:.3g}") for k, v in result.errors.items()},
            worst_unfolded,
            result.tolerance,
            f", fold raised {result.failure}" if result.failure else "",
        )
    return result


_PASS_THROUGH: dict[type, type] = {}


def _pass_through_class(cls: type) -> type:
    """A subclass of BatchNorm class ``cls`` whose forward returns its input (cached)."""
    if cls not in _PASS_THROUGH:

        def forward(self: nn.Module, x: torch.Tensor) -> torch.Tensor:
            return x

        _PASS_THROUGH[cls] = type(f"LiveFolded{cls.__name__}", (cls,), {"forward": forward})
    return _PASS_THROUGH[cls]


def live_fold_frozen_batchnorm(
    module: nn.Module, probe: bool | Callable[[FoldKey], FoldProbe] = True
) -> int:
    """Fold every ``FrozenBatchNorm2d`` after a convolution on the fly, in place, keeping every
    parameter, buffer and state-dict key (see the module docstring). Trainable BatchNorms are
    left alone. Returns the number of folded pairs; undo with :func:`unfold_live_batchnorm`.

    Each pair is folded only where ``probe`` finds the fold correct for its convolution on this
    machine (``True``: :func:`live_fold_probe`, cached per :class:`FoldKey`; or any callable
    ``FoldKey -> FoldProbe``); the others keep their unfolded BatchNorm. ``probe=False`` folds
    without probing.
    """
    check = live_fold_probe if probe is True else probe or None
    folded = 0
    probed: dict[FoldKey, FoldProbe] = {}
    refused: dict[FoldKey, int] = {}
    for parent, conv_name, bn_name in conv_bn_pairs(module):
        conv, bn = getattr(parent, conv_name), getattr(parent, bn_name)
        if type(conv) is not nn.Conv2d or type(bn).__name__ != _FROZEN_NAME:
            continue
        if check is not None:
            key = fold_key(conv)
            if key not in probed:
                probed[key] = check(key)
            if not probed[key].ok:
                refused[key] = refused.get(key, 0) + 1
                continue
        conv.__class__ = LiveFoldedConv2d
        object.__setattr__(conv, "_folded_bn", (bn,))
        bn.__class__ = _pass_through_class(type(bn))
        folded += 1
    fresh = [key for key in probed if key not in _REPORTED]
    if fresh or refused:
        _REPORTED.update(fresh)
        logger.info(
            "live BatchNorm fold: %d pairs folded, %d kept unfolded; probed %d layer shapes on "
            "this machine (worst fold error %.2g)%s",
            folded,
            sum(refused.values()),
            len(probed),
            max(p.worst for p in probed.values()),
            "; probe failed for " + "; ".join(f"{n} x {k}" for k, n in refused.items())
            if refused
            else "",
        )
    return folded


# Keys whose probe a summary line has already reported (the line is logged once per key).
_REPORTED: set[FoldKey] = set()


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
def live_folded_batchnorm(
    module: nn.Module,
    enabled: bool = True,
    probe: bool | Callable[[FoldKey], FoldProbe] = True,
) -> Iterator[int]:
    """Context manager: :func:`live_fold_frozen_batchnorm` on entry (if ``enabled``; ``probe``
    as there), undone on exit; yields the number of folded pairs."""
    count = live_fold_frozen_batchnorm(module, probe) if enabled else 0
    try:
        yield count
    finally:
        if count:
            unfold_live_batchnorm(module)
