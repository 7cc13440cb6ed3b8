"""Fixtures of the ACT tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture()
def torch_single_thread() -> Iterator[None]:
    """Run tiny models on one intra-op thread.

    The test machines share two cores between several pytest processes; with two OpenMP
    threads per process the oversubscription made tiny forwards 10x slower than one thread.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
