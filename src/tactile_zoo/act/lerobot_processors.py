"""LeRobot 0.4.4 processor files <-> the normalisation statistics of a tactile_zoo ACT policy.

LeRobot's ACT normalises in two processor pipelines saved beside the weights:
``policy_preprocessor.json`` (rename -> add batch dim -> device -> ``normalizer_processor``)
and ``policy_postprocessor.json`` (``unnormalizer_processor`` -> device), each normalizer with a
``.safetensors`` state file of flat ``"<feature>.<stat>"`` tensors. Every feature is normalised
by the mode of its type (``norm_map``): ``MEAN_STD`` ``(x - mean) / (std + eps)``, un-normalised
as ``x * std + mean``; ``MIN_MAX`` / ``QUANTILES`` / ``QUANTILE10`` map ``[lo, hi]`` to
``[-1, 1]`` (a zero span counts as ``eps``); ``IDENTITY``, or no stats for the key, passes the
value through. Each is an affine ``(x - m) / s``, which is what the policy's ``state_*`` /
``action_*`` buffers hold. :mod:`tactile_zoo.act.lerobot` uses this module; it is not public API.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from ..constants import ACTION_KEY, CAMERA_PREFIX, IMAGENET_MEAN, IMAGENET_STD, STATE_KEY
from ..hub import CheckpointFormatError, read_safetensors

PREPROCESSOR_CONFIG = "policy_preprocessor.json"
POSTPROCESSOR_CONFIG = "policy_postprocessor.json"
NORMALIZER, UNNORMALIZER = "normalizer_processor", "unnormalizer_processor"
#: The other steps LeRobot's ACT pipelines hold; none changes a value we compare.
_PRE_STEPS = ("rename_observations_processor", "to_batch_processor", "device_processor")
_POST_STEPS = ("device_processor",)
#: The modes written: tactile_zoo's own normalisation is mean/std.
NORM_MAP = {"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"}
_SPAN_MODES = {
    "MIN_MAX": ("min", "max"),
    "QUANTILES": ("q01", "q99"),
    "QUANTILE10": ("q10", "q90"),
}
#: LeRobot's normalizer default, written by :func:`write_processors`.
EPS = 1e-8
_IMAGENET_ATOL = 1e-6

#: Local path of a file of the policy folder, by name (a download for hub repositories).
Fetch = Callable[[str], Path]
Stats = dict[str, dict[str, torch.Tensor]]


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object from ``path``; ``CheckpointFormatError`` naming the file otherwise."""
    try:
        value = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointFormatError(f"{path} is not valid JSON: {err}") from err
    if not isinstance(value, dict):
        raise CheckpointFormatError(f"{path}: expected a JSON object")
    return value


def _steps(fetch: Fetch, name: str, known: tuple[str, ...]) -> list[dict[str, Any]]:
    steps = read_json(fetch(name)).get("steps")
    if not isinstance(steps, list):
        raise CheckpointFormatError(f"{name}: expected a 'steps' list")
    for i, step in enumerate(steps):
        registry = step.get("registry_name")
        if registry not in known:
            raise CheckpointFormatError(
                f"{name}: step {i} {registry!r} is not one tactile_zoo can represent (known: "
                f"{list(known)})"
            )
        rename = step.get("config", {}).get("rename_map")
        if registry == "rename_observations_processor" and rename:
            raise CheckpointFormatError(
                f"{name}: step {i} renames observations {rename}; tactile_zoo reads the "
                "feature names as they are"
            )
    return steps


