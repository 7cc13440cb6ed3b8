"""Scripted experts for the sim tasks, with and without touch.

An expert is an action source for the :class:`~tactile_zoo.rollout.Recorder`: ``reset(obs)``
at the start of an episode, then ``expert(obs)`` returns the next absolute action. It moves the
TCP with damped least-squares IK and reads the object and platen positions from the
simulator (what a camera shows). What it may not see is the hidden stiffness:

- ``touch=True`` closes the force loop on what the gels feel (the solver's contact forces
  on the gels, the quantity the DIGIT images are shaded from);
- ``touch=False`` is the same script, open loop: it squeezes or presses by the amount that is
  right for the task's nominal (geometric-mean) stiffness, as a touch-blind policy must.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..constants import TACTILE_PREFIX
from ..rollout.station import Observation
from ..transforms import DEFAULT_NUM_BACKGROUND_FRAMES
from .env import SimStation
from .ik import TcpIK
from .insertion import Insertion
from .scene import GEL_HALF, GRIPPER_MAX
from .task_base import GRIP_STEPS
from .tasks import PressHold, TouchSqueeze, Wipe
from .vase import VaseWipe

#: Largest TCP move per control step (m): 0.18 m/s at 30 Hz.
FAST = 0.006
SLOW = 0.002


class _Expert:
    def __init__(self, station: SimStation, *, touch: bool = True) -> None:
        self.station = station
        self.touch = touch
        self.ik = TcpIK(station.scene)

    def reset(self, obs: Observation) -> None:
        st = self.station
        self._q = st.action[:7]
        self._grip = float(st.action[7])
        self._tcp = st.data.site_xpos[st.scene.tcp_site].copy()
        self._t = 0
        self._phase = "start"
        self._phase_t = 0

    def _goto(self, target: Sequence[float] | np.ndarray, speed: float) -> bool:
        """Step the TCP towards ``target``; True once there."""
        delta = np.asarray(target, float) - self._tcp
        dist = float(np.linalg.norm(delta))
        self._tcp = self._tcp + (delta if dist <= speed else delta * speed / dist)
        self._q = self.ik.solve(self._q, self._tcp)
        return dist <= speed

    def _set(self, phase: str) -> None:
        self._phase, self._phase_t = phase, 0

    def _action(self) -> np.ndarray:
        self._t += 1
        self._phase_t += 1
        return np.array([*self._q, float(np.clip(self._grip, 0.0, GRIPPER_MAX))])

    def _starts_open(self) -> bool:
        """An in-hand task whose object floats between the open fingers: the script first
        waits out the blank frames, then grips (:data:`~tactile_zoo.sim.task_base.GRIP_STEPS`)."""
        st = self.station
        return st.task.in_hand_body() is not None and st.action[7] >= GRIPPER_MAX - 1e-9

    def _grasp(self, width: float) -> np.ndarray:
        """One step of the blank-then-grip opening; ``phase`` ends as ``"start"``."""
        if self._phase == "blank":
            if self._phase_t >= DEFAULT_NUM_BACKGROUND_FRAMES - 1:
                self._set("grip")
        else:
            self._grip = max(width, self._grip - 0.005)
            if self._phase_t >= GRIP_STEPS - DEFAULT_NUM_BACKGROUND_FRAMES - 1:
                self._set("start")
                self._baseline = self._press_z()
        return self._action()

    def _press_z(self) -> float:
        return float(sum(t.force[2] for t in self.station.touch().values()))


class SqueezeExpert(_Expert):
    """Approach, grasp, squeeze into the force window, hold, lift (:class:`TouchSqueeze`).

    Both read the block's rest width (what a camera shows before the grasp). Blind, the
    expert closes to ``rest_width - CONTACT_OFFSET - 2 * F / nominal_stiffness``: the squeeze
    that gives the window's middle force ``F`` at the geometric mean of the task's stiffness
    range, the best single guess for a log-uniform stiffness.
    """

    nominal_stiffness = 1600.0
    #: Finger opening (m) by which the gels first touch the plates inside the block's rest
    #: width (the gels' faces stand proud of the finger joints' reference; fitted on seeds
    #: 0-19 of the blind expert: force = k * (rest - offset - opening) / 2).
    CONTACT_OFFSET = 0.0031
    #: Opening beyond the block's rest width (m) down to which the fingers close fast.
    APPROACH_GAP = 0.004

    def __call__(self, obs: Observation) -> np.ndarray:
        st = self.station
        task = st.task
        assert isinstance(task, TouchSqueeze)
        obj = task.object_position(st.data)
        target_f = float(np.mean(task.window))
        if self._phase == "start":
            self._set("approach")
        if self._phase == "approach":
            if self._goto([obj[0], obj[1], obj[2] + 0.12], FAST):
                self._set("descend")
        elif self._phase == "descend":
            if self._goto([obj[0], obj[1], obj[2] + 0.004], FAST):
                self._set("close")
        elif self._phase == "close":
            # The block's rest width is what a camera shows before the grasp.
            width = task.rest_width
            if self.touch:
                force = min(t.normal for t in st.touch().values())
                if force < 0.3:
                    # Fast to a few mm outside the block, then 1 mm a step: the rigid finger
                    # servo tracks the command, so the first contact must be gentle.
                    fast = self._grip > width + self.APPROACH_GAP
                    self._grip -= 0.004 if fast else 0.001
                else:
                    self._grip -= float(np.clip((target_f - force) * 4e-4, -3e-4, 3e-4))
                ok = abs(force - target_f) < 0.25 * (task.window[1] - task.window[0])
                self._settled = getattr(self, "_settled", 0) + 1 if ok else 0
                if self._settled >= task.hold_steps + 8:
                    self._set("lift")
            else:
                goal = width - self.CONTACT_OFFSET - 2 * target_f / self.nominal_stiffness
                step = 0.004 if self._grip > width + self.APPROACH_GAP else 0.001
                self._grip = max(goal, self._grip - step)
                if self._phase_t >= task.hold_steps + 25:
                    self._set("lift")
        elif self._phase == "lift":
            self._goto([self._tcp[0], self._tcp[1], obj[2] + 0.004 + task.lift + 0.03], SLOW)
        return self._action()

    def reset(self, obs: Observation) -> None:
        super().reset(obs)
        self._grip = GRIPPER_MAX
        self._settled = 0


class PressExpert(_Expert):
    """Lower the grasped peg onto the platen, press into the force window, hold, lift
    (:class:`PressHold`).

    ``nominal_stiffness``: platen stiffness (N/m) the touch-blind expert assumes.
    """

    nominal_stiffness = 1000.0
    #: Descent speed (m per step). A stiffer arm servo (``Task.arm_servo_scale``) follows a
    #: FAST start with a jolt that slides the peg in the grasp; SLOW keeps it in place.
    DESCENT = FAST

    def reset(self, obs: Observation) -> None:
        super().reset(obs)
        self._baseline = self._press_z()
        self._settled = 0
        if self._starts_open():
            self._set("blank")

    def __call__(self, obs: Observation) -> np.ndarray:
        st = self.station
        task = st.task
        assert isinstance(task, PressHold)
        if self._phase in ("blank", "grip"):
            return self._grasp(task.HOLD_WIDTH)
        target_f = float(np.mean(task.window))
        peg_bottom = st.data.xpos[task._peg_body][2] - task.PEG[2]
        if self._phase == "start":
            self._start_z = float(self._tcp[2])
            self._set("descend")
        if self._phase == "descend":
            # The peg's height below the TCP as the arm is now (a camera's view); the
            # commanded TCP, which leads the arm by several mm at FAST, is set from it.
            below_tcp = float(st.data.site_xpos[st.scene.tcp_site][2]) - peg_bottom
            if self._goto([*self._tcp[:2], task.TOP + below_tcp + 0.003], self.DESCENT):
                self._contact_z = float(self._tcp[2]) - 0.003
                self._set("press")
        elif self._phase == "press":
            if self.touch:
                force = self._press_z() - self._baseline
                step = float(np.clip((target_f - force) * 2e-4, -5e-4, 5e-4))
                self._goto([*self._tcp[:2], self._tcp[2] - step], 1.0)
                ok = abs(force - target_f) < 0.25 * (task.window[1] - task.window[0])
                self._settled = self._settled + 1 if ok else 0
                if self._settled >= task.hold_steps + 8:
                    self._set("lift")
            else:
                goal = self._contact_z - target_f / self.nominal_stiffness
                self._goto([*self._tcp[:2], goal], 5e-4)
                if self._phase_t >= task.hold_steps + 30:
                    self._set("lift")
        elif self._phase == "lift":
            self._goto([*self._tcp[:2], self._start_z], SLOW)
        return self._action()


class WipeExpert(_Expert):
    """Move the grasped sponge over the stain's first row, lower it, press into the force
    window, wipe a stroke across the stain, shift to the second row, wipe back, lift
    (:class:`Wipe`).

    The board's height is hidden: both lower the sponge to :meth:`clearance` above the
    highest board the task draws (over the nominal one, the camera's estimate). With touch the
    press then comes down at 0.5 mm a step until the gels feel the board and follows the force
    they feel (regulated through the strokes); blind, the TCP target goes to ``blind_offset``
    from the nominal board's contact height and stays there (the offset is the mean target the
    touch expert settled at while stroking, less the board's height offset, over seeds 0-5:
    -0.0014 to -0.0013, the sponge pressed in; it was 0.0071-0.0081 while the descent's target
    mixed the commanded TCP with the sponge's actual height, whose lag it added).
    """

    blind_offset = -0.00136
    #: Stroke speed (m per control step) and the strokes' default rows relative to the stain
    #: (m): the sponge's 10 mm half-width covers the stain's outer patch centres with 3 mm to
    #: spare.
    STROKE = 0.002
    ROWS = (-0.005, 0.005)
    #: How far a stroke runs past the stain's edge (m).
    OVERRUN = 0.003

    def __init__(
        self, station: SimStation, *, touch: bool = True, rows: Sequence[float] | None = None
    ) -> None:
        """``rows``: the strokes' offsets from the stain's centre across the strokes (m), one
        stroke each, alternating direction (default :attr:`ROWS`). More rows, wider apart,
        leave a policy that imitates them more room for error in where the stain is."""
        super().__init__(station, touch=touch)
        self.rows = tuple(float(r) for r in np.atleast_1d(self.ROWS if rows is None else rows))
        if not self.rows:
            raise ValueError(f"{type(self).__name__}: rows must name at least one stroke")

    @staticmethod
    def clearance(task: Wipe) -> float:
        """Height (m) over the nominal board top at which the descent stops: 5 mm above the
        highest board."""
        return 0.005 + task.height[1]

    def reset(self, obs: Observation) -> None:
        super().reset(obs)
        self._baseline = self._press_z()
        self._settled = 0
        self._row = 0
        self._touched = False
        if self._starts_open():
            self._set("blank")

    def _depth_step(self, target_f: float) -> float:
        """The TCP height for this step: force feedback with touch, a fixed depth blind."""
        if self.touch:
            force = self._press_z() - self._baseline
            if force > 0.5 and not self._touched:
                # First contact: the servos lag the target, so a target left where it is
                # keeps pressing into the rigid board; restart from where the TCP is.
                self._touched = True
                actual = float(self.station.data.site_xpos[self.station.scene.tcp_site][2])
                self._tcp[2] = max(self._tcp[2], actual - 5e-4)
            step = float(np.clip((target_f - force) * 2e-4, -5e-4, 5e-4))
            return float(self._tcp[2] - step)
        # The fixed depth below the surface a camera shows, which curves on a vase.
        task = self.station.task
        assert isinstance(task, Wipe)
        seen = task.seen_surface_height(self._tcp[0]) - task.seen_surface_height(self._contact_x)
        goal = self._contact_z + seen + self.blind_offset
        return float(self._tcp[2] + np.clip(goal - self._tcp[2], -5e-4, 5e-4))

    def __call__(self, obs: Observation) -> np.ndarray:
        st = self.station
        task = st.task
        assert isinstance(task, Wipe)
        if self._phase in ("blank", "grip"):
            return self._grasp(task.HOLD_WIDTH)
        target_f = float(np.mean(task.window))
        stain = task.stain_xy()
        x0, x1 = stain[0] - task.STAIN[0], stain[0] + task.STAIN[0]
        bottom = task.sponge_position(st.data)[2] - task.SPONGE[2]
        # The nominal surface (what a camera shows at its resolution), not the hidden one.
        gap = bottom - task.seen_surface_height(self._tcp[0])
        clear = self.clearance(task)
        if self._phase == "start":
            self._start_z = float(self._tcp[2])
            self._set("approach")
        if self._phase == "approach":
            target = [x0, stain[1] + self.rows[0], self._tcp[2] - gap + 0.02]
            if self._goto(target, FAST):
                self._set("descend")
        elif self._phase == "descend":
            # Slowly, and the last 5 mm at the press rate: the servos lag the target, and a fast
            # stop on a rigid board overshoots into a force spike. The target is set from the
            # sponge's height below the TCP as the arm is now (the commanded TCP leads it by
            # up to 12 mm after the approach).
            below_tcp = float(st.data.site_xpos[st.scene.tcp_site][2]) - bottom
            seen = task.seen_surface_height(self._tcp[0])
            if self._goto([*self._tcp[:2], seen + below_tcp + clear], SLOW):
                self._contact_z = float(self._tcp[2]) - clear
                self._contact_x = float(self._tcp[0])
                self._set("settle")
        elif self._phase == "settle":
            # Let the arm catch up with its target before touching down.
            actual = st.data.site_xpos[st.scene.tcp_site][2]
            self._goto(self._tcp, 1.0)
            if abs(actual - self._tcp[2]) < 5e-4 or self._phase_t >= 10:
                self._set("press")
        elif self._phase == "press":
            self._goto([*self._tcp[:2], self._depth_step(target_f)], 1.0)
            force = self._press_z() - self._baseline
            ok = abs(force - target_f) < 0.25 * (task.window[1] - task.window[0])
            self._settled = self._settled + 1 if ok else 0
            if self._settled >= 6 or (not self.touch and self._phase_t >= 20):
                self._set("stroke")
        elif self._phase in ("stroke", "shift"):
            self._wipe(stain, x0, x1, target_f)
        elif self._phase == "lift":
            self._goto([*self._tcp[:2], self._start_z], SLOW)
        return self._action()

    def _wipe(self, stain: np.ndarray, x0: float, x1: float, target_f: float) -> None:
        """One control step of the boustrophedon over the stain: strokes along x past its ends,
        shifts to the next row between them, then the lift."""
        row = (self._row + 1) // 2
        if self._phase == "shift":
            end = [self._tcp[0], stain[1] + self.rows[row]]
        else:
            end = [x1 + self.OVERRUN if row % 2 == 0 else x0 - self.OVERRUN, self._tcp[1]]
        delta = np.asarray(end) - self._tcp[:2]
        dist = float(np.linalg.norm(delta))
        xy = self._tcp[:2] + (delta if dist <= self.STROKE else delta * self.STROKE / dist)
        # Follow the surface a camera shows (flat on a board, curved on a vase), then the
        # force (with touch) or the fixed depth (blind) on top of it.
        task = self.station.task
        assert isinstance(task, Wipe)
        self._tcp[2] += task.seen_surface_height(xy[0]) - task.seen_surface_height(self._tcp[0])
        self._tcp[:2] = xy  # before the depth step: the blind goal reads the TCP's x
        self._goto([*xy, self._depth_step(target_f)], 1.0)
        if dist <= self.STROKE:
            self._row += 1
            if self._row >= 2 * len(self.rows) - 1:
                self._set("lift")
            else:
                self._set("shift" if self._row % 2 else "stroke")


class VaseExpert(WipeExpert):
    """:class:`WipeExpert` on a vase (:class:`~tactile_zoo.sim.vase.VaseWipe`): its strokes
    follow the curve a camera shows, and run past the stain by the sponge's half-length, since
    a flat sponge touches a convex vase only along its edge nearest the crown."""

    OVERRUN = 0.013
    #: The touch expert's stroke target less the curve and the hidden height, over seeds 0-5:
    #: -0.00252 to -0.00256 (std 0.7 mm along a stroke, as the contact tilts over the curve).
    blind_offset = -0.00254


# ---------------------------------------------------------------- Insertion (issue 22)
# All of its experts grip the plug after the blank frames, carry it over the socket (whose
# place the cameras show; read from the simulator, as the other experts do), lower it to just
# above the socket, insert it straight down, release it and retreat. They differ only in where
# they think the plug is in the grasp: InsertExpert(touch=True) reads it from the imprint on
# the DIGIT frames, touch=False assumes the mean offset (0), and the clever-blind
# tactile_zoo.sim.baselines.InsertSearcher searches.

#: Plug bottom above the socket's top (m) where the carry ends and the correction begins,
#: and where the straight insertion begins.
CARRY_HEIGHT = 0.05
PRE_INSERT = 0.003
#: Insertion speed (m per control step).
INSERT_SPEED = 0.0005


def imprint_centroid(change: np.ndarray, threshold: float = 8.0) -> float | None:
    """Intensity-weighted column centroid (pixels) of a background-subtracted grey change
    ``(H, W)``; pixels below ``threshold`` (grey levels, ~5x the sensor noise) count as 0.
    ``None`` where nothing is above it."""
    w = np.where(change > threshold, change, 0.0)
    total = float(w.sum())
    if total <= 0:
        return None
    cols = w.sum(axis=0)
    return float((cols * np.arange(len(cols))).sum() / total)


#: Which way each gel's columns run along world x (the right finger is mirrored).
IMPRINT_SIGNS = {"left": 1.0, "right": -1.0}


def imprint_shift(
    frames: Mapping[str, np.ndarray], background: Mapping[str, np.ndarray]
) -> float | None:
    """Mean signed column shift (pixels, along world x) of the imprints' centroids from the
    frames' centre, over the sensors in ``frames`` (``(H, W, 3)`` each, keyed by sensor name
    as in :data:`IMPRINT_SIGNS`) against their blank ``background``; ``None`` unless every
    sensor shows an imprint."""
    shifts = []
    for sensor, frame in frames.items():
        change = np.abs(np.asarray(frame, np.float32) - background[sensor]).mean(axis=-1)
        c = imprint_centroid(change)
        if c is None:
            return None
        shifts.append(IMPRINT_SIGNS[sensor] * (c - (change.shape[1] - 1) / 2))
    return float(np.mean(shifts)) if shifts else None


class InsertExpert(_Expert):
    """Grip, carry over the socket, correct for the plug's offset, insert, release, retreat.

    ``touch=True`` estimates the offset from the DIGIT frames (:func:`imprint_centroid`,
    :attr:`GAIN`), ``touch=False`` takes it as 0 (the offset range's mean).
    """

    #: Offset (m) per pixel of the two gels' mean centroid shift from the frame's centre:
    #: least squares against the plug's true place in the hand over seeds 100-115 (residual
    #: 0.05 mm); the gel's 15 mm over 240 columns alone would give 1/16000 (the imprint's
    #: blur and lip pull the centroid towards the middle).
    GAIN = 1.0 / 14660.0
    #: Frames the estimate averages (the newest ones: the plug can creep in the grasp).
    AVERAGE = 6
    #: Added to the aligned TCP's x (m): the mean of hole x - plug x where the plug enters
    #: the hole, with no trim, over seeds 100-115 (std 0.04 mm). The arm lags its command
    #: there (0.20 mm) and the plug sits 0.31 mm to -x of its offset from the TCP; untrimmed,
    #: every plug entered that far off the hole's centre, 0.17 mm inside the 0.6 mm clearance.
    TRIM = 0.000393

    def reset(self, obs: Observation) -> None:
        super().reset(obs)
        # Running sums of the blank frames (the mean is the tactile pipeline's background).
        self._blank_sum: dict[str, np.ndarray] = {}
        self._blank_count = 0
        self._background: dict[str, np.ndarray] = {}
        self._estimates: list[float] = []
        self.estimate = 0.0
        if self._starts_open():
            self._set("blank")
        elif self.touch:
            raise ValueError(
                "InsertExpert(touch=True) needs blank DIGIT frames first: build the station "
                "with grasp_at_start=False"
            )

    def _press_z(self) -> float:
        # The base expert's grasp reads the gels' force as a baseline; this one never does.
        return 0.0

    def _observe(self, obs: Observation) -> None:
        """Collect the blank frames, then read the imprint once the plug is gripped."""
        if not self.touch:
            return
        frames = {
            k[len(TACTILE_PREFIX) :]: v for k, v in obs.items() if k.startswith(TACTILE_PREFIX)
        }
        if not frames:
            raise KeyError("InsertExpert(touch=True) needs the DIGIT frames in the observation")
        if not self._background:
            for s, f in frames.items():
                total = self._blank_sum.setdefault(s, np.zeros(np.shape(f), np.float64))
                total += f
            self._blank_count += 1
            if self._blank_count >= DEFAULT_NUM_BACKGROUND_FRAMES:
                n = self._blank_count
                self._background = {
                    s: (b / n).astype(np.float32) for s, b in self._blank_sum.items()
                }
                self._blank_sum = {}
            return
        if self._phase not in ("grip", "start", "carry", "hover", "align"):
            return
        shift = imprint_shift(frames, self._background)
        if shift is not None:
            self.shift = shift
            self._estimates = [*self._estimates[1 - self.AVERAGE :], self.shift * self.GAIN]
            self.estimate = float(np.mean(self._estimates))

    def _plug_bottom_from_tcp(self, tcp_z: float) -> float:
        """The plug's bottom for a TCP height (the plug's height in the grasp is not hidden)."""
        task = self.station.task
        assert isinstance(task, Insertion)
        return tcp_z + GEL_HALF[2] - 2 * task.PLUG[2]

    def _z_for(self, height: float) -> float:
        """The TCP height that puts the plug's bottom ``height`` above the socket's top."""
        task = self.station.task
        assert isinstance(task, Insertion)
        return task.top + height - self._plug_bottom_from_tcp(0.0)

    def __call__(self, obs: Observation) -> np.ndarray:
        st = self.station
        task = st.task
        assert isinstance(task, Insertion)
        self._observe(obs)
        if self._phase in ("blank", "grip"):
            return self._grasp(task.HOLD_WIDTH)
        hole = task.socket_xy(st.scene)
        if self._phase == "start":
            self._start = self._tcp.copy()
            self._set("carry")
        if self._phase == "carry":
            if self._goto([*hole, self._tcp[2]], FAST):
                self._set("hover")
        elif self._phase == "hover":
            if self._goto([*hole, self._z_for(CARRY_HEIGHT)], FAST) and self._phase_t >= 4:
                self._set("align")
        elif self._phase == "align":
            target = [hole[0] - self.estimate + self.TRIM, hole[1], self._z_for(PRE_INSERT)]
            if self._goto(target, SLOW) and self._phase_t >= 8:
                self._set("insert")
        elif self._phase == "insert":
            target = [*self._tcp[:2], self._z_for(-task.depth - 0.002)]
            if self._goto(target, INSERT_SPEED) and self._phase_t >= 4:
                self._set("release")
        elif self._phase == "release":
            self._grip = GRIPPER_MAX
            self._goto(self._tcp, 1.0)
            if self._phase_t >= 8:
                self._set("retreat")
        elif self._phase == "retreat":
            self._goto([*self._tcp[:2], self._start[2]], SLOW)
        return self._action()


def make_expert(station: SimStation, *, touch: bool = True, **options: Any) -> Any:
    """The scripted expert of ``station``'s task, with its ``options`` (keyword arguments of
    its class: ``rows`` of :class:`WipeExpert`).

    Raises:
        KeyError: the task has no expert.
        TypeError: an option the task's expert does not take.
    """
    experts: list[tuple[type, type]] = [
        (TouchSqueeze, SqueezeExpert),
        (PressHold, PressExpert),
        (VaseWipe, VaseExpert),  # before Wipe, its base
        (Wipe, WipeExpert),
        (Insertion, InsertExpert),
    ]
    for task_type, expert in experts:
        if isinstance(station.task, task_type):
            taken = set(inspect.signature(expert).parameters) - {"station", "touch"}
            unknown = sorted(set(options) - taken)
            if unknown:
                raise TypeError(
                    f"{expert.__name__} ({station.task.name}) takes no option {unknown}; "
                    f"it takes {sorted(taken) or 'none'}"
                )
            return expert(station, touch=touch, **options)
    raise KeyError(f"no scripted expert for task {station.task.name!r}")


def run_scripted_episode(
    station: SimStation,
    policy: Any,
    *,
    seed: int | None = None,
    after_step: Callable[[], None] | None = None,
) -> None:
    """One episode of a scripted policy (an expert or a clever-blind baseline): reset
    ``station`` (with ``seed``), reset ``policy`` with the first observation, then apply its
    action to each observation until the episode is done, calling ``after_step()`` after each
    step (to read the simulator as the episode goes)."""
    obs = station.reset(seed=seed)
    policy.reset(obs)
    while not station.done:
        station.apply(policy(obs))
        obs = station.observe()
        if after_step is not None:
            after_step()
