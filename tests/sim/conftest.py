"""The sim tests need mujoco and franky-sim's model (the ``[sim]`` extra); without them they
are skipped."""

from __future__ import annotations

import importlib.util

import pytest

if importlib.util.find_spec("mujoco") is None:
    pytest.skip("mujoco (the [sim] extra) is not installed", allow_module_level=True)
if importlib.util.find_spec("franky_sim") is None:
    pytest.skip("franky-sim (the [sim] extra) is not installed", allow_module_level=True)
