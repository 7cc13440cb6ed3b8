"""The per-dimension statistics an ACT policy normalises state and actions with: checks and maps."""

from __future__ import annotations

from collections.abc import Mapping

import torch

from ..constants import ACTION_KEY, STATE_KEY
from ..validation import check_finite


def checked_stats(
    stats: Mapping[str, Mapping[str, object]], dims: Mapping[str, int], std_floor: float
) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """``{key: (mean (D,), std (D,))}`` float32 for each ``key`` of ``dims``, std floored.

    Args:
        stats: ``{key: {"mean", "std"}}`` tensors or array-likes (``EpisodeDataset.stats()``).
        dims: The expected size ``D`` of each key (state ``S``, action ``A``).
        std_floor: Lower bound applied to the standard deviations.

    Raises:
        KeyError: a key or statistic is missing.
        ValueError: wrong shape, non-finite values or negative standard deviations.
    """
    out = {}
    for key, dim in dims.items():
        if key not in stats:
            raise KeyError(
                f"normalisation stats need {STATE_KEY!r} and {ACTION_KEY!r} entries with "
                f"'mean' and 'std'; {key!r} is missing (got {sorted(stats)})"
            )
        values = []
        for stat in ("mean", "std"):
            if stat not in stats[key]:
                raise KeyError(f"normalisation stats[{key!r}] is missing {stat!r}")
            raw = stats[key][stat]
            value = torch.as_tensor(raw, dtype=torch.float32).flatten()
            if value.shape != (dim,):
                raise ValueError(
                    f"normalisation stats[{key!r}][{stat!r}]: expected shape ({dim},), got "
                    f"{tuple(torch.as_tensor(raw).shape)}"
                )
            check_finite(value, f"normalisation stats[{key!r}][{stat!r}]")
            values.append(value)
        mean, std = values
        if bool((std < 0).any()):
            raise ValueError(f"normalisation stats[{key!r}]['std'] has negative entries")
        out[key] = (mean, std.clamp_min(std_floor))
    return out


def normalize(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Dataset units -> normalised units, per dimension (the last axis)."""
    return (x - mean) / std


def unnormalize(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Normalised units -> dataset units: the inverse of :func:`normalize`."""
    return x * std + mean
