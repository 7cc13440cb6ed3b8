"""Fixtures of the ACT tests."""

from __future__ import annotations

import pytest


@pytest.fixture()
def torch_single_thread(one_thread: None) -> None:
    """The shared ``one_thread`` fixture (tests/conftest.py) under the name the ACT tests use.

    Kept so ``usefixtures("torch_single_thread")`` in the test modules keeps working until they
    switch to ``one_thread``; it adds nothing of its own.
    """
