"""The gel's indentation from what MuJoCo gives: a footprint, a normal force and a shear force.

MuJoCo's soft-contact penetration scales with the contact's effective mass, not with force, so
it cannot serve as a force gauge; ``<tactile>`` gives only *where* the object overlaps the gel
(and its relief there), the solver's contact force *how hard*. :class:`GelModel` turns the two
into the indentation the DIGIT shader renders, with three physical ingredients:

1. **A crowned gel.** A DIGIT's elastomer is not flat: tacto models it as a spherical cap
   (``R = 0.1 m`` in its DIGIT configuration). A flat plate therefore touches the centre first
   and the contact patch grows with force instead of covering the gel at once.
2. **A Winkler foundation** of stiffness ``k`` (Pa/m) under that crown: pressure ``k * d`` at
   an indentation ``d``. The approach ``delta`` of the object solves
   ``k * a * sum(max(0, delta - gap)) = F`` (``gap``: crown plus the object's relief from the
   footprint, ``a``: a taxel's area), exactly, by sorting the gaps. On a crown the force grows
   as ``delta**2`` (``F = pi k R delta**2`` for a flat plate), stiffer than linear: depth,
   contact area and rim slope keep growing over the tasks' whole force range and never
   saturate.
3. **Shear.** A tangential load drags the gel's surface by ``u = F_t / k_t``. The elastomer is
   nearly incompressible, so the dragged layer (thickness ``h``) piles up where the surface
   displacement falls off ahead of the contact and sinks behind it:
   ``w = -(h / 2) * div(u * s)``, ``s`` the normalised pressure (``d / delta``). This is what
   lets a grasped peg's press onto a platen show in the frames although the grip force (the
   normal load) does not change.

The same incompressibility raises a lip around any indentation: the volume pressed out from
under the contact bulges up just outside it (``lip_gain`` of the nearby indentation, within
``lip_width``, never above the object's surface). The lip is what gives a real DIGIT imprint its
rim; it is returned as negative indentation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .scene import GEL_HALF, TAXEL_GRID


@dataclass
class GelModel:
    """Indentation of a DIGIT gel on its taxel grid.

    Attributes:
        stiffness: Winkler foundation stiffness ``k`` (Pa/m).
        crown_radius: Radius of the gel's spherical crown ``R`` (m).
        shear_stiffness: Tangential stiffness of the gel's surface ``k_t`` (N/m).
        thickness: Elastomer thickness ``h`` (m), for the shear pile-up.
        max_shear: Largest surface drag (m): beyond it the contact slides.
        lip_gain: Height of the lip around a contact per unit of nearby indentation.
        lip_width: Width (1 sigma, m) over which the lip spreads from the contact's edge.
        half: Gel half-extents (normal, across, along) in m; the grid spans across x along.
        grid: Taxel grid ``(rows along the finger, columns across)``.
    """

    stiffness: float = 3.3e8
    crown_radius: float = 0.1
    shear_stiffness: float = 2.0e3
    thickness: float = 0.003
    max_shear: float = 0.005
    lip_gain: float = 0.5
    lip_width: float = 0.8e-3
    half: tuple[float, float, float] = GEL_HALF
    grid: tuple[int, int] = (TAXEL_GRID[1], TAXEL_GRID[0])
    _crown: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("stiffness", "crown_radius", "shear_stiffness", "thickness"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"GelModel: {name} must be > 0, got {getattr(self, name)!r}")
        rows, cols = self.grid
        z = np.linspace(-self.half[2], self.half[2], rows)
        y = np.linspace(-self.half[1], self.half[1], cols)
        self._pitch = (float(z[1] - z[0]), float(y[1] - y[0]))
        self._area = self._pitch[0] * self._pitch[1]
        self._crown = ((z[:, None] ** 2 + y[None, :] ** 2) / (2 * self.crown_radius)).astype(
            np.float64
        )

    @property
    def taxel_area(self) -> float:
        return self._area

    def approach(self, gap: np.ndarray, force: float) -> float:
        """The object's approach ``delta`` (m) that makes the foundation carry ``force``:
        ``k * a * sum(max(0, delta - gap)) == force`` over the finite ``gap`` entries."""
        g = np.sort(gap[np.isfinite(gap)].ravel())
        if g.size == 0 or force <= 0:
            return 0.0
        target = force / (self.stiffness * self._area)
        # With the n smallest gaps in contact, delta = (target + sum(g[:n])) / n; the right n
        # is the last one whose delta still reaches g[n-1].
        n = np.arange(1, g.size + 1)
        delta = (target + np.cumsum(g)) / n
        k = int(np.nonzero(delta >= g)[0][-1])
        return float(delta[k])

    def indentation(
        self,
        penetration: np.ndarray,
        normal_force: float,
        shear: tuple[float, float] = (0.0, 0.0),
    ) -> np.ndarray:
        """Indentation per taxel (m, float32, ``grid`` shape; negative where the lip rises
        above the gel's rest surface).

        Args:
            penetration: ``(rows, cols)`` overlap from ``<tactile>`` (m): the footprint and the
                object's relief within it (the deepest taxel is the object's nearest point).
            normal_force: Normal force on the gel (N).
            shear: Tangential force on the gel's surface along the rows and along the columns
                (N), in the directions of increasing row and column index.
        """
        pen = np.asarray(penetration, dtype=np.float64)
        if pen.shape != tuple(self.grid):
            raise ValueError(
                f"GelModel.indentation: expected penetration {tuple(self.grid)}, got {pen.shape}"
            )
        touched = pen > 0
        if normal_force <= 0 or not touched.any():
            return np.zeros(self.grid, np.float32)
        relief = np.where(touched, pen.max() - pen, np.inf)
        gap = relief + self._crown
        gap -= gap[touched].min()
        delta = self.approach(gap, normal_force)
        d = np.clip(delta - gap, 0.0, None)
        if delta <= 0:
            return np.zeros(self.grid, np.float32)
        if shear[0] or shear[1]:
            u = np.asarray(shear, dtype=np.float64) / self.shear_stiffness
            norm = float(np.hypot(*u))
            if norm > self.max_shear:
                u *= self.max_shear / norm
            # w = -(h/2) div(u s): incompressible pile-up ahead of the drag, sink-in behind.
            s = d / delta
            ds_rows, ds_cols = np.gradient(s, *self._pitch)
            d = np.clip(d - 0.5 * self.thickness * (u[0] * ds_rows + u[1] * ds_cols), 0.0, None)
        spread = cv2.GaussianBlur(
            d,
            (0, 0),
            sigmaX=self.lip_width / self._pitch[1],
            sigmaY=self.lip_width / self._pitch[0],
        )
        # The lip rises where nothing presses, at most up to the object's surface.
        room = np.where(np.isfinite(gap), np.clip(gap - delta, 0.0, None), np.inf)
        lip = np.where(d > 0, 0.0, np.minimum(self.lip_gain * spread, room))
        return (d - lip).astype(np.float32)
