"""USB-C-like insertion with an uncertain in-hand pose: the task and its scripted experts.

The paper's USB-C task (the plug's pose in the grasp varies per episode; the port is fixed) in
a form where touch is necessary. :class:`Insertion` hides the plug's offset along the gels'
width (world x, across the fingers): the plug floats between the open fingers at a seeded
offset, the fingers close on it, and the hole in the socket is narrower than the offset range.

- The grasp is symmetric (a box plug between two coupled fingers), so the finger opening is
  the same at every offset; the plug is light, so its weight's lever does not bend the arm.
- The plug is coloured like the gels and sits between them; what a camera sees of it is its
  tip below the fingertips, a few pixels at most (the leak audit measures it).
- The gels see it: the imprint of the plug's face lies where the plug is on the gel; its
  intensity-weighted centroid across the DIGIT frame moves 16 pixels per millimetre.

Stages: ``initialisation`` the plug is over the socket, above it; ``grasp`` both gels hold it
(not slipped); ``task_attempt`` the plug touches the socket; ``task_completion`` the plug's
bottom is ``depth`` inside the hole without the plug ever pressing the socket's face with more
than ``jam`` N (a misaligned plug pushed onto the port's rim jams it: one attempt, as on the
robot); ``task_termination`` at the end the plug is still inserted, released, and the hand
is clear above it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._gl import import_mujoco
from .physics import GelTouch, contact_normal
from .scene import GEL_HALF, TABLE_CENTRE, Scene
from .task_base import GRIP_STEPS, Task, _free_joint_qpos


@dataclass
class Insertion(Task):
    """Insert a grasped plug into a socket's hole; the plug's offset in the grasp is hidden.

    Attributes:
        offset: Half-range of the plug's hidden offset across the gels (m), uniform.
        clearance: Gap between the plug and the hole's walls along x, each side (m).
        depth: How far the plug's bottom must go below the socket's top (m).
        jam: Largest allowed plug-socket normal force before the plug is in the hole (N).
        jitter: Half-range of the socket's random placement (m; the cameras show it).
    """

    offset: float = 0.003
    clearance: float = 0.0006
    depth: float = 0.006
    jam: float = 2.0
    jitter: float = 0.02
    horizon: int = 150 + GRIP_STEPS
    name: str = field(init=False, default="Insertion")
    hidden: str = field(init=False, default="offset")
    hidden_log: bool = field(init=False, default=False)

    #: Plug half-extents (x across the gels, y the closing axis, z) (m) and its mass (kg).
    PLUG = (0.004, 0.006, 0.016)
    PLUG_MASS = 0.005
    #: Finger opening the hand holds the plug with (m).
    HOLD_WIDTH = 0.0
    #: The socket: a block with a rectangular hole; half-extents (m) and top height.
    SOCKET = (0.025, 0.025, 0.015)
    HOLE_DEPTH = 0.012
    SOCKET_XY = (TABLE_CENTRE[0] - 0.05, 0.0)
    #: Where the episode starts: the TCP this far from the socket (y, z) (m).
    START = (0.08, 0.09)
    GEL_RGBA = (0.75, 0.75, 0.8, 1.0)
    #: Stiff plug and socket contacts (time constant 2x the physics step): MuJoCo's default
    #: soft contact lets a light plug sink a millimetre into a wall at 1 N, past the rim.
    _STIFF = {"solref": [0.004, 1.0], "solimp": [0.99, 0.99, 0.001, 0.5, 2.0]}

    @property
    def hole_half(self) -> tuple[float, float]:
        return self.PLUG[0] + self.clearance, self.PLUG[1] + 0.001

    @property
    def top(self) -> float:
        return 2 * self.SOCKET[2]

    def add_objects(self, spec: Any) -> None:
        mj = import_mujoco()
        sx, sy, sz = self.SOCKET
        hx, hy = self.hole_half
        base = spec.worldbody.add_body(name="socket", pos=[*self.SOCKET_XY, 0.0])
        box = mj.mjtGeom.mjGEOM_BOX
        rgba = [0.2, 0.2, 0.22, 1.0]
        bottom = self.top - self.HOLE_DEPTH
        base.add_geom(
            name="socket_base",
            type=box,
            size=[sx, sy, bottom / 2],
            pos=[0, 0, bottom / 2],
            rgba=rgba,
            **self._STIFF,
        )
        wall = self.HOLE_DEPTH / 2
        zc = bottom + wall
        # Four walls around the hole: two along y spanning the full width, two along x between.
        for name, size, pos in (
            ("socket_px", [(sx - hx) / 2, sy, wall], [(sx + hx) / 2, 0, zc]),
            ("socket_nx", [(sx - hx) / 2, sy, wall], [-(sx + hx) / 2, 0, zc]),
            ("socket_py", [hx, (sy - hy) / 2, wall], [0, (sy + hy) / 2, zc]),
            ("socket_ny", [hx, (sy - hy) / 2, wall], [0, -(sy + hy) / 2, zc]),
        ):
            base.add_geom(name=name, type=box, size=size, pos=pos, rgba=rgba, **self._STIFF)
        self._add_shroud(spec)
        body = spec.worldbody.add_body(name="plug", pos=[0.3, 0.3, self.PLUG[2]])
        body.add_freejoint(name="plug_free")
        body.add_geom(
            name="plug",
            type=box,
            size=list(self.PLUG),
            mass=self.PLUG_MASS,
            rgba=list(self.GEL_RGBA),
            friction=[1.5, 0.005, 0.0001],
            **self._STIFF,
        )

    #: The shroud (hand frame: x towards the cameras, z down the fingers): x of its plate (m),
    #: half-width across the closing axis, and the span above (+) and below (-) the TCP.
    SHROUD_X = 0.0085
    SHROUD_HALF_Y = 0.012
    SHROUD_SPAN = (0.03, -0.0225)
    #: The TCP site's height in the hand frame (:func:`~tactile_zoo.sim.scene.build_scene`).
    _TCP_IN_HAND = 0.0584 + 0.0445

    def _add_shroud(self, spec: Any) -> None:
        """A plate on the hand between the plug and the cameras, drawn but never touched.

        It stands in for what a real grasp hides (the fingers and the DIGITs' housings around
        the plug): both cameras look at the hand from the +x side, along the offset, and
        without it the wrist camera shows where the plug's face and tip are (the leak audit's
        camera probe reached R^2 0.74)."""
        mj = import_mujoco()
        top, bottom = self.SHROUD_SPAN
        spec.body("hand").add_geom(
            name="shroud",
            type=mj.mjtGeom.mjGEOM_BOX,
            size=[0.0005, self.SHROUD_HALF_Y, (top - bottom) / 2],
            pos=[self.SHROUD_X, 0.0, self._TCP_IN_HAND - (top + bottom) / 2],
            rgba=[0.25, 0.25, 0.27, 1.0],
            contype=0,
            conaffinity=0,
            mass=0.0,
            density=0.0,
        )

    def bind(self, scene: Scene) -> None:
        mj, m = import_mujoco(), scene.model
        self._socket = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "socket"))
        self._socket_geoms = [
            int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, f"socket_{s}"))
            for s in ("base", "px", "nx", "py", "ny")
        ]
        self._plug_body = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "plug"))
        self._plug_geom = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "plug"))
        self._plug_qadr = _free_joint_qpos(m, self._plug_body)

    def reset(self, scene: Scene, data: Any, rng: np.random.Generator) -> None:
        super().reset(scene, data, rng)
        xy = np.asarray(self.SOCKET_XY) + rng.uniform(-self.jitter, self.jitter, size=2)
        scene.model.body_pos[self._socket, :2] = xy
        d = float(rng.uniform(-self.offset, self.offset))
        self.params = {"offset": d}
        self._max_jam = 0.0
        self._inserted = False

    def socket_xy(self, scene: Scene) -> np.ndarray:
        """The hole's centre (what the cameras show)."""
        return scene.model.body_pos[self._socket, :2].copy()

    def in_hand_start(self, scene: Scene) -> tuple[np.ndarray, float]:
        xy = self.socket_xy(scene)
        tcp = [xy[0], xy[1] + self.START[0], self.top + self.START[1]]
        return np.array(tcp), self.HOLD_WIDTH

    def place_in_hand(self, data: Any, tcp: np.ndarray) -> None:
        # Its top level with the gels' top: the tip sticks out below the fingertips.
        z = tcp[2] + GEL_HALF[2] - self.PLUG[2]
        pos = [tcp[0] + self.params["offset"], tcp[1], z]
        data.qpos[self._plug_qadr : self._plug_qadr + 7] = [*pos, 1, 0, 0, 0]

    def in_hand_body(self) -> int:
        return self._plug_body

    #: The plug's bottom above the socket's top (m) above which a carried plug is at a
    #: decision step (:meth:`deciding`); the experts' correction begins lower.
    DECIDE_HEIGHT = 0.045

    def deciding(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> bool:
        """Whether this is one of the leak audit's decision steps: both gels hold the plug
        (1 N or more) and it is carried high above the socket, where a policy must know the
        offset but has not yet had to act on it. Uses the solver's forces: the audit may look,
        the audited policy may not."""
        held = all(self._plug_geom in t.geoms and t.normal > 1.0 for t in touch.values())
        return held and self.plug_bottom(data) > self.top + self.DECIDE_HEIGHT

    def plug_bottom(self, data: Any) -> float:
        return float(data.xpos[self._plug_body][2] - self.PLUG[2])

    def socket_force(self, scene: Scene, data: Any) -> float:
        return contact_normal(scene.model, data, [self._plug_geom], self._socket_geoms)

    def contact_force(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> float:
        """The gels' grip on the plug (mean normal force, N): at the leak audit's decision
        steps the plug is carried high above the socket, where :meth:`socket_force` (what
        the jam limit is on) is 0."""
        return float(np.mean([t.normal for t in touch.values()])) if touch else 0.0

    def update(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> None:
        super().update(scene, data, touch)
        plug = data.xpos[self._plug_body]
        hole = self.socket_xy(scene)
        in_hand = self._held(scene, data, touch, self._plug_body, self._plug_geom)
        force = self.socket_force(scene, data)
        bottom = self.plug_bottom(data)
        inside = bottom < self.top - 1e-3 and bool(
            (np.abs(plug[:2] - hole) < np.asarray(self.hole_half)).all()
        )
        if not inside:
            self._max_jam = max(self._max_jam, force)
        inserted = bottom <= self.top - self.depth and inside
        tcp = data.site_xpos[scene.tcp_site]
        self._mark("initialisation", np.linalg.norm(tcp[:2] - hole) < 0.01 and bottom > self.top)
        self._mark("grasp", in_hand)
        self._mark("task_attempt", force > 0.05 or inside)
        self._mark("task_completion", inserted and self._max_jam <= self.jam)
        if self._step >= self.horizon:
            released = not any(self._plug_geom in t.geoms for t in touch.values())
            clear = tcp[2] - GEL_HALF[2] > plug[2] + self.PLUG[2] + 0.01
            self.info = {
                "max_jam_force": self._max_jam,
                "plug_bottom": bottom - self.top,
                "plug_dx": float(plug[0] - hole[0]),
                "inserted": float(inserted),
            }
            self._mark("task_termination", inserted and released and clear)
