"""The base of a sim task and the scene helpers the tasks share (:mod:`.tasks` has the tasks).

A :class:`Task` adds its objects to the scene, resets them with its hidden parameters each
episode, and tracks the paper's five stages step by step (:data:`STAGES`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..constants import STAGES as _STAGES
from ._gl import import_mujoco
from .physics import GelTouch
from .scene import Scene

#: Control steps an in-hand task's episode gives to the grasp before its script: the fingers
#: start open around the floating object for the 50 blank frames the tactile background is
#: averaged from (``num_background_frames``), then close on it.
GRIP_STEPS = 70
#: The five stages, in order (one home: :data:`tactile_zoo.constants.STAGES`).
STAGES = _STAGES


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
    #: Whether the task hides a parameter only touch reveals (gated: blind expert <= 50%).
    touch_dependent: bool = field(init=False, default=True)
    #: The finger servo the task runs the hand with, ``(kp, kv, armature)``
    #: (:func:`~tactile_zoo.sim.scene.set_gripper_servo`); ``None``: the scene's compliant one.
    gripper_servo: tuple[float, float, float] | None = field(init=False, default=None)
    #: Factor on the arm's joint servo gains (:func:`~tactile_zoo.sim.scene.set_arm_servo`)
    #: and the joint encoders' resolution in ``observation.state`` (rad; 0: exact).
    arm_servo_scale: float = field(init=False, default=1.0)
    joint_resolution: float = field(init=False, default=0.0)
    #: The hidden parameter the leak audit probes (a key of ``params``) and whether it probes
    #: its log (a stiffness spans a factor, a height an interval); ``""``: nothing hidden.
    hidden: str = field(init=False, default="stiffness")
    hidden_log: bool = field(init=False, default=True)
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
        self._hold_offset: float | None = None

    def update(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> None:
        """Advance the stage detectors by one control step."""
        self._step += 1

    def contact_force(self, scene: Scene, data: Any, touch: dict[str, GelTouch]) -> float:
        """The force the task's window is on, now (N; the leak audit's per-step target)."""
        raise KeyError(f"{type(self).__name__} defines no contact force")

    def in_hand_start(self, scene: Scene) -> tuple[np.ndarray, float] | None:
        """Where an episode that starts with an object in the closed hand begins: the TCP
        position (3,) and the finger opening (m); ``None`` (default) starts at home, open."""
        return None

    def place_in_hand(self, data: Any, tcp: np.ndarray) -> None:
        """Put the in-hand object between the fingertips at ``tcp`` (tasks whose
        :meth:`in_hand_start` is not ``None``)."""

    def in_hand_body(self) -> int | None:
        """The body :meth:`place_in_hand` places (``None``: no in-hand start)."""
        return None

    def _held(
        self, scene: Scene, data: Any, touch: dict[str, GelTouch], body: int, geom: int
    ) -> bool:
        """Whether both gels touch ``geom`` and its ``body`` has not slipped more than 1 cm
        along the hand since the first call of the episode (for tasks started in hand)."""
        offset = float(data.site_xpos[scene.tcp_site][2] - data.xpos[body][2])
        if self._hold_offset is None:
            self._hold_offset = offset
        touching = all(geom in t.geoms for t in touch.values())
        return touching and abs(offset - self._hold_offset) < 0.01

    def _mark(self, stage: str, condition: bool | np.bool_) -> None:
        i = STAGES.index(stage)
        if condition and stage not in self.reached and all(s in self.reached for s in STAGES[:i]):
            self.reached[stage] = self._step

    def stages(self) -> dict[str, bool]:
        """Stage -> reached, in :data:`STAGES` order."""
        return {s: s in self.reached for s in STAGES}

    @property
    def success(self) -> bool:
        return STAGES[-1] in self.reached


def _add_free_box(
    spec: Any, name: str, half: Sequence[float], pos: Sequence[float], **geom: Any
) -> None:
    """A free-floating box body ``name`` with one geom of the same name (``geom``: mass,
    rgba, friction)."""
    mj = import_mujoco()
    body = spec.worldbody.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}_free")
    body.add_geom(name=name, type=mj.mjtGeom.mjGEOM_BOX, size=list(half), **geom)


def _shrink_geom(model: Any, geom: int, axis: int, size: float, compiled: float) -> None:
    """Set entry ``axis`` of ``geom``'s size (a box's half-extent, a cylinder's radius) to
    ``size``, at most its ``compiled`` one: the collision phases' bounding volumes (the body's
    included) keep the compiled size, which still contains a smaller geom but would hide the
    contacts of a larger one."""
    if size > compiled + 1e-12:
        raise ValueError(f"_shrink_geom: {size} exceeds the compiled size {compiled}")
    model.geom_size[geom, axis] = size


def _free_joint_qpos(model: Any, body: int) -> int:
    return int(model.jnt_qposadr[model.body_jntadr[body]])
