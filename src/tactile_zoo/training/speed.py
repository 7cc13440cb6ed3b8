"""The runtime's speed settings, applied the same way to every task: the optimiser
implementation, the weights' memory format and the opt-in ``torch.compile``.

- :func:`build_adamw`: ``torch.optim.AdamW`` with ``fused=True`` where torch has the fused kernel
  for the parameters' device (CPU and CUDA in torch >= 2.4), else ``foreach=True`` (one kernel
  per parameter group and operation instead of a Python loop over parameters).
- :func:`to_channels_last`: 4-D weights channels-last (``RunConfig.channels_last``).
- :func:`folded_frozen_batchnorm`: frozen BatchNorms folded into their convolutions while the
  task trains (``RunConfig.fold_frozen_bn``; :mod:`tactile_zoo.layers.batchnorm`).
- :func:`compile_model`: ``torch.compile`` of the module the runtime calls
  (``RunConfig.compile``).

Each is a pure function of the module and the device, so a benchmark can set up the very step
the runtime runs (``train_step`` in ``benchmarks/cases.py`` does).
"""

from __future__ import annotations

import contextlib
import logging
import shutil
from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch import nn

from ..layers.batchnorm import live_folded_batchnorm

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
