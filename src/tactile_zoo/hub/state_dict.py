"""Reading state dicts safely and loading them strictly, with one error that lists everything.

Pickles (``.pth``, ``.pt``, ``.ckpt``, ``.bin``) are read only with
``torch.load(weights_only=True)``; safetensors files directly. :func:`load_state_dict_strict`
collects missing keys, unexpected keys and shape mismatches into one
:class:`CheckpointMismatchError`.
"""

from __future__ import annotations

import logging
import pickle
from collections.abc import Mapping
from pathlib import Path

import torch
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
        return load_file(str(path), device="cpu")
    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, AttributeError) as err:
        raise CheckpointFormatError(
            f"{path} cannot be read with torch.load(weights_only=True): it pickles Python objects "
            "beyond tensors (optimizer state, configs). tactile_zoo never unpickles arbitrary "
            "code; use the released .safetensors file instead, or re-save only the state dict. "
            f"Underlying error: {str(err).splitlines()[0]}"
        ) from err
    return unwrap_state_dict(obj, str(path))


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
) -> None:
    """Load ``state_dict`` into ``module``; with ``strict`` any discrepancy raises.

    Unlike ``nn.Module.load_state_dict(strict=True)``, shape mismatches are collected with the
    key lists, so one error names everything that is wrong. With ``strict=False`` matching
    entries load and the discrepancies are logged as a warning.

    Raises:
        CheckpointMismatchError: ``strict`` and keys are missing, unexpected or mis-shaped.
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
    module.load_state_dict(loadable, strict=False)