@dataclass
class _Normalizer:
    """One LeRobot (un)normalizer step: its modes, eps and statistics (float64)."""

    norm_map: dict[str, str]
    features: dict[str, str]
    stats: Stats
    eps: float
    keys: set[str] | None

    @classmethod
    def read(cls, fetch: Fetch, step: Mapping[str, Any]) -> _Normalizer:
        cfg = step.get("config", {})
        flat = read_safetensors(fetch(step["state_file"])) if step.get("state_file") else {}
        stats: Stats = {}
        for flat_key, tensor in flat.items():
            key, stat = flat_key.rsplit(".", 1)
            stats.setdefault(key, {})[stat] = tensor.double()
        keys = cfg.get("normalize_observation_keys")
        return cls(
            norm_map={str(k): str(v) for k, v in cfg.get("norm_map", {}).items()},
            features={k: str(v["type"]) for k, v in cfg.get("features", {}).items()},
            stats=stats,
            eps=float(cfg.get("eps", EPS)),
            keys=None if keys is None else set(keys),
        )

    def affine(self, key: str, *, inverse: bool) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``(m, s)`` such that LeRobot's transform of ``key`` is ``(x - m) / s`` (``inverse``:
        the un-normalisation ``x * s + m``), or ``None`` where the value passes through."""
        kind = self.features.get(key)
        mode = self.norm_map.get(kind or "", "IDENTITY")
        skipped = self.keys is not None and key not in self.keys and kind != "ACTION"
        stats = self.stats.get(key)
        if kind is None or mode == "IDENTITY" or stats is None or skipped:
            return None
        if mode == "MEAN_STD":
            mean, std = stats["mean"], stats["std"]
            return mean, std if inverse else std + self.eps
        if mode not in _SPAN_MODES:
            raise CheckpointFormatError(f"normalisation mode {mode!r} of {key!r} is unknown")
        lo, hi = (stats[s] for s in _SPAN_MODES[mode])
        span = torch.where(hi - lo == 0, torch.full_like(lo, self.eps), hi - lo)
        return lo + span / 2, span / 2


def _check_cameras(norm: _Normalizer, cameras: tuple[str, ...]) -> None:
    imagenet = torch.tensor(IMAGENET_MEAN).double(), torch.tensor(IMAGENET_STD).double()
    for cam in cameras:
        key = CAMERA_PREFIX + cam
        found = norm.affine(key, inverse=False)
        if found is not None and all(
            torch.allclose(v.flatten(), ref, atol=_IMAGENET_ATOL, rtol=0)
            for v, ref in zip(found, imagenet, strict=True)
        ):
            continue
        shown = (
            "none"
            if found is None
            else [[round(x, 6) for x in v.flatten().tolist()] for v in found]
        )
        raise CheckpointFormatError(
            f"{PREPROCESSOR_CONFIG}: camera {key!r} is normalised with (mean, std) = {shown} "
            f"(VISUAL mode {norm.norm_map.get('VISUAL', 'IDENTITY')}); tactile_zoo's observation "
            "encoder applies ImageNet's statistics, so only checkpoints trained with them "
            "(LeRobot's dataset.use_imagenet_stats=True, the default) can be represented"
        )


def read_statistics(
    fetch: Fetch, cameras: tuple[str, ...], state_dim: int, action_dim: int
) -> tuple[Stats, float]:
    """``set_normalization`` statistics from the processors and the ``std_floor`` that leaves
    them unclipped (the processors' ``eps``, or the smallest positive scale if below).

    State uses the preprocessor's normalisation (``std + eps`` for ``MEAN_STD``), action the
    postprocessor's un-normalisation (``std``), which is what inference applies.

    Raises:
        CheckpointFormatError: an unknown step or mode, a camera not normalised with ImageNet's
            statistics, or training-target action statistics that differ from the output ones.
    """
    pre_steps = _steps(fetch, PREPROCESSOR_CONFIG, (*_PRE_STEPS, NORMALIZER))
    post_steps = _steps(fetch, POSTPROCESSOR_CONFIG, (UNNORMALIZER, *_POST_STEPS))
    pre = [_Normalizer.read(fetch, s) for s in pre_steps if s["registry_name"] == NORMALIZER]
    post = [_Normalizer.read(fetch, s) for s in post_steps if s["registry_name"] == UNNORMALIZER]
    if len(pre) != 1 or len(post) != 1:
        raise CheckpointFormatError(
            f"expected one {NORMALIZER} in {PREPROCESSOR_CONFIG} and one {UNNORMALIZER} in "
            f"{POSTPROCESSOR_CONFIG}, found {len(pre)} and {len(post)}"
        )
    norm, unnorm = pre[0], post[0]
    _check_cameras(norm, cameras)
    stats: Stats = {}
    for key, dim, affine in (
        (STATE_KEY, state_dim, norm.affine(STATE_KEY, inverse=False)),
        (ACTION_KEY, action_dim, unnorm.affine(ACTION_KEY, inverse=True)),
    ):
        mean, std = affine if affine is not None else (torch.zeros(dim), torch.ones(dim))
        stats[key] = {"mean": mean.flatten().float(), "std": std.flatten().float()}
    targets = norm.affine(ACTION_KEY, inverse=False)
    if targets is not None and not all(
        torch.allclose(a.flatten().float(), b, rtol=1e-5, atol=1e-6)
        for a, b in zip(targets, stats[ACTION_KEY].values(), strict=True)
    ):
        raise CheckpointFormatError(
            f"the action statistics of {PREPROCESSOR_CONFIG} (training targets) and "
            f"{POSTPROCESSOR_CONFIG} (outputs) differ; a tactile_zoo policy keeps one set"
        )
    if not (norm.eps > 0 and unnorm.eps > 0):
        raise CheckpointFormatError(
            f"normalizer eps must be positive, got {norm.eps} and {unnorm.eps}"
        )
    scales = [float(s["std"][s["std"] > 0].min()) for s in stats.values() if (s["std"] > 0).any()]
    return stats, min([norm.eps, unnorm.eps, *scales])


def _state_file(kind: str, index: int, registry: str) -> str:
    return f"policy_{kind}_step_{index}_{registry}.safetensors"


def write_processors(
    directory: Path,
    features: Mapping[str, Any],
    outputs: Mapping[str, Any],
    cameras: tuple[str, ...],
    stats: Mapping[str, Mapping[str, torch.Tensor]],
) -> None:
    """Write both pipelines as LeRobot's ACT builds them (``MEAN_STD`` everywhere, ImageNet
    statistics for the cameras, ``stats`` for state and action, used as written)."""
    flat = {}
    for cam in cameras:
        flat[f"{CAMERA_PREFIX}{cam}.mean"] = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
        flat[f"{CAMERA_PREFIX}{cam}.std"] = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    for key, entry in stats.items():
        for stat in ("mean", "std"):
            flat[f"{key}.{stat}"] = entry[stat].detach().cpu().float().contiguous()

    def normalizer(registry: str, feats: Mapping[str, Any], state_file: str) -> dict[str, Any]:
        config = {"eps": EPS, "features": dict(feats), "norm_map": dict(NORM_MAP)}
        return {"registry_name": registry, "config": config, "state_file": state_file}

    device = {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}}
    pre_file = _state_file("preprocessor", 3, NORMALIZER)
    post_file = _state_file("postprocessor", 0, UNNORMALIZER)
    pipelines = {
        PREPROCESSOR_CONFIG: {
            "name": "policy_preprocessor",
            "steps": [
                {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
                {"registry_name": "to_batch_processor", "config": {}},
                device,
                normalizer(NORMALIZER, {**features, **outputs}, pre_file),
            ],
        },
        POSTPROCESSOR_CONFIG: {
            "name": "policy_postprocessor",
            "steps": [normalizer(UNNORMALIZER, outputs, post_file), device],
        },
    }
    for name, pipeline in pipelines.items():
        (directory / name).write_text(json.dumps(pipeline, indent=2) + "\n")
    for state_file in (pre_file, post_file):
        save_file(flat, str(directory / state_file))
