"""Fixtures of the ACT tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from tactile_zoo.data import make_synthetic_episodes

#: Blank frames at the start of the synthetic episodes (the tactile background).
NUM_BG = 6


@pytest.fixture()
def torch_single_thread(one_thread: None) -> None:
    """The shared ``one_thread`` fixture (tests/conftest.py) under the name the ACT tests use.

    Kept so ``usefixtures("torch_single_thread")`` in the test modules keeps working until they
    switch to ``one_thread``; it adds nothing of its own.
    """


@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two recorded synthetic grasps of 30 steps: cameras wrist and side (24x32 RGB), DIGITs
    left and right (64x48 BGR), 8-D state and action, ``NUM_BG`` blank tactile frames."""
    root = tmp_path_factory.mktemp("act_episodes")
    make_synthetic_episodes(
        root, 2, length=30, camera_hw=(24, 32), tactile_hw=(64, 48), num_blank_frames=NUM_BG
    )
    return root
