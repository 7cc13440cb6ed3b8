"""Embeddings of a tactile encoder (and a CLIP fusion's projection) over an episode folder.

Each row of :class:`FrameEmbeddings` is one tactile frame of one sensor of one episode: the
encoder's tokens mean-pooled (``pooled``), the same after a CLIP fusion's tactile projection
(``projected``: the projection is linear and per token, so projecting the pooled tokens equals
pooling the projected ones), and the frame's contact magnitude (the mean absolute
background-subtracted pixel change, the paper's real-data stand-in for contact force).

Frames go through the encoder's own preprocessing (:func:`tactile_zoo.transforms.for_encoder`)
with the episode's background (the mean of its first ``num_background_frames`` frames), as in
training. ``temporal=False`` feeds frame-stacking encoders (Sparsh) ``[t, t]`` instead of
``[t, t - stride]``: Fig. 4's comparison.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..data import list_episodes, read_episode
from ..hub.config_check import saved_config
from ..registry import create_encoder, create_fusion
from ..transforms import for_encoder
from ..transforms.steps import estimate_background
from ..validation import close_paths_hint

logger = logging.getLogger(__name__)


@dataclass
class FrameEmbeddings:
    """Per-frame embeddings; row ``i`` is frame ``frame[i]`` of ``sensor[i]`` in ``episode[i]``.

    Attributes:
        pooled: ``(N, D)`` mean-pooled encoder tokens.
        projected: ``(N, D')`` after the CLIP projection, or ``None`` without a CLIP fusion.
        contact: ``(N,)`` mean absolute background-subtracted change of the raw frame (0..255).
    """

    episode: list[str]
    sensor: list[str]
    frame: np.ndarray
    pooled: np.ndarray
    projected: np.ndarray | None
    contact: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)

    def save(self, path: str | Path) -> Path:
        """An ``.npz`` of the arrays (``episode`` / ``sensor`` as string arrays)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {
            "episode": np.array(self.episode),
            "sensor": np.array(self.sensor),
            "frame": self.frame,
            "pooled": self.pooled,
            "contact": self.contact,
        }
        if self.projected is not None:
            arrays["projected"] = self.projected
        np.savez(path, **arrays)
        return path


def _eval(module: object) -> nn.Module:
    if not isinstance(module, nn.Module):  # registry components are modules
        raise TypeError(f"expected a torch module, got {type(module).__name__}")
    return module.eval()


def load_encoder(source: str | Path, *, seed: int | None = None) -> nn.Module:
    """A tactile encoder from a saved folder (an encoder export, or a CLIP export's
    ``tactile_encoder/``) or a registry name (random weights).

    ``seed`` builds the folder's architecture with fresh random weights instead of loading them
    (the untrained baseline of a probe), seeded for reproducibility.
    """
    path = Path(source)
    if path.is_dir() and (path / "tactile_encoder").is_dir():
        path = path / "tactile_encoder"
    config = saved_config(path) if path.is_dir() else None
    if config is None:
        if path.exists():
            raise ValueError(f"{path}: not a saved tactile encoder folder (config.json + weights)")
        if len(path.parts) > 1:  # a registry name is one word: this was meant as a folder
            raise FileNotFoundError(
                f"encoder {str(source)!r}: no such folder{close_paths_hint(path)}; expected a "
                "saved encoder folder (an export) or a registered encoder name"
            )
        if seed is not None:
            torch.manual_seed(seed)
        return _eval(create_encoder(str(source)))
    if config.get("kind") != "encoder":
        raise ValueError(f"{path}: holds a {config.get('kind')!r}, expected a tactile encoder")
    if seed is not None:
        torch.manual_seed(seed)
        encoder = create_encoder(config["name"], **config.get("kwargs", {}))
    else:
        encoder = create_encoder(config["name"], checkpoint=path)
    return _eval(encoder)


def load_fusion(source: str | Path) -> nn.Module:
    """A fusion from a saved folder (a CLIP export's ``fusion/``, or the export itself)."""
    path = Path(source)
    if (path / "fusion").is_dir():
        path = path / "fusion"
    config = saved_config(path)
    if config is None or config.get("kind") != "fusion":
        raise ValueError(f"{path}: not a saved fusion folder (config.json + weights)")
    return _eval(create_fusion(config["name"], checkpoint=path))


def projection_of(fusion: nn.Module | None) -> nn.Module | None:
    """The tactile projection of a CLIP fusion (its ``proj``), or ``None``."""
    if fusion is None:
        return None
    proj = getattr(fusion, "proj", None)
    if not isinstance(proj, nn.Module):
        raise ValueError(
            f"{type(fusion).__name__}: has no tactile projection (only CLIP fusions have one)"
        )
    return proj


def _episodes(source: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(source, (str, Path)):
        path = Path(source)
        paths = [path] if path.is_file() else list_episodes(path)
    else:
        paths = [Path(p) for p in source]
    if not paths:
        raise FileNotFoundError(f"{source}: no episode files")
    return paths


@torch.no_grad()
def embed_episodes(
    encoder: nn.Module,
    episodes: str | Path | Sequence[str | Path],
    *,
    fusion: nn.Module | None = None,
    sensors: Sequence[str] | None = None,
    num_background_frames: int = 50,
    temporal: bool = True,
    batch_size: int = 32,
    every: int = 1,
) -> FrameEmbeddings:
    """Embed every tactile frame of ``episodes`` (a folder, one file, or a list of files).

    Args:
        encoder: A tactile encoder (its ``input_spec`` picks the preprocessing).
        fusion: A CLIP fusion whose projection gives ``projected``.
        sensors: Tactile streams to embed (default: every stream of each episode).
        num_background_frames: Leading frames averaged into each stream's background.
        temporal: For frame-stacking encoders, ``[t, t - stride]`` (``True``) or ``[t, t]``.
        batch_size: Frames per encoder forward.
        every: Keep every ``every``-th frame (the background and stacking still see every
            frame); neighbouring frames are nearly identical, and preprocessing full-size
            DIGIT frames dominates the cost.
    """
    if every < 1:
        raise ValueError(f"every: expected a positive frame step, got {every}")
    proj = projection_of(fusion)
    was_training = encoder.training
    encoder.eval()
    names: list[str] = []
    sensor_col: list[str] = []
    frames_col: list[np.ndarray] = []
    pooled: list[torch.Tensor] = []
    contact: list[np.ndarray] = []
    try:
        for path in _episodes(episodes):
            ep = read_episode(path)
            streams = list(sensors) if sensors is not None else list(ep.tactile)
            missing = [s for s in streams if s not in ep.tactile]
            if missing:
                raise ValueError(f"{path}: no tactile stream {missing} (has {list(ep.tactile)})")
            pipeline = for_encoder(
                encoder,  # type: ignore[arg-type]
                color_order=ep.tactile_color_order,
                num_background_frames=num_background_frames,
            )
            for sensor in streams:
                raw = ep.tactile[sensor]
                background = estimate_background(raw, num_background_frames)
                keep = np.arange(0, len(raw), every)
                if temporal:  # only the kept frames and their stacked partners are processed
                    x = pipeline.process_at(raw, keep, background)
                else:
                    x = pipeline(raw[keep], background)
                for start in range(0, len(x), batch_size):
                    tokens = encoder(x[start : start + batch_size])
                    pooled.append(tokens.float().mean(dim=1))
                change = np.abs(raw[keep].astype(np.float32) - background)
                contact.append(change.mean(axis=(1, 2, 3)))
                names += [path.stem] * len(keep)
                sensor_col += [sensor] * len(keep)
                frames_col.append(keep)
    finally:
        encoder.train(was_training)
    pooled_t = torch.cat(pooled)
    projected = proj(pooled_t).numpy() if proj is not None else None
    return FrameEmbeddings(
        episode=names,
        sensor=sensor_col,
        frame=np.concatenate(frames_col),
        pooled=pooled_t.numpy(),
        projected=projected,
        contact=np.concatenate(contact),
    )


__all__ = [
    "FrameEmbeddings",
    "embed_episodes",
    "load_encoder",
    "load_fusion",
    "projection_of",
]
