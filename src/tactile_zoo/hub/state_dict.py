"""Reading state dicts safely and loading them strictly, with one error that lists everything.

Pickles (``.pth``, ``.pt``, ``.ckpt``, ``.bin``) are read only with
``torch.load(weights_only=True)``; safetensors files directly. A file that cannot be read
(truncated, empty, another format) is a :class:`CheckpointFormatError` naming it, a truncated
pickle diagnosed as such rather than as one holding Python objects. :func:`load_state_dict_strict`
collects missing keys, unexpected keys and shape mismatches into one
:class:`CheckpointMismatchError`, and refuses NaN/inf weights unless ``allow_non_finite``.
"""

from __future__ import annotations

import logging
import pickle
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file
from torch import nn

logger = logging.getLogger(__name__)

StateDict = dict[str, torch.Tensor]


class CheckpointMismatchError(RuntimeError):
    """A state dict does not match a module: lists missing, unexpected and mis-shaped keys."""

    def __init__(
        self,
        source: str,
        missing: list[str],
        unexpected: list[str],
        mismatched: list[tuple[str, tuple[int, ...], tuple[int, ...]]],
    ) -> None:
        self.missing = missing
        self.unexpected = unexpected
        self.mismatched = mismatched
        parts = [f"strict load of {source} failed:"]
        if missing:
            parts.append(f"  {len(missing)} missing key(s): {_abbrev(missing)}")
        if unexpected:
            parts.append(f"  {len(unexpected)} unexpected key(s): {_abbrev(unexpected)}")
        if mismatched:
            shown = [f"{k}: checkpoint {tuple(c)} vs model {tuple(m)}" for k, c, m in mismatched]
            parts.append(f"  {len(mismatched)} shape mismatch(es): {_abbrev(shown)}")
        super().__init__("\n".join(parts))


class CheckpointFormatError(ValueError):
    """A checkpoint file cannot be read safely or has an unknown layout."""


def _abbrev(items: list[str], limit: int = 25) -> str:
    head = ", ".join(items[:limit])
    return head if len(items) <= limit else f"{head}, ... (+{len(items) - limit} more)"


def read_safetensors(path: str | Path) -> StateDict:
    """The tensors of a safetensors file, on the CPU.

    Raises:
        CheckpointFormatError: the file is truncated, empty or not safetensors (naming it).
    """
    try:
        return load_file(str(path), device="cpu")
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointFormatError(
            f"{path} is not a readable safetensors file (truncated, empty or another format): {err}"
        ) from err


def torch_load_weights_only(path: str | Path) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU, its failures diagnosed.

    Raises:
        CheckpointFormatError: the file pickles Python objects beyond tensors, or it is
            truncated or damaged (each named as such, with the file).
    """
    try:
        return torch.load(str(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        if "weights only load failed" not in str(err).lower():
            raise _damaged(path, err) from err
        raise CheckpointFormatError(
            f"{path} cannot be read with torch.load(weights_only=True): it pickles Python objects "
            "beyond tensors (optimizer state, configs). tactile_zoo never unpickles arbitrary "
            "code; use the released .safetensors file instead, or re-save only the state dict. "
            f"Underlying error: {str(err).splitlines()[0]}"
        ) from err
    except (RuntimeError, OSError, EOFError, KeyError, ValueError, struct.error) as err:
        # What torch's zip and legacy readers raise on a cut-off or overwritten file.
        raise _damaged(path, err) from err


def _damaged(path: str | Path, err: BaseException) -> CheckpointFormatError:
    detail = (str(err).splitlines() or [""])[0] or type(err).__name__
    size = Path(path).stat().st_size if Path(path).is_file() else 0
    return CheckpointFormatError(
        f"{path} is truncated or damaged ({size} bytes; not a complete torch.save file): "
        f"{type(err).__name__}: {detail}"
    )


def read_state_dict(path: str | Path) -> StateDict:
    """Read a flat ``{key: tensor}`` state dict from a safetensors or pickle checkpoint.

    Pickles (``.pth``, ``.pt``, ``.ckpt``, ``.bin``) are read only with
    ``torch.load(weights_only=True)``, which refuses arbitrary Python objects. A Lightning-style
    ``{"state_dict": ...}`` wrapper is unwrapped.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CheckpointFormatError: the file cannot be read safely or holds no state dict.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint file not found: {path}")
    if path.suffix == ".safetensors":
        return read_safetensors(path)
    return unwrap_state_dict(torch_load_weights_only(path), str(path))


