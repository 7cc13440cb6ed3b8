"""Contact forces read from the solver: what the gels feel and what objects push on each other."""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._gl import import_mujoco
from .scene import Scene


@dataclass(frozen=True)
class GelTouch:
    """What one gel feels in one step.

    Attributes:
        normal: Total normal force pressing on the gel (N).
        force: Total contact force on the gel in world coordinates (3,), N (what the gel
            pushes on the touched objects, negated: the force the objects exert on the finger).
        geoms: Ids of the geoms touching the gel.
    """

    normal: float
    force: np.ndarray
    geoms: frozenset[int]


def _contact_world_force(mj: Any, model: Any, data: Any, i: int, out: np.ndarray) -> np.ndarray:
    mj.mj_contactForce(model, data, i, out)
    frame = data.contact.frame[i].reshape(3, 3)
    return frame.T @ out[:3]


def gel_touch(scene: Scene, data: Any) -> dict[str, GelTouch]:
    """Sensor name -> :class:`GelTouch` from the contacts of ``data``."""
    mj = import_mujoco()
    model = scene.model
    ncon = data.ncon
    geoms = data.contact.geom[:ncon]
    buf = np.zeros(6)
    out = {}
    for sensor, gel in scene.gels.items():
        normal, total, touched = 0.0, np.zeros(3), set()
        for i in np.nonzero((geoms == gel).any(axis=1))[0]:
            f_world = _contact_world_force(mj, model, data, int(i), buf)
            normal += float(buf[0])
            g1, g2 = geoms[i]
            # The contact frame's normal points from geom1 to geom2; the force acts on geom2.
            total += f_world if g2 == gel else -f_world
            touched.add(int(g2 if g1 == gel else g1))
        out[sensor] = GelTouch(normal, total, frozenset(touched))
    return out


def contact_normal(
    model: Any, data: Any, geoms_a: Collection[int], geoms_b: Collection[int]
) -> float:
    """Total normal force (N) between any geom of ``geoms_a`` and any of ``geoms_b``."""
    mj = import_mujoco()
    ncon = data.ncon
    if ncon == 0:
        return 0.0
    pairs = data.contact.geom[:ncon]
    a, b = np.isin(pairs, list(geoms_a)), np.isin(pairs, list(geoms_b))
    hits = np.nonzero((a[:, 0] & b[:, 1]) | (a[:, 1] & b[:, 0]))[0]
    buf = np.zeros(6)
    total = 0.0
    for i in hits:
        mj.mj_contactForce(model, data, int(i), buf)
        total += float(buf[0])
    return total
