"""Vase wiping: the paper's second wiping task, on a curved surface of varying curvature.

:class:`VaseWipe` is :class:`~tactile_zoo.sim.tasks.Wipe` on a vase lying on its side (a
horizontal cylinder, its axis along the fingers' closing axis) instead of a flat board. The
stain is a band of patches across the vase's crown; the sponge wipes it in strokes that run
over the curve, so the press must follow a surface that falls away on both sides, more
steeply the smaller the vase.

- The vase's radius changes per episode (``radius``). A camera sees it, so both scripted
  experts read it (:meth:`VaseWipe.seen_surface_height`) and follow the curve it gives.
- Its height is hidden, as the board's is in ``Wipe``: the crown lies ``height`` from its
  nominal place (the cylinder stands in the table by more than that), so a press depth that
  is right on one vase is too shallow or too deep on the next. Touch gives the contact.
- A patch is wiped when the sponge's contact with the vase passes over it pressing inside the
  force window. The sponge is flat, so over the curve it touches along one line: its edge
  nearest the crown, or the crown itself while that lies under it.

Stages as in ``Wipe``: ``initialisation`` the sponge is over the stain, above the crown;
``grasp`` both gels hold it; ``task_attempt`` it presses the vase over the stain (> 0.5 N);
``task_completion`` ``coverage`` of the patches wiped; ``task_termination`` at the end it is
off the vase, still in the hand, and the force never exceeded ``crush``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._gl import import_mujoco
from .scene import TABLE_CENTRE, Scene
from .task_base import Task, _shrink_geom
from .tasks import Wipe


@dataclass
class VaseWipe(Wipe):
    """Wipe a stain band off a vase's curved crown; the vase's height is hidden.

    Attributes:
        radius: Range of the vase's radius (m), uniform; a camera sees it.
        height: Range of the crown's offset from :attr:`NOMINAL_TOP` (m), uniform; hidden.
        coverage: Fraction of the stain's patches that must be wiped.
        crush: Largest allowed sponge-vase normal force (N).
        jitter: Half-range of the stain's random placement along the vase's axis (m).
    """

    radius: tuple[float, float] = (0.05, 0.09)
    height: tuple[float, float] = (-0.006, 0.006)
    jitter: float = 0.015
    name: str = field(init=False, default="VaseWipe")
    hidden: str = field(init=False, default="vase_height")

    #: The crown's nominal height above the table (m): the vase shows this much of itself.
    NOMINAL_TOP = 0.02
    SURFACE = "vase"
    #: Half-length of the vase along its axis (world y) (m).
    HALF_LENGTH = 0.06
    #: Where the vase's crown lies on the table (world xy).
    BOARD_XY = (TABLE_CENTRE[0] - 0.05, 0.0)
    #: Stain patches (along the curve, along the axis) and the band's half-extents (m): along
    #: the curve as world x of its ends from the crown, along the axis as in ``Wipe``.
    CELLS = (8, 5)
    STAIN = (0.024, 0.015)
    #: How close (m, along x) the sponge's contact line must pass a patch's centre to wipe it.
    REACH = 0.004

    def add_objects(self, spec: Any) -> None:
        mj = import_mujoco()
        # Compiled at the largest radius: each episode only shrinks it (the collision phases
        # keep the compiled bounds, which contain a smaller cylinder).
        r = self.radius[1]
        vase = spec.worldbody.add_body(
            name=self.SURFACE, pos=[*self.BOARD_XY, self.NOMINAL_TOP - r], mocap=True
        )
        vase.add_geom(
            name=self.SURFACE,
            type=mj.mjtGeom.mjGEOM_CYLINDER,
            size=[r, self.HALF_LENGTH, 0],
            quat=[np.sqrt(0.5), np.sqrt(0.5), 0, 0],  # its axis along world y
            rgba=[0.55, 0.7, 0.85, 1],
            friction=[0.2, 0.005, 0.0001],
        )
        # The patches compiled where the largest vase puts them, off the body's frame: a geom
        # compiled in its body's frame is drawn there whatever its position is set to later.
        self._add_stain_and_sponge(spec, [*self.BOARD_XY, self.NOMINAL_TOP - r], self._on_curve(r))

    def _on_curve(self, r: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each patch's position and orientation on a vase of radius ``r``, relative to its
        axis: on the surface, tilted to lie flat on it (patch ``(i, j)`` at ``i * ny + j``)."""
        nx, ny = self.CELLS
        hx, hy = self.STAIN[0] / nx, self.STAIN[1] / ny
        placed = []
        for i in range(nx):
            angle = float(np.arcsin((-self.STAIN[0] + (2 * i + 1) * hx) / r))
            for j in range(ny):
                pos = (r + 0.0005) * np.array([np.sin(angle), 0.0, np.cos(angle)])
                pos[1] = -self.STAIN[1] + (2 * j + 1) * hy
                placed.append((pos, np.array([np.cos(angle / 2), 0, np.sin(angle / 2), 0])))
        return placed

    #: This episode's vase radius (m; a camera sees it).
    vase_radius: float = field(init=False, default=0.06)

    def reset(self, scene: Scene, data: Any, rng: np.random.Generator) -> None:
        Task.reset(self, scene, data, rng)  # not Wipe's: the vase places its own
        m = scene.model
        r = float(rng.uniform(*self.radius))
        self.vase_radius = r
        self.board_top = self.NOMINAL_TOP + float(rng.uniform(*self.height))
        _shrink_geom(m, self._board, 0, r, self.radius[1])
        centre = [*self.BOARD_XY, self.board_top - r]
        data.mocap_pos[self._board_mocap] = centre
        y = self.BOARD_XY[1] + float(rng.uniform(-self.jitter, self.jitter))
        data.mocap_pos[self._mocap] = [self.BOARD_XY[0], y, centre[2]]
        for g, (pos, quat) in zip(self._cells, self._on_curve(r), strict=True):
            m.geom_pos[g], m.geom_quat[g] = pos, quat
        self._cell_xy = m.geom_pos[self._cells, :2].copy()
        self._restore_stain(m, np.array([self.BOARD_XY[0], y]))
        self.params = {
            "stain_y": y,
            "vase_radius": r,
            "vase_height": self.board_top,
        }

    def seen_surface_height(self, x: float) -> float:
        """The height (m) at which a flat sponge centred at world ``x`` first touches the vase,
        as a camera sees it: on the nominal crown height, at this episode's radius."""
        return self.NOMINAL_TOP - self._drop(self._contact_offset(x))

    def _contact_offset(self, x: float) -> float:
        """How far (m, along x) from the crown the sponge centred at ``x`` touches the vase."""
        return max(0.0, abs(x - self.BOARD_XY[0]) - self.SPONGE[0])

    def _drop(self, dx: float) -> float:
        """How far (m) the vase's surface lies below its crown at ``dx`` from it along x."""
        r = self.vase_radius
        dx = min(dx, r)
        return float(r - np.sqrt(r * r - dx * dx))

    def _under(self, sponge: np.ndarray) -> np.ndarray:
        # The contact line: the crown while it lies under the sponge, else the sponge's edge
        # nearest to it.
        side = np.sign(sponge[0] - self.BOARD_XY[0])
        line = self.BOARD_XY[0] + side * self._contact_offset(float(sponge[0]))
        cells = self._cell_xy + self._stain_xy
        along = np.abs(cells[:, 0] - line) <= self.REACH
        across = np.abs(cells[:, 1] - sponge[1]) <= self.SPONGE[1]
        return along & across