def unwrap_state_dict(obj: object, source: str) -> StateDict:
    """Return the tensor mapping inside ``obj`` (a state dict or ``{"state_dict": ...}``)."""
    if isinstance(obj, Mapping) and "state_dict" in obj and isinstance(obj["state_dict"], Mapping):
        obj = obj["state_dict"]
    if not isinstance(obj, Mapping) or not obj:
        raise CheckpointFormatError(f"{source} holds no state dict (got {type(obj).__name__})")
    non_tensors = [k for k, v in obj.items() if not isinstance(v, torch.Tensor)]
    if non_tensors:
        raise CheckpointFormatError(
            f"{source}: expected a mapping of tensors, found non-tensor entries {_abbrev(non_tensors)}"
        )
    return {str(k): v for k, v in obj.items()}


def load_state_dict_strict(
    module: nn.Module,
    state_dict: Mapping[str, torch.Tensor],
    *,
    strict: bool = True,
    source: str = "checkpoint",
    allow_non_finite: bool = False,
) -> None:
    """Load ``state_dict`` into ``module``; with ``strict`` any discrepancy raises.

    Unlike ``nn.Module.load_state_dict(strict=True)``, shape mismatches are collected with the
    key lists, so one error names everything that is wrong. With ``strict=False`` matching
    entries load and the discrepancies are logged as a warning. Floating-point entries holding
    NaN or inf are refused (a diverged or damaged checkpoint would otherwise load silently and
    drive a robot with NaN) unless ``allow_non_finite``.

    Raises:
        CheckpointMismatchError: ``strict`` and keys are missing, unexpected or mis-shaped.
        CheckpointFormatError: NaN/inf weights and not ``allow_non_finite``.
    """
    expected = module.state_dict()
    missing = sorted(set(expected) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(expected))
    mismatched = [
        (k, tuple(state_dict[k].shape), tuple(expected[k].shape))
        for k in sorted(set(expected) & set(state_dict))
        if tuple(state_dict[k].shape) != tuple(expected[k].shape)
    ]
    if missing or unexpected or mismatched:
        err = CheckpointMismatchError(source, missing, unexpected, mismatched)
        if strict:
            raise err
        logger.warning("%s (loading the matching entries because strict=False)", err)
    bad = {k for k, _, _ in mismatched}
    loadable = {k: v for k, v in state_dict.items() if k in expected and k not in bad}
    if not allow_non_finite:
        check_finite_weights(loadable, source)
    module.load_state_dict(loadable, strict=False)


def check_finite_weights(state_dict: Mapping[str, torch.Tensor], source: str) -> None:
    """Refuse floating-point entries of ``state_dict`` that hold NaN or inf.

    Raises:
        CheckpointFormatError: naming ``source``, the bad keys and how many entries each has.
    """
    bad = []
    for key, value in state_dict.items():
        if isinstance(value, torch.Tensor) and (value.is_floating_point() or value.is_complex()):
            count = int((~torch.isfinite(value)).sum())
            if count:
                bad.append(f"{key} ({count} of {value.numel()})")
    if bad:
        raise CheckpointFormatError(
            f"{source}: {len(bad)} weight tensor(s) hold NaN/inf values: {_abbrev(bad)}. The "
            "checkpoint is damaged or from a diverged run; pass allow_non_finite=True to load "
            "it anyway"
        )
