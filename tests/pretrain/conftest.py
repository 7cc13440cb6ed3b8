"""A small real-frame demonstration set built from ../shared/samples/digit (read in place)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from tactile_zoo.data import Episode, write_episode

T = 24
SENSORS = ("left", "right")


def _augment(frame: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    # Small shifts and gain changes: a contact seen from slightly different poses and lighting.
    dy, dx = rng.integers(-6, 7, size=2)
    shifted = np.roll(frame, (int(dy), int(dx)), axis=(0, 1)).astype(np.float32)
    gain = rng.uniform(0.9, 1.1)
    return np.clip(shifted * gain + rng.normal(0, 2, frame.shape), 0, 255).astype(np.uint8)


def build_episodes(samples: Path, n: int = 2, seed: int = 0) -> list[Episode]:
    """``n`` episodes of ``T`` steps: blank frames while open, indented frames while closed."""
    rng = np.random.default_rng(seed)
    blank = cv2.imread(str(samples / "tacto_bg_digit_240_320.jpg"))  # BGR (320, 240, 3)
    contacts = [cv2.imread(str(p)) for p in sorted(samples.glob("digit_depth_*.png"))]
    assert blank is not None and contacts and all(c is not None for c in contacts)
    episodes = []
    for _ in range(n):
        closed = np.zeros(T, dtype=bool)
        closed[6:20] = True
        tactile = {}
        for s in SENSORS:
            frames = [
                _augment(contacts[rng.integers(len(contacts))] if c else blank, rng) for c in closed
            ]
            tactile[s] = np.stack(frames)
        episodes.append(
            Episode(
                images={},
                tactile=tactile,
                qpos=rng.normal(size=(T, 8)).astype(np.float32),
                gripper_closed=closed,
                action=rng.normal(size=(T, 8)).astype(np.float32),
                task="test",
            )
        )
    return episodes


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    # The 2 cores are shared by several test processes; two intra-op threads per process then
    # spin against each other and run ~5x slower than one.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture()
def digit_episodes(digit_samples_dir: Path) -> list[Episode]:
    return build_episodes(digit_samples_dir)


@pytest.fixture()
def digit_episode_dir(digit_samples_dir: Path, tmp_path: Path) -> Path:
    root = tmp_path / "episodes"
    root.mkdir()
    for i, ep in enumerate(build_episodes(digit_samples_dir)):
        write_episode(root / f"episode_{i:06d}.hdf5", ep)
    return root
