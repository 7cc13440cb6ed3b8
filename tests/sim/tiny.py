"""A tiny ACT policy for the simulated station (8 joint targets, one camera, two DIGITs)."""

from __future__ import annotations

from tactile_zoo.act import ACTPolicy

from ..act.tiny import station_policy


def sim_policy(camera: str | tuple[str, ...] = "wrist") -> ACTPolicy:
    """:func:`~tests.act.tiny.station_policy` on ``camera`` (one or several), a forward every
    8 steps from an action queue (as a deployed ACT can run)."""
    cameras = (camera,) if isinstance(camera, str) else camera
    return station_policy(cameras, n_action_steps=8, temporal_ensemble_coeff=None)
