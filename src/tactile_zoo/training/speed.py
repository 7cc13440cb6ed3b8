"""The runtime's speed settings, applied the same way to every task: the optimiser
implementation, the weights' memory format and the opt-in ``torch.compile``.

- :func:`resolve_amp`: ``RunConfig.amp`` to an autocast dtype, bf16 only where the CPU or
  GPU has it natively and this machine computes it right.
- :func:`build_adamw`: ``torch.optim.AdamW`` with ``fused=True`` where torch has the fused kernel
  for the parameters' device (CPU and CUDA in torch >= 2.4), else ``foreach=True`` (one kernel
  per parameter group and operation instead of a Python loop over parameters).
- :func:`to_channels_last`: 4-D weights channels-last (``RunConfig.channels_last``).
- :func:`folded_frozen_batchnorm`: frozen BatchNorms folded into their convolutions while the
  task trains (``RunConfig.fold_frozen_bn``; :mod:`tactile_zoo.layers.batchnorm`).
- :func:`compile_model`: ``torch.compile`` of the module the runtime calls
  (``RunConfig.compile``).
- :func:`guarded_narrow_convs`: strided convolutions whose input is one column wide run in fp32
  under CPU bf16 autocast, where :func:`cpu_bf16_narrow_conv_ok` finds this machine's oneDNN
  computing their weight gradients wrong.

Each is a pure function of the module and the device, so a benchmark can set up the very step
the runtime runs (``train_step`` in ``benchmarks/cases.py`` does).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import shutil
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import torch
from torch import nn

from ..layers.batchnorm import live_folded_batchnorm
from ..layers.patchify import BF16_CORRECT_RTOL, bf16_patch_conv_broken

logger = logging.getLogger(__name__)


def build_adamw(param_groups: Iterable[Any], **defaults: Any) -> torch.optim.AdamW:
    """``torch.optim.AdamW(param_groups, **defaults)``, fused where torch supports it for the
    parameters' device, else the foreach implementation.

    Raises:
        ValueError: ``defaults`` names ``fused`` or ``foreach`` (the runtime chooses them).
    """
    chosen = {"fused", "foreach"} & set(defaults)
    if chosen:
        raise ValueError(f"build_adamw chooses the implementation itself; drop {sorted(chosen)}")
    groups: list[Any] = list(param_groups)  # parameter tensors or AdamW group dicts
    try:
        return torch.optim.AdamW(groups, fused=True, **defaults)
    except (RuntimeError, ValueError) as err:
        # torch refuses fused for devices (or dtypes) without the kernel at construction.
        logger.debug("fused AdamW unavailable (%s); using foreach", err)
        return torch.optim.AdamW(groups, foreach=True, **defaults)


def to_channels_last(module: nn.Module) -> nn.Module:
    """``module`` with its 4-D parameters and buffers stored channels-last (in place); other
    tensors are unchanged. Convolutions then produce channels-last activations."""
    if not isinstance(module, nn.Module):
        raise TypeError(f"to_channels_last expects an nn.Module, got {type(module).__name__}")
    return module.to(memory_format=torch.channels_last)


def folded_frozen_batchnorm(
    module: nn.Module, enabled: bool = True
) -> contextlib.AbstractContextManager[int]:
    """Context manager: every frozen BatchNorm of ``module`` that follows a convolution is
    folded into it on the fly (``conv(x, W * s, b * s + t)``) until exit; the module's
    parameters, buffers and state dict are unchanged throughout. Yields the number of pairs.

    Each pair is folded only if its layer shape passes
    :func:`~tactile_zoo.layers.batchnorm.live_fold_probe` on this machine (the fold's output
    and gradients against the unfolded layer in fp64; cached per process, a failure logged once);
    the others keep their BatchNorm, which is correct and costs what ``fold_frozen_bn: false``
    costs for that layer."""
    if not isinstance(module, nn.Module):
        raise TypeError(
            f"folded_frozen_batchnorm expects an nn.Module, got {type(module).__name__}"
        )
    return live_folded_batchnorm(module, enabled)


def compile_model(module: nn.Module, device: torch.device) -> Callable[..., Any]:
    """``torch.compile(module)``; on the CPU it needs a C++ compiler (inductor builds C++).

    Raises:
        RuntimeError: on a CPU device when no C++ compiler is on ``PATH``.
    """
    if device.type == "cpu" and not any(shutil.which(c) for c in ("g++", "c++", "clang++")):
        raise RuntimeError(
            "compile: true needs a C++ compiler on the CPU (torch inductor builds C++); install "
            "g++ or set compile: false"
        )
    return torch.compile(module)


def cpu_has_native_bf16() -> bool:
    return any(
        bool(getattr(torch.cpu, name, lambda: False)())
        for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    )


def resolve_amp(mode: str, device: torch.device) -> tuple[torch.dtype | None, bool]:
    """``(autocast dtype or None, whether a GradScaler is needed)`` for ``RunConfig.amp``.

    Raises:
        ValueError: ``"fp16"`` off CUDA, or ``"bf16"`` on a device without native bf16 (a CPU
            without AVX512-BF16 / AMX, a GPU before Ampere), where torch would emulate it at a
            fraction of fp32's speed.
    """
    if mode == "fp16" and device.type != "cuda":
        raise ValueError("amp='fp16' needs a CUDA device; use amp='bf16' or 'off' on the CPU")
    if mode == "bf16" and device.type == "cpu" and not cpu_has_native_bf16():
        raise ValueError(
            "amp='bf16': this CPU has no native bf16 (neither AVX512-BF16 nor AMX), so bf16 "
            "would be emulated and slower than fp32; use amp='off' (or 'auto')"
        )
    if mode == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ValueError(
            f"amp='bf16': {torch.cuda.get_device_name(device)} has no bf16 support; use "
            "amp='fp16' or 'off' (or 'auto')"
        )
    if mode == "auto":
        if device.type == "cuda":
            mode = "bf16" if torch.cuda.is_bf16_supported() else "fp16"
        elif device.type == "cpu" and cpu_has_native_bf16():
            mode = "off" if bf16_patch_conv_broken() else "bf16"
            if mode == "off":
                logger.warning(
                    "amp=auto: this CPU's bf16 patch convolutions are wrong (torch oneDNN bug); "
                    "training in fp32"
                )
        else:
            mode = "off"
    if mode == "off":
        return None, False
    if mode == "bf16" and device.type == "cpu" and bf16_patch_conv_broken():
        logger.warning(
            "amp=bf16 on a CPU whose bf16 patch convolutions are wrong (torch oneDNN bug): "
            "ViT encoders (Sparsh, T3) will compute garbage; use amp='off'"
        )
    return (torch.bfloat16 if mode == "bf16" else torch.float16), mode == "fp16"


@functools.cache
def cpu_bf16_narrow_conv_ok() -> bool:
    """Whether bf16 autocast computes the weight gradient of a strided, padded convolution
    over a one-column input correctly on this CPU.

    On a 2-core AMD EPYC with AVX512-BF16, torch 2.14.1's oneDNN returned garbage, NaN and inf
    included, for such a gradient in about half the calls (3x3 stride 2 and 7x7 stride 2, any
    height, input width 1; width >= 2 and stride 1 were right): a ResNet's last stage sees
    that input on small images. Detected, never assumed: the gradient against fp32, repeated
    (a single call can come out right), in both memory formats.
    """
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(2, 32, 5, 1, generator=gen)
    w = torch.randn(32, 32, 3, 3, generator=gen) / 10
    g_out = torch.randn(2, 32, 3, 1, generator=gen)

    def weight_grad(x: torch.Tensor, w: torch.Tensor, bf16: bool) -> torch.Tensor:
        w = w.detach().requires_grad_()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            y = nn.functional.conv2d(x, w, stride=2, padding=1)
        (grad,) = torch.autograd.grad(y.float(), w, g_out)
        return grad

    ref = weight_grad(x.to(torch.bfloat16).float(), w.to(torch.bfloat16).float(), bf16=False)
    for fmt in (torch.channels_last, torch.contiguous_format):
        for _ in range(8):
            got = weight_grad(
                x.contiguous(memory_format=fmt), w.contiguous(memory_format=fmt), True
            )
            if not bool((got - ref).norm() <= BF16_CORRECT_RTOL * ref.norm()):  # NaN fails too
                return False
    return True


class _NarrowGuard:
    """Mixed into a convolution's class by :func:`guarded_narrow_convs`."""

    stride: tuple[int, ...]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] == 1 and x.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
            dtype = torch.get_autocast_dtype("cpu")
            with torch.autocast("cpu", enabled=False):
                return super().forward(x.float()).to(dtype)  # type: ignore[misc]
        return super().forward(x)  # type: ignore[misc]


_GUARDED: dict[type, type] = {}


def _guarded_class(cls: type) -> type:
    if cls not in _GUARDED:
        _GUARDED[cls] = type(f"NarrowGuarded{cls.__name__}", (_NarrowGuard, cls), {})
    return _GUARDED[cls]


@contextlib.contextmanager
def guarded_narrow_convs(module: nn.Module, enabled: bool = True) -> Iterator[int]:
    """Context manager: until exit, each ``Conv2d`` of ``module`` with a column stride > 1
    runs in fp32 when CPU autocast is on and its input is one column wide (``(B, C, H, 1)``),
    its output cast to the autocast dtype; other inputs are untouched. Classes are swapped in
    place, so parameters, buffers and the state dict never change. Yields the number of
    convolutions guarded (0 when not ``enabled``)."""
    swapped = []
    if enabled:
        for m in module.modules():
            if isinstance(m, nn.Conv2d) and not isinstance(m, _NarrowGuard) and m.stride[-1] > 1:
                swapped.append((m, type(m)))
                m.__class__ = _guarded_class(type(m))
    try:
        yield len(swapped)
    finally:
        for m, cls in swapped:
            m.__class__ = cls
