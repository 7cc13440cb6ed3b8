"""Clever-blind baselines: scripted policies that use everything except touch.

The blind experts (:func:`~tactile_zoo.sim.experts.make_expert` with ``touch=False``) run
open loop at the nominal stiffness. A policy that sees its own state can do better: a
position servo's tracking error under load is a force sensor. These baselines read only what
a touch-blind policy has, the observed state (joint positions, finger opening), the commands
they issued themselves, and object positions (what a camera shows, as the experts do), never
a DIGIT frame or the solver's contact forces. If one of them succeeds in more than half of a
task's episodes, the task's hidden quantity leaks outside touch (gated like the blind expert,
``benchmarks/sim_gates.py``):

- :class:`ServoOffsetSqueezer` (TouchSqueeze): creeps the fingers onto the block and reads
  the finger servo's deflection from the quantised opening by dithering (the leak the audit
  found), falling back on the blind expert's squeeze for the mean stiffness.
- :class:`ArmOffsetPresser` (PressHold): creeps the peg onto the platen and stops where the
  arm's tracking error along z (the TCP of the commanded joints minus the TCP of the observed
  joints, by forward kinematics), averaged along the creep, says the window's force.
- :class:`ArmOffsetWiper` (Wipe): the touch expert's press loop on the same arm gauge.
- :class:`InsertSearcher` (Insertion): searches for the hole around the nominal place,
  telling a plug that stands on the socket's face from one entering the hole by its own
  tracking error.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..constants import STATE_KEY
from ..rollout.station import Observation
from ._gl import import_mujoco
from .env import SimStation
from .experts import (
    PRE_INSERT,
    SLOW,
    InsertExpert,
    PressExpert,
    SqueezeExpert,
    VaseExpert,
    WipeExpert,
)
from .insertion import Insertion
from .tasks import PressHold, TouchSqueeze, Wipe
from .vase import VaseWipe


def _state(obs: Observation) -> np.ndarray:
    return np.asarray(obs[STATE_KEY], dtype=float)


class ServoOffsetSqueezer(SqueezeExpert):
    """TouchSqueeze without touch: the finger servo's deflection as the force, read through
    the encoder's quantisation by dithering, with the blind prior as the fallback.

    The attack the leak audit found (the command - opening offset is the force), made as good
    as the rigid servo and the quantised opening allow: it closes fast to just outside where
    the gels meet the block (its rest width, as a camera shows it), then creeps at
    :attr:`CREEP` per step, a fraction of the encoder's resolution, so the quantisation error
    of ``command - observed opening`` sweeps through its range and averages out over
    :attr:`WINDOW` steps. The free-motion average (the servo's lag) is its zero; it stops where
    the average has grown by the finger servo's deflection at the window's middle force
    (``4 F / kp``, the servo's stiffness being known), or at the blind expert's squeeze for
    the mean stiffness, whichever comes first; holds ``hold_steps + HOLD_MARGIN`` steps, lifts.
    """

    #: Creep per step (m) and the averaging window (steps): 0.13 mm a step moves the
    #: quantisation phase by 0.3 of a 0.1 mm quantum, so over 10 steps the phases cover it.
    CREEP = 1.3e-4
    WINDOW = 10
    #: Steps still at the creep's start before it begins, for the servo to settle.
    SETTLE = 6
    #: Steps held beyond the task's ``hold_steps`` before lifting.
    HOLD_MARGIN = 10
    #: Opening (m) outside the expected contact at which the creep (and its zeroing) starts.
    LEAD = 0.0015

    def __init__(self, station: SimStation) -> None:
        super().__init__(station, touch=False)
        servo = station.task.gripper_servo
        self._kp = float(servo[0]) if servo is not None else 0.0

    def reset(self, obs: Observation) -> None:
        super().reset(obs)
        self._offsets: list[float] = []
        self._zero: float | None = None
        self._held = 0
        self._settle = 0
        self._stop: float | None = None

    def __call__(self, obs: Observation) -> np.ndarray:
        task = self.station.task
        assert isinstance(task, TouchSqueeze)
        opening = float(_state(obs)[7])
        if self._phase != "close":
            return super().__call__(obs)
        target_f = float(np.mean(task.window))
        contact = task.rest_width - self.CONTACT_OFFSET
        prior = contact - 2 * target_f / self.nominal_stiffness
        if self._grip > contact + self.LEAD:
            self._grip = max(contact + self.LEAD, self._grip - 0.004)
            return self._action()
        if self._settle < self.SETTLE:
            self._settle += 1
            return self._action()
        if self._stop is None:
            self._offsets.append(self._grip - opening)
            recent = self._offsets[-self.WINDOW :]
            if len(self._offsets) == self.WINDOW:
                self._zero = float(np.mean(recent))
            deflection = float(np.mean(recent)) - self._zero if self._zero is not None else 0.0
            if self._kp and deflection >= 4 * target_f / self._kp:
                self._stop = self._grip
            elif self._grip - self.CREEP <= prior:
                self._stop = prior
            else:
                self._grip -= self.CREEP
        else:
            self._grip = self._stop
            self._held += 1
            if self._held >= task.hold_steps + self.HOLD_MARGIN:
                self._set("lift")
        return self._action()


class ArmOffsetPresser(PressExpert):
    """PressHold without touch: the arm servos' tracking error as the press force, read while
    creeping.

    It lowers the peg to :attr:`LEAD` above the platen (whose top, and the peg, a camera
    shows), lets the arm settle, then creeps down at :attr:`CREEP` per step. A constant creep
    keeps the servos' lag constant, so the TCP height offset (commanded minus observed, by
    forward kinematics of the joints) changes only with the load, and it sweeps every joint
    through many encoder quanta where the state quantises them (``Task.joint_resolution``), so
    a line through the last :attr:`WINDOW` offsets averages the quantisation out. Read at its
    newest step, less the free-motion average before the contact (its zero), times the arm's
    stiffness along z (:meth:`arm_stiffness`, from the servos' gains) and :attr:`CALIBRATION`,
    that is its force. It stops at the window's middle force (or at the depth the softest
    platen needs), holds ``hold_steps + HOLD_MARGIN`` steps, and lifts.
    """

    #: Height (m) above the contact at which the creep starts, creep per step (m), the
    #: averaging window (steps), and the steps still before the creep (the servos settle).
    LEAD = 0.002
    CREEP = 1.5e-4
    WINDOW = 10
    SETTLE = 10
    #: Steps held beyond the task's ``hold_steps`` before lifting.
    HOLD_MARGIN = 10
    #: Solver platen force over the uncalibrated gauge, 5-9 N, PressHold's servo, exact joints,
    #: seeds 1000-1007 (``benchmarks/sim_presshold_servo.py`` fits it; the policy never reads
    #: that force): the gains alone put the arm about 15% too soft.
    CALIBRATION = 1.16

    def __init__(self, station: SimStation) -> None:
        super().__init__(station, touch=False)
        self._mj = import_mujoco()
        self._fk = self._mj.MjData(station.model)

    def reset(self, obs: Observation) -> None:
        super().reset(obs)
        self._offsets: list[float] = []
        self._zero: float | None = None
        self.load = 0.0

    def _press_z(self) -> float:
        # The expert's reset and grasp read the gels' force as a baseline; blind, there is none.
        return 0.0

    def _tcp_z(self, q: np.ndarray) -> float:
        scene = self.station.scene
        self._fk.qpos[scene.arm_qpos] = q
        self._mj.mj_kinematics(self.station.model, self._fk)
        return float(self._fk.site_xpos[scene.tcp_site][2])

    def arm_stiffness(self) -> float:
        """The arm's stiffness along z at the commanded pose from the servos' gains (N/m):
        ``1 / (J_z K^-1 J_z^T)``."""
        mj, model, scene = self._mj, self.station.model, self.station.scene
        self._fk.qpos[scene.arm_qpos] = self._q
        mj.mj_kinematics(model, self._fk)
        mj.mj_comPos(model, self._fk)
        jac = np.zeros((3, model.nv))
        mj.mj_jacSite(model, self._fk, jac, None, scene.tcp_site)
        kp = model.actuator_gainprm[scene.arm_actuators, 0]
        return float(1.0 / np.sum(jac[2, scene.arm_dof] ** 2 / kp))

    def _creep(self, obs: Observation, task: PressHold) -> None:
        self._offsets.append(self._tcp_z(self._q) - self._tcp_z(_state(obs)[:7]))
        recent = np.asarray(self._offsets[-self.WINDOW :])
        if len(self._offsets) == self.WINDOW:
            self._zero = float(recent.mean())
        if self._zero is not None:
            # A line's newest step: a plain mean would lag the growing load by half the window.
            _, now = np.polyfit(np.arange(len(recent)) - (len(recent) - 1), recent, 1)
            self.load = -(float(now) - self._zero) * self.arm_stiffness()
        target_f = float(np.mean(task.window))
        deepest = self._contact_z - target_f / min(task.stiffness)
        if self.load * self.CALIBRATION >= target_f or self._tcp[2] <= deepest:
            self._set("hold")
        else:
            self._goto([*self._tcp[:2], self._tcp[2] - self.CREEP], 1.0)

    def __call__(self, obs: Observation) -> np.ndarray:
        st = self.station
        task = st.task
        assert isinstance(task, PressHold)
        if self._phase in ("blank", "grip"):
            return self._grasp(task.HOLD_WIDTH)
        if self._phase == "start":
            self._start_z = float(self._tcp[2])
            self._set("descend")
        if self._phase == "descend":
            peg_bottom = st.data.xpos[task._peg_body][2] - task.PEG[2]
            below_tcp = float(st.data.site_xpos[st.scene.tcp_site][2]) - peg_bottom
            self._contact_z = task.TOP + below_tcp
            if self._goto([*self._tcp[:2], self._contact_z + self.LEAD], self.DESCENT):
                self._set("settle")
        elif self._phase == "settle" and self._phase_t >= self.SETTLE:
            self._set("creep")
        elif self._phase == "creep":
            self._creep(obs, task)
        elif self._phase == "hold" and self._phase_t >= task.hold_steps + self.HOLD_MARGIN:
            self._set("lift")
        elif self._phase == "lift":
            self._goto([*self._tcp[:2], self._start_z], SLOW)
        return self._action()


class ArmOffsetWiper(WipeExpert):
    """Wipe without touch: the touch expert's force loop fed by the arm servos' tracking
    error instead of the gels.

    Over the board (at the descent's clearance, still) it zeroes the TCP height error
    (commanded minus observed, by forward kinematics of the observed joints); from then on
    the "force" the expert regulates the press depth on is that error grown, less the servos'
    lag behind the observed vertical motion, smoothed, times the arm's stiffness along z
    (:attr:`ArmOffsetPresser.ARM_STIFFNESS`): a policy that sees its own state has this gauge.
    """

    #: Effective stiffness (N/m) of the arm's position servos along z at the press pose,
    #: fitted by hand on PressHold seeds 0-15 (an earlier presser's constant; the two tasks
    #: run the same servo), and the servos' lag behind a moving target (control steps).
    ARM_STIFFNESS = 14_000.0
    LAG = 2.2
    #: Smoothing (steps): shorter than the presser's, since touching down on a rigid board
    #: the gauge's delay is what overshoots (2 steps: the fewest that still damp its noise).
    SMOOTH = 2.0

    def __init__(self, station: SimStation) -> None:
        super().__init__(station, touch=True)
        self._mj = import_mujoco()
        self._fk = self._mj.MjData(station.model)
        self._estimate = 0.0
        self._zero: float | None = None

    def _tcp_z(self, q: np.ndarray) -> float:
        scene = self.station.scene
        self._fk.qpos[scene.arm_qpos] = q
        self._mj.mj_kinematics(self.station.model, self._fk)
        return float(self._fk.site_xpos[scene.tcp_site][2])

    def reset(self, obs: Observation) -> None:
        self._estimate, self._zero = 0.0, None
        self._last_z = self._tcp_z(_state(obs)[:7])
        super().reset(obs)

    def _press_z(self) -> float:
        # The gauge in place of the gels' force (0 until it is zeroed over the board).
        return self._estimate

    def __call__(self, obs: Observation) -> np.ndarray:
        observed = self._tcp_z(_state(obs)[:7])
        last_z, self._last_z = self._last_z, observed
        offset = self._tcp_z(self._q) - observed
        if self._phase == "settle":
            self._zero = offset
        elif self._zero is not None and self._phase not in ("lift",):
            lag = self.LAG * (observed - last_z)
            raw = -(offset - lag - self._zero) * self.ARM_STIFFNESS
            self._estimate += (raw - self._estimate) / self.SMOOTH
        return super().__call__(obs)


class ArmOffsetVaseWiper(ArmOffsetWiper):
    """:class:`ArmOffsetWiper` on a vase: the same gauge, the vase expert's strokes."""

    OVERRUN = VaseExpert.OVERRUN


class InsertSearcher(InsertExpert):
    """Insertion without touch, searching: the clever-blind baseline of :class:`Insertion`.

    Over the hole it tries the TCP at ``hole - c`` for ``c`` in :attr:`CANDIDATES` (the
    nominal place first, then outwards: a grid one hole-clearance-pair apart that covers the
    offset range). At each it lowers the plug to :data:`PRE_INSERT`, then creeps down at
    :attr:`CREEP` per step; from its own state (the TCP of the observed joints by forward
    kinematics, against the commanded one, less the servos' lag) it tells a plug that stands
    on the socket's face (the observed TCP stops while the command goes on) from one that
    goes into the hole (the observed plug bottom passes below the socket's top). On a stall
    it lifts back to :data:`PRE_INSERT` and tries the next place.
    """

    #: Places tried, in units of the task's clearance pair (2 * clearance).
    CANDIDATES = (0, 1, -1, 2, -2, 3, -3)
    #: Descent per step below PRE_INSERT (m), stall threshold on the lag-corrected tracking
    #: error (m), and the servo lag (control steps).
    CREEP = 0.0002
    STALL = 0.00015
    LAG = 2.2

    def __init__(self, station: SimStation) -> None:
        super().__init__(station, touch=False)
        self._mj = import_mujoco()
        self._fk = self._mj.MjData(station.model)

    def reset(self, obs: Observation) -> None:
        super().reset(obs)
        self._try = 0
        self._last_z: float | None = None

    def _tcp_z(self, q: np.ndarray) -> float:
        scene = self.station.scene
        self._fk.qpos[scene.arm_qpos] = q
        self._mj.mj_kinematics(self.station.model, self._fk)
        return float(self._fk.site_xpos[scene.tcp_site][2])

    def __call__(self, obs: Observation) -> np.ndarray:
        st = self.station
        task = st.task
        assert isinstance(task, Insertion)
        if self._phase not in ("align", "insert"):
            return super().__call__(obs)
        hole = task.socket_xy(st.scene)
        seen = self._tcp_z(np.asarray(obs[STATE_KEY], float)[:7])
        last, self._last_z = self._last_z, seen
        step = self.CANDIDATES[min(self._try, len(self.CANDIDATES) - 1)]
        x = hole[0] - step * 2 * task.clearance + self.TRIM  # the expert's calibration
        bottom_seen = self._plug_bottom_from_tcp(seen) - task.top
        if self._phase == "align":
            if self._goto([x, hole[1], self._z_for(PRE_INSERT)], SLOW) and self._phase_t >= 8:
                self._set("insert")
        else:
            lag = self.LAG * (seen - last) if last is not None else 0.0
            error = seen + lag - self._tcp_z(self._q)
            if bottom_seen < -0.002:
                # In the hole: on to the depth, then the inherited release and retreat.
                target = self._tcp[2] - (bottom_seen + task.depth + 0.002)
                if self._goto([*self._tcp[:2], target], 0.0005) and bottom_seen < -task.depth:
                    self._set("release")
            elif error > self.STALL and self._phase_t > 3:
                self._try += 1
                self._set("align")
            else:
                self._goto([*self._tcp[:2], self._tcp[2] - self.CREEP], 1.0)
        return self._action()


def make_clever_blind(station: SimStation) -> Any:
    """The clever-blind baseline of ``station``'s task (tasks with a hidden parameter)."""
    if isinstance(station.task, TouchSqueeze):
        return ServoOffsetSqueezer(station)
    if isinstance(station.task, PressHold):
        return ArmOffsetPresser(station)
    if isinstance(station.task, VaseWipe):
        return ArmOffsetVaseWiper(station)
    if isinstance(station.task, Wipe):
        return ArmOffsetWiper(station)
    if isinstance(station.task, Insertion):
        return InsertSearcher(station)
    raise KeyError(f"no clever-blind baseline for task {station.task.name!r} (nothing hidden)")
