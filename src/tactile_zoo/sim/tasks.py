"""Touch-dependent tasks: objects, hidden parameters, and detectors of the paper's five stages.

Each task hides a parameter that decides the outcome and that no camera can see before the
contact (a stiffness: two objects that look the same need different squeezes or presses). A
task tracks its stages step by step, so every rollout yields stage-wise outcomes:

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
from .scene import TABLE_CENTRE, Scene

#: The five stages, in order.
STAGES = ("initialisation", "grasp", "task_attempt", "task_completion", "task_termination")


@dataclass
class Task:
    """Base of a task: scene objects, episode reset with hidden parameters, stage tracking.

    Attributes:
        horizon: Episode length in control steps.
        hold_steps: Consecutive steps the force must stay in ``window``.
        window: Force window ``(low, high)`` in N.
    """

    horizon: int = 240
    hold_steps: int = 30
    window: tuple[float, float] = (5.5, 6.5)
    name: str = field(init=False, default="")
    params: dict[str, float] = field(init=False, default_factory=dict)
    reached: dict[str, int] = field(init=False, default_factory=dict)
    info: dict[str, float] = field(init=False, default_factory=dict)

    def add_objects(self, spec: Any) -> None:
        """Add the task's bodies to the MjSpec (before compiling)."""
        raise TypeError(f"{type(self).__name__} must define add_objects")

    def bind(self, scene: Scene) -> None:
        """Resolve the ids of the task's bodies in the compiled model."""

    def reset(self, scene: Scene, data: Any, rng: np.random.Generator) -> None:
        """Place the objects and draw the hidden parameters for one episode."""
        self.reached = {}
        self.info = {}
        self._in_window = 0
        self._step = 0

    def update(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> None:
        """Advance the stage detectors by one control step."""
        self._step += 1

    def _mark(self, stage: str, condition: bool) -> None:
        i = STAGES.index(stage)
        if condition and stage not in self.reached and all(s in self.reached for s in STAGES[:i]):
            self.reached[stage] = self._step

    def stages(self) -> dict[str, bool]:
        """Stage -> reached, in :data:`STAGES` order."""
        return {s: s in self.reached for s in STAGES}

    @property
    def success(self) -> bool:
        return STAGES[-1] in self.reached


def _free_joint_qpos(model: Any, body: int) -> int:
    return int(model.jnt_qposadr[model.body_jntadr[body]])


@dataclass
class TouchSqueeze(Task):
    """Squeeze a compliant block into a force window, hold it, then lift it.

    The block is a core with two spring-loaded side plates; the plates' stiffness (hidden,
    log-uniform in ``stiffness``) decides how far the fingers must close for a given force, so
    a closing width that is right for one block is wrong for another. Success: the per-finger
    normal force stays in ``window`` for ``hold_steps`` steps, the block ends lifted by
    ``lift`` or more, and the force never exceeded ``crush`` N.

    Attributes:
        stiffness: Range of the plates' spring stiffness (N/m).
        lift: Required lift height (m).
        crush: Largest allowed per-finger normal force (N).
        jitter: Half-range of the block's random placement on the table (m).
    """

    stiffness: tuple[float, float] = (800.0, 3200.0)
    lift: float = 0.05
    crush: float = 9.0
    jitter: float = 0.03
    name: str = field(init=False, default="TouchSqueeze")

    #: Core half-extents (x, y = closing axis, z), plate half-thickness, plate travel (m).
    CORE = (0.015, 0.012, 0.02)
    PLATE = 0.003
    TRAVEL = 0.009
    HOME_XY = (TABLE_CENTRE[0] - 0.05, 0.0)

    def add_objects(self, spec: Any) -> None:
        mj = import_mujoco()
        cx, cy, cz = self.CORE
        body = spec.worldbody.add_body(name="block", pos=[*self.HOME_XY, cz])
        body.add_freejoint(name="block_free")
        body.add_geom(
            name="block_core",
            type=mj.mjtGeom.mjGEOM_BOX,
            size=[cx, cy, cz],
            mass=0.08,
            rgba=[0.2, 0.45, 0.8, 1],
            friction=[1.0, 0.005, 0.0001],
        )
        for side, sign in (("pos", 1.0), ("neg", -1.0)):
            plate = body.add_body(name=f"plate_{side}", pos=[0, sign * (cy + self.PLATE), 0.002])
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
                size=[cx, self.PLATE, cz - 0.002],
                mass=0.05,
                rgba=[0.85, 0.55, 0.2, 1],
                friction=[1.5, 0.005, 0.0001],
            )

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

    def reset(self, scene: Scene, data: Any, rng: np.random.Generator) -> None:
        super().reset(scene, data, rng)
        lo, hi = np.log(self.stiffness)
        k = float(np.exp(rng.uniform(lo, hi)))
        scene.model.jnt_stiffness[self._plates] = k
        xy = np.asarray(self.HOME_XY) + rng.uniform(-self.jitter, self.jitter, size=2)
        data.qpos[self._qadr : self._qadr + 7] = [*xy, self.CORE[2], 1, 0, 0, 0]
        self.params = {"stiffness": k}
        self._rest_z = self.CORE[2]
        self._max_force = 0.0

    def object_position(self, data: Any) -> np.ndarray:
        return data.xpos[self._body].copy()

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
    for ``hold_steps`` steps, and at the end the peg is off the platen and still in the hand.

    Attributes:
        stiffness: Range of the platen's spring stiffness (N/m).
        jitter: Half-range of the platen's random placement (m).
    """

    stiffness: tuple[float, float] = (500.0, 2000.0)
    window: tuple[float, float] = (6.0, 8.0)
    horizon: int = 200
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
        peg = spec.worldbody.add_body(name="peg", pos=[0.3, 0.3, self.PEG[2]])
        peg.add_freejoint(name="peg_free")
        peg.add_geom(
            name="peg",
            type=mj.mjtGeom.mjGEOM_BOX,
            size=list(self.PEG),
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
        self._peg_offset: float | None = None

    def place_peg(self, data: Any, tcp: np.ndarray) -> None:
        """Put the peg between the fingertips at ``tcp`` (called by the station's reset)."""
        data.qpos[self._peg_qadr : self._peg_qadr + 7] = [*tcp, 1, 0, 0, 0]

    def platen_xy(self, scene: Scene) -> np.ndarray:
        return scene.model.body_pos[self._base, :2].copy()

    def platen_force(self, scene: Scene, data: Any) -> float:
        return contact_normal(scene.model, data, [self._peg_geom], [self._platen_geom])

    def update(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> None:
        super().update(scene, data, touch)
        peg = data.xpos[self._peg_body]
        tcp = data.site_xpos[scene.tcp_site]
        offset = float(tcp[2] - peg[2])
        if self._peg_offset is None:
            self._peg_offset = offset
        in_hand = all(self._peg_geom in t.geoms for t in touch.values()) and (
            abs(offset - self._peg_offset) < 0.01
        )
        platen = self.platen_xy(scene)
        force = self.platen_force(scene, data)
        self._mark("initialisation", np.linalg.norm(peg[:2] - platen) < 0.02)
        self._mark("grasp", in_hand)
        self._mark("task_attempt", force > 0.5)
        in_window = in_hand and self.window[0] <= force <= self.window[1]
        self._in_window = self._in_window + 1 if in_window else 0
        self._mark("task_completion", self._in_window >= self.hold_steps)
        if self._step >= self.horizon:
            self.info = {"in_hand": bool(in_hand), "platen_force": force}
            self._mark("task_termination", in_hand and force < 0.1)


#: Task name -> class.
TASKS: dict[str, type[Task]] = {"TouchSqueeze": TouchSqueeze, "PressHold": PressHold}


def make_task(name: str) -> Task:
    """A fresh task by name (:data:`TASKS`)."""
    if name not in TASKS:
        raise KeyError(f"unknown sim task {name!r}; known: {sorted(TASKS)}")
    return TASKS[name]()
