"""The sim tasks: objects, hidden parameters, and detectors of the paper's five stages.

Each task hides a parameter that decides the outcome and that no camera can see before the
contact (:attr:`Task.hidden`): a stiffness in :class:`TouchSqueeze` and :class:`PressHold` (two
objects that look the same need different squeezes or presses), the board's height in
:class:`Wipe` (board wiping: the cameras show where the stain is, the press must stay in a force
window while wiping, on a board a few mm higher or lower than it looks) and its curved form,
:class:`~tactile_zoo.sim.vase.VaseWipe`; the in-hand offset of
:class:`~tactile_zoo.sim.insertion.Insertion`'s plug. How far each reaches
a policy outside touch is measured by :mod:`tactile_zoo.sim.audit` and
:mod:`tactile_zoo.sim.baselines` (docs/sim.md). A task tracks its stages step by step, so every
rollout yields stage-wise outcomes:

1. ``initialisation``: the robot reached its start configuration over the object;
2. ``grasp``: both gels hold the object;
3. ``task_attempt``: the contact that the task is about began;
4. ``task_completion``: the force stayed in the task's window for ``hold_steps`` steps;
5. ``task_termination``: the episode ended in the task's end state (lifted / released).

A stage counts only once the one before it did; the episode succeeds when the last one does.
Thresholds were calibrated in this simulator (its friction is about 3x below nominal).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._gl import import_mujoco
from .physics import GelTouch, contact_normal
from .scene import RIGID_GRIPPER_SERVO, TABLE_CENTRE, Scene
from .task_base import (
    GRIP_STEPS,
    Task,
    _add_free_box,
    _free_joint_qpos,
    _shrink_geom,
)
from .task_base import (
    STAGES as STAGES,  # the stage names, read from here by the tests and benchmarks
)


@dataclass
class TouchSqueeze(Task):
    """Squeeze a compliant block into a force window, hold it, then lift it.

    The block is a core with two spring-loaded side plates; the plates' stiffness (hidden,
    log-uniform in ``stiffness``) decides how far the fingers must close for a given force, so
    a closing width that is right for one block is wrong for another. Success: the per-finger
    normal force stays in ``window`` for ``hold_steps`` steps, the block ends lifted by
    ``lift`` or more, and the force never exceeded ``crush`` N.

    Touch is the only way to the force (issue 22's leak audit, docs/sim.md):

    - the hand runs the rigid finger servo (:data:`~tactile_zoo.sim.scene.RIGID_GRIPPER_SERVO`):
      at the window's force the fingers deflect by 0.024 mm, a quarter of the opening's
      resolution in the state (:data:`~tactile_zoo.sim.scene.WIDTH_RESOLUTION`), so the servo
      offset no longer measures the force;
    - the block's width is random (``half_width``), so the opening at which the fingers meet
      it, and with it the squeeze at a given opening, is unknown to the state;
    - the plates sit in a housing of the core's colour, flush with its top and ends and as
      tall as it: a camera sees one box as wide as the fingers' opening, not the plates
      sliding into the core (a 10 mm plate covers the 9 mm travel).

    Attributes:
        stiffness: Range of the plates' spring stiffness (N/m).
        half_width: Range of the core's half-width along the closing axis (m); the block's
            rest width is ``2 * (half_width + 2 * PLATE)``.
        lift: Required lift height (m).
        crush: Largest allowed per-finger normal force (N).
        jitter: Half-range of the block's random placement on the table (m).
    """

    stiffness: tuple[float, float] = (800.0, 3200.0)
    half_width: tuple[float, float] = (0.010, 0.022)
    lift: float = 0.05
    crush: float = 9.0
    jitter: float = 0.03
    name: str = field(init=False, default="TouchSqueeze")
    gripper_servo: tuple[float, float, float] | None = field(
        init=False, default=RIGID_GRIPPER_SERVO
    )
    #: This episode's rest width of the block (m; what a camera shows before the grasp).
    rest_width: float = field(init=False, default=2 * (0.012 + 2 * 0.005))

    #: Core half-extents (x, y = closing axis at its default width, z), plate half-thickness,
    #: plate travel (m; below the smallest half-width, so the plates never meet).
    CORE = (0.015, 0.012, 0.02)
    PLATE = 0.005
    TRAVEL = 0.009
    #: The plates' clearance over the table (m): they never rub on it, and the strip of core
    #: below them is thinner than a camera pixel.
    PLATE_CLEARANCE = 0.0005
    HOME_XY = (TABLE_CENTRE[0] - 0.05, 0.0)
    HOUSING_RGBA = (0.2, 0.45, 0.8, 1.0)

    def add_objects(self, spec: Any) -> None:
        mj = import_mujoco()
        cx, _, cz = self.CORE
        # Compiled at the widest: each episode only shrinks it (_shrink_geom).
        cy = self.half_width[1]
        body = spec.worldbody.add_body(name="block", pos=[*self.HOME_XY, cz])
        body.add_freejoint(name="block_free")
        body.add_geom(
            name="block_core",
            type=mj.mjtGeom.mjGEOM_BOX,
            size=[cx, cy, cz],
            mass=0.08,
            rgba=list(self.HOUSING_RGBA),
            friction=[1.0, 0.005, 0.0001],
        )
        half_clear = self.PLATE_CLEARANCE / 2
        for side, sign in (("pos", 1.0), ("neg", -1.0)):
            plate = body.add_body(
                name=f"plate_{side}", pos=[0, sign * (cy + self.PLATE), half_clear]
            )
            plate.add_joint(
                name=f"plate_{side}",
                type=mj.mjtJoint.mjJNT_SLIDE,
                axis=[0, sign, 0],
                range=[-self.TRAVEL, 0.0],
                stiffness=1000.0,
                damping=25.0,
            )
            plate.add_geom(
                name=f"plate_{side}",
                type=mj.mjtGeom.mjGEOM_BOX,
                size=[cx, self.PLATE, cz - half_clear],
                mass=0.05,
                rgba=list(self.HOUSING_RGBA),
                friction=[1.5, 0.005, 0.0001],
            )
            # Only the gels touch a plate: not the table under it, not the other plate.
            spec.add_exclude(bodyname1="world", bodyname2=f"plate_{side}")
        spec.add_exclude(bodyname1="plate_pos", bodyname2="plate_neg")

    def bind(self, scene: Scene) -> None:
        mj, m = import_mujoco(), scene.model
        self._body = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "block"))
        self._qadr = _free_joint_qpos(m, self._body)
        self._plates = [
            int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, f"plate_{s}")) for s in ("pos", "neg")
        ]
        self._plate_geoms = {
            int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, f"plate_{s}")) for s in ("pos", "neg")
        }
        self._plate_bodies = [
            int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, f"plate_{s}")) for s in ("pos", "neg")
        ]
        self._core = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "block_core"))

    def reset(self, scene: Scene, data: Any, rng: np.random.Generator) -> None:
        super().reset(scene, data, rng)
        lo, hi = np.log(self.stiffness)
        k = float(np.exp(rng.uniform(lo, hi)))
        m = scene.model
        m.jnt_stiffness[self._plates] = k
        xy = np.asarray(self.HOME_XY) + rng.uniform(-self.jitter, self.jitter, size=2)
        data.qpos[self._qadr : self._qadr + 7] = [*xy, self.CORE[2], 1, 0, 0, 0]
        half = float(rng.uniform(*self.half_width))
        _shrink_geom(m, self._core, 1, half, self.half_width[1])
        for body, sign in zip(self._plate_bodies, (1.0, -1.0), strict=True):
            m.body_pos[body, 1] = sign * (half + self.PLATE)
        self.rest_width = 2 * (half + 2 * self.PLATE)
        self.params = {"stiffness": k, "width": self.rest_width}
        self._rest_z = self.CORE[2]
        self._max_force = 0.0

    def object_position(self, data: Any) -> np.ndarray:
        return data.xpos[self._body].copy()

    def contact_force(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> float:
        return float(min(t.normal for t in touch.values()))

    def update(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> None:
        super().update(scene, data, touch)
        pos = data.xpos[self._body]
        tcp = data.site_xpos[scene.tcp_site]
        holds = [self._plate_geoms & t.geoms for t in touch.values()]
        force = min(t.normal for t in touch.values())
        self._max_force = max(self._max_force, max(t.normal for t in touch.values()))
        self._mark("initialisation", np.linalg.norm(tcp[:2] - pos[:2]) < 0.015 and tcp[2] > pos[2])
        self._mark("grasp", all(holds) and force > 1.0)
        self._mark("task_attempt", all(holds) and force >= self.window[0])
        in_window = all(holds) and self.window[0] <= force <= self.window[1]
        self._in_window = self._in_window + 1 if in_window else 0
        self._mark("task_completion", self._in_window >= self.hold_steps)
        lifted = pos[2] - self._rest_z >= self.lift and all(holds)
        if self._step >= self.horizon:
            self.info = {"lift": float(pos[2] - self._rest_z), "max_force": self._max_force}
            self._mark("task_termination", lifted and self._max_force <= self.crush)


@dataclass
class PressHold(Task):
    """Press a grasped peg onto a spring-mounted platen to a force window and hold, then lift.

    The platen's spring stiffness is hidden (log-uniform in ``stiffness``): a press depth that
    gives the right force on one platen is wrong on another. The episode starts with the peg
    in the closed hand over the platen. Success: the platen's normal force stays in ``window``
    for ``hold_steps`` steps, never exceeds ``crush``, and at the end the peg is off the platen
    and still in the hand.

    Attributes:
        stiffness: Range of the platen's spring stiffness (N/m).
        crush: Largest allowed peg-platen normal force (N).
        jitter: Half-range of the platen's random placement (m).
    """

    stiffness: tuple[float, float] = (500.0, 2000.0)
    window: tuple[float, float] = (6.0, 8.0)
    crush: float = 12.0
    horizon: int = 200 + GRIP_STEPS
    jitter: float = 0.03
    name: str = field(init=False, default="PressHold")

    PEG = (0.012, 0.01, 0.04)
    #: Finger opening the hand holds the peg with (m): 6 mm of squeeze, ~15 N per finger.
    HOLD_WIDTH = 0.006
    PLATEN = (0.04, 0.04, 0.008)
    PLATEN_XY = (TABLE_CENTRE[0] - 0.05, 0.0)
    #: Platen top height at rest (m) and travel (m).
    TOP = 0.04
    TRAVEL = 0.025

    def add_objects(self, spec: Any) -> None:
        mj = import_mujoco()
        frame = spec.worldbody.add_body(name="platen_base", pos=[*self.PLATEN_XY, 0.0])
        frame.add_geom(
            name="platen_post",
            type=mj.mjtGeom.mjGEOM_CYLINDER,
            size=[0.01, self.TOP / 2, 0],
            pos=[0, 0, self.TOP / 2 - self.PLATEN[2]],
            rgba=[0.3, 0.3, 0.3, 1],
            contype=0,
            conaffinity=0,
        )
        platen = frame.add_body(name="platen", pos=[0, 0, self.TOP - self.PLATEN[2]], gravcomp=1.0)
        platen.add_joint(
            name="platen",
            type=mj.mjtJoint.mjJNT_SLIDE,
            axis=[0, 0, 1],
            range=[-self.TRAVEL, 0.0],
            stiffness=1000.0,
            damping=20.0,
        )
        platen.add_geom(
            name="platen",
            type=mj.mjtGeom.mjGEOM_BOX,
            size=list(self.PLATEN),
            mass=0.05,
            rgba=[0.25, 0.6, 0.35, 1],
        )
        _add_free_box(
            spec,
            "peg",
            self.PEG,
            [0.3, 0.3, self.PEG[2]],
            mass=0.2,
            rgba=[0.8, 0.3, 0.3, 1],
            friction=[1.5, 0.005, 0.0001],
        )

    def bind(self, scene: Scene) -> None:
        mj, m = import_mujoco(), scene.model
        self._base = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "platen_base"))
        self._joint = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, "platen"))
        self._platen_geom = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "platen"))
        self._peg_body = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "peg"))
        self._peg_geom = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "peg"))
        self._peg_qadr = _free_joint_qpos(m, self._peg_body)

    def reset(self, scene: Scene, data: Any, rng: np.random.Generator) -> None:
        super().reset(scene, data, rng)
        lo, hi = np.log(self.stiffness)
        k = float(np.exp(rng.uniform(lo, hi)))
        scene.model.jnt_stiffness[self._joint] = k
        xy = np.asarray(self.PLATEN_XY) + rng.uniform(-self.jitter, self.jitter, size=2)
        scene.model.body_pos[self._base, :2] = xy
        self.params = {"stiffness": k}
        self._max_force = 0.0

    def in_hand_start(self, scene: Scene) -> tuple[np.ndarray, float]:
        xy = self.platen_xy(scene)
        return np.array([*xy, self.TOP + self.PEG[2] + 0.04]), self.HOLD_WIDTH

    def place_in_hand(self, data: Any, tcp: np.ndarray) -> None:
        data.qpos[self._peg_qadr : self._peg_qadr + 7] = [*tcp, 1, 0, 0, 0]

    def in_hand_body(self) -> int:
        return self._peg_body

    def platen_xy(self, scene: Scene) -> np.ndarray:
        return scene.model.body_pos[self._base, :2].copy()

    def platen_force(self, scene: Scene, data: Any) -> float:
        return contact_normal(scene.model, data, [self._peg_geom], [self._platen_geom])

    def contact_force(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> float:
        return self.platen_force(scene, data)

    def update(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> None:
        super().update(scene, data, touch)
        peg = data.xpos[self._peg_body]
        in_hand = self._held(scene, data, touch, self._peg_body, self._peg_geom)
        platen = self.platen_xy(scene)
        force = self.platen_force(scene, data)
        self._max_force = max(self._max_force, force)
        self._mark("initialisation", np.linalg.norm(peg[:2] - platen) < 0.02)
        self._mark("grasp", in_hand)
        self._mark("task_attempt", force > 0.5)
        in_window = in_hand and self.window[0] <= force <= self.window[1]
        self._in_window = self._in_window + 1 if in_window else 0
        self._mark("task_completion", self._in_window >= self.hold_steps)
        if self._step >= self.horizon:
            self.info = {
                "in_hand": bool(in_hand),
                "platen_force": force,
                "max_force": self._max_force,
            }
            self._mark(
                "task_termination", in_hand and force < 0.1 and self._max_force <= self.crush
            )


@dataclass
class Wipe(Task):
    """Wipe a stain off a board with a grasped sponge, pressing within a force window.

    Board wiping: the stain (a grid of thin patches on a low-friction board) lies somewhere
    new each episode, and only the cameras show where; each patch disappears once the sponge
    has passed over it pressing with a normal force inside ``window``. The episode starts with
    the sponge in the closed hand over the board's nominal centre. Success: at least
    ``coverage`` of the patches wiped, and at the end the sponge is off the board and still in
    the hand.

    Hidden: the board's height (its top lies ``height`` from the nominal one, uniform), so a
    press depth that is right on one board is too shallow or too deep on another; the board
    is rigid, so the window's forces are within a few mm of the contact. The hand starts at
    the same height in every episode.

    Attributes:
        coverage: Fraction of the stain's patches that must be wiped.
        crush: Largest allowed sponge-board normal force (N).
        jitter: Half-range of the stain's random placement on the board (m).
        height: Range of the board top's offset from :attr:`NOMINAL_TOP` (m).
    """

    window: tuple[float, float] = (3.0, 9.0)
    horizon: int = 200 + GRIP_STEPS
    coverage: float = 0.9
    crush: float = 15.0
    jitter: float = 0.04
    height: tuple[float, float] = (-0.008, 0.008)
    name: str = field(init=False, default="Wipe")
    hidden: str = field(init=False, default="board_height")
    hidden_log: bool = field(init=False, default=False)

    #: Sponge half-extents (x, y = closing axis, z) (m) and the finger opening holding it.
    SPONGE = (0.012, 0.01, 0.025)
    HOLD_WIDTH = 0.006
    #: Board half-extents (m): 30 mm thick, standing in the table by ``30 mm - its top``.
    BOARD = (0.1, 0.1, 0.015)
    #: The board top's nominal height above the table (m).
    NOMINAL_TOP = 0.01
    BOARD_XY = (TABLE_CENTRE[0] - 0.05, 0.0)
    #: Stain patches (nx, ny) and the stain's half-extents (m).
    CELLS = (6, 5)
    STAIN = (0.018, 0.015)
    STAIN_RGBA = (0.35, 0.2, 0.1, 1.0)
    #: The name of the surface's body and geom.
    SURFACE = "board"

    def add_objects(self, spec: Any) -> None:
        mj = import_mujoco()
        bx, by, bz = self.BOARD
        # A mocap body: each episode moves it to its hidden height (a world geom's size or
        # position cannot change after compiling: the collision phases keep the compiled
        # bounds). It is thicker than any height it is raised to, so it always stands in the
        # table, with its visible part as high as its top.
        board = spec.worldbody.add_body(
            name=self.SURFACE, pos=[*self.BOARD_XY, self.NOMINAL_TOP - bz], mocap=True
        )
        board.add_geom(
            name=self.SURFACE,
            type=mj.mjtGeom.mjGEOM_BOX,
            size=[bx, by, bz],
            rgba=[0.92, 0.92, 0.9, 1],
            friction=[0.2, 0.005, 0.0001],
        )
        self._add_stain_and_sponge(spec, [*self.BOARD_XY, 2 * bz], self._flat_cells())

    def _flat_cells(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each stain patch's position and orientation in the stain's frame, flat on the board
        (patch ``(i, j)`` at ``i * ny + j``)."""
        nx, ny = self.CELLS
        hx, hy = self.STAIN[0] / nx, self.STAIN[1] / ny
        return [
            (
                np.array([-self.STAIN[0] + (2 * i + 1) * hx, -self.STAIN[1] + (2 * j + 1) * hy, 0]),
                np.array([1.0, 0.0, 0.0, 0.0]),
            )
            for i in range(nx)
            for j in range(ny)
        ]

    def _add_stain_and_sponge(
        self, spec: Any, pos: list[float], cells: list[tuple[np.ndarray, np.ndarray]]
    ) -> None:
        """The stain (a mocap body at ``pos`` with a patch at each of ``cells``' poses) and the
        free sponge."""
        mj = import_mujoco()
        stain = spec.worldbody.add_body(name="stain", pos=pos, mocap=True)
        nx, ny = self.CELLS
        hx, hy = self.STAIN[0] / nx, self.STAIN[1] / ny
        for k, (cell_pos, cell_quat) in enumerate(cells):
            i, j = divmod(k, ny)
            stain.add_geom(
                name=f"stain_{i}_{j}",
                type=mj.mjtGeom.mjGEOM_BOX,
                size=[hx, hy, 0.0005],
                pos=list(cell_pos),
                quat=list(cell_quat),
                rgba=list(self.STAIN_RGBA),
                contype=0,
                conaffinity=0,
            )
        _add_free_box(
            spec,
            "sponge",
            self.SPONGE,
            [0.3, -0.3, self.SPONGE[2]],
            mass=0.05,
            rgba=[0.95, 0.8, 0.2, 1],
            friction=[0.2, 0.005, 0.0001],
        )

    def bind(self, scene: Scene) -> None:
        mj, m = import_mujoco(), scene.model
        surface = self.SURFACE
        self._board = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, surface))
        self._board_mocap = int(m.body_mocapid[mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, surface)])
        self._sponge_body = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "sponge"))
        self._sponge = int(mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "sponge"))
        self._sponge_qadr = _free_joint_qpos(m, self._sponge_body)
        self._mocap = int(m.body_mocapid[mj.mj_name2id(m, mj.mjtObj.mjOBJ_BODY, "stain")])
        nx, ny = self.CELLS
        self._cells = np.array(
            [
                mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, f"stain_{i}_{j}")
                for i in range(nx)
                for j in range(ny)
            ]
        )
        self._cell_xy = m.geom_pos[self._cells, :2].copy()

    #: This episode's board top height (m; hidden).
    board_top: float = field(init=False, default=NOMINAL_TOP)

    def reset(self, scene: Scene, data: Any, rng: np.random.Generator) -> None:
        super().reset(scene, data, rng)
        m = scene.model
        self.board_top = self.NOMINAL_TOP + float(rng.uniform(*self.height))
        data.mocap_pos[self._board_mocap] = [*self.BOARD_XY, self.board_top - self.BOARD[2]]
        xy = np.asarray(self.BOARD_XY) + rng.uniform(-self.jitter, self.jitter, size=2)
        data.mocap_pos[self._mocap] = [*xy, self.board_top]
        self._restore_stain(m, xy)
        self.params = {
            "stain_x": float(xy[0]),
            "stain_y": float(xy[1]),
            "board_height": self.board_top,
        }

    def _restore_stain(self, model: Any, xy: np.ndarray) -> None:
        """A new episode's stain, centred at ``xy``: every patch drawn and unwiped."""
        model.geom_rgba[self._cells] = self.STAIN_RGBA
        self._wiped = np.zeros(len(self._cells), dtype=bool)
        # Patches the held sponge has been over (pressing or not) and its offset from the
        # stain's centre while pressing: they tell a stroke that missed from a wrong force.
        self._passed = np.zeros(len(self._cells), dtype=bool)
        self._press_offsets: list[np.ndarray] = []
        self._stain_xy = xy
        self._max_force = 0.0

    def in_hand_start(self, scene: Scene) -> tuple[np.ndarray, float]:
        tcp = [*self.BOARD_XY, self.NOMINAL_TOP + self.SPONGE[2] + 0.06]
        return np.array(tcp), self.HOLD_WIDTH

    def place_in_hand(self, data: Any, tcp: np.ndarray) -> None:
        data.qpos[self._sponge_qadr : self._sponge_qadr + 7] = [*tcp, 1, 0, 0, 0]

    def in_hand_body(self) -> int:
        return self._sponge_body

    def stain_xy(self) -> np.ndarray:
        """The stain's centre on the board (what the cameras show)."""
        return self._stain_xy.copy()

    def seen_surface_height(self, x: float) -> float:
        """The height (m) at which a sponge centred at world ``x`` first touches the surface,
        as a camera sees it: the nominal board top (the hidden offset left out)."""
        return self.NOMINAL_TOP

    def _under(self, sponge: np.ndarray) -> np.ndarray:
        """Which stain patches the sponge at ``sponge`` (world xyz) wipes when it presses."""
        rel = np.abs(self._cell_xy + self._stain_xy - sponge[:2])
        return (rel[:, 0] <= self.SPONGE[0]) & (rel[:, 1] <= self.SPONGE[1])

    def sponge_position(self, data: Any) -> np.ndarray:
        return data.xpos[self._sponge_body].copy()

    def board_force(self, scene: Scene, data: Any) -> float:
        return contact_normal(scene.model, data, [self._sponge], [self._board])

    def contact_force(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> float:
        return self.board_force(scene, data)

    @property
    def wiped_fraction(self) -> float:
        return float(self._wiped.mean())

    def update(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> None:
        super().update(scene, data, touch)
        sponge = data.xpos[self._sponge_body]
        in_hand = self._held(scene, data, touch, self._sponge_body, self._sponge)
        force = self.board_force(scene, data)
        self._max_force = max(self._max_force, force)
        bottom_z = sponge[2] - self.SPONGE[2]
        under = self._under(sponge)
        stain_extent = np.asarray(self.STAIN) + np.asarray(self.SPONGE[:2])
        offset = sponge[:2] - self._stain_xy
        over = bool((np.abs(offset) <= stain_extent).all())
        pressing = over and force > 0.5
        if in_hand and pressing:
            self._passed |= under
            self._press_offsets.append(offset)
        if in_hand and self.window[0] <= force <= self.window[1]:
            newly = under & ~self._wiped
            if newly.any():
                self._wiped |= newly
                scene.model.geom_rgba[self._cells[newly], 3] = 0.0
        self._mark("initialisation", over and bottom_z > self.board_top)
        self._mark("grasp", in_hand)
        self._mark("task_attempt", pressing)
        self._mark("task_completion", self.wiped_fraction >= self.coverage)
        if self._step >= self.horizon:
            offsets = np.array(self._press_offsets).reshape(-1, 2)
            self.info = {
                "wiped": self.wiped_fraction,
                "max_force": self._max_force,
                # Unwiped patches the pressing sponge never passed over, and those it pressed
                # outside the window only.
                "missed": float((~self._passed).mean()),
                "off_window": float((self._passed & ~self._wiped).mean()),
            }
            if len(offsets):  # the sponge's mean offset from the stain's centre while pressing
                self.info["press_dx"], self.info["press_dy"] = map(float, offsets.mean(axis=0))
            ok = in_hand and force < 0.1 and self._max_force <= self.crush
            self._mark("task_termination", ok)
