"""Bilateral teleoperation of a follower FR3 by a leader FR3 (the paper's eq. 1-2).

The control law, for joint vectors::

    follower:  tau_f = Kp (q_lead - q_fol) - Kd dq_fol
    leader:    tau_l = -G_h tau_ext_fol,        G_h in [1, 1.5]

:func:`bilateral_law` evaluates it as a pure function with the limits of a
:class:`TeleopConfig`; :class:`BilateralTeleop` runs it in a thread at ``rate_hz``. The
follower's term is sent as a joint impedance target (``q_fol + e`` with the limited error ``e``,
stiffness Kp, damping Kd): franky's 1 kHz loop then applies exactly ``Kp e - Kd dq_fol``
between two ticks of the Python loop. The leader's torque is sent as a torque command.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..rollout.safety import CommandGuard, UnsafeCommand
from .device import DeviceError
from .franka import FR3_DQ_MAX, FR3_Q_MAX, FR3_Q_MIN, FR3_TAU_MAX, Arm

logger = logging.getLogger(__name__)

#: Range of the force-feedback gain G_h (paper).
FEEDBACK_GAIN_RANGE = (1.0, 1.5)


@dataclass(frozen=True)
class TeleopConfig:
    """Gains and limits of the bilateral law.

    Attributes:
        kp: Follower stiffness per joint (Nm/rad).
        kd: Follower damping per joint (Nms/rad).
        feedback_gain: G_h, the scale of the follower's external torque fed back to the
            leader, in [1, 1.5].
        follower_torque_limit: Largest follower torque per joint (Nm); the tracking error is
            limited so that the stiffness term stays within it.
        leader_torque_limit: Largest feedback torque per joint on the leader (Nm).
        velocity_limit: Follower joint speed (rad/s) above which the stiffness term no longer
            pushes further in the direction of motion (only damping acts).
        rate_hz: Rate of the teleoperation loop.
        force_feedback: Send the feedback torque to the leader; off, the leader is left free
            (moved by hand in gravity compensation, or by a script in tests).
    """

    kp: tuple[float, ...] = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
    kd: tuple[float, ...] = (50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0)
    feedback_gain: float = 1.0
    follower_torque_limit: tuple[float, ...] = FR3_TAU_MAX
    leader_torque_limit: tuple[float, ...] = (10.0, 10.0, 10.0, 10.0, 3.0, 3.0, 3.0)
    velocity_limit: tuple[float, ...] = tuple(0.5 * v for v in FR3_DQ_MAX)
    rate_hz: float = 200.0
    force_feedback: bool = True

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "follower_torque_limit", "leader_torque_limit", "velocity_limit"):
            value = np.asarray(getattr(self, name), np.float64)
            if value.shape != (7,) or not np.isfinite(value).all():
                raise ValueError(
                    f"TeleopConfig.{name}: expected 7 finite values, got {getattr(self, name)}"
                )
            positive = name != "kd"
            if (value <= 0).any() if positive else (value < 0).any():
                raise ValueError(
                    f"TeleopConfig.{name}: expected values "
                    f"{'> 0' if positive else '>= 0'}, got {getattr(self, name)}"
                )
            object.__setattr__(self, name, tuple(float(v) for v in value))
        lo, hi = FEEDBACK_GAIN_RANGE
        if not lo <= self.feedback_gain <= hi:
            raise ValueError(
                f"TeleopConfig.feedback_gain: G_h must be in [{lo}, {hi}] "
                f"(paper), got {self.feedback_gain}"
            )
        if (np.asarray(self.follower_torque_limit) > np.asarray(FR3_TAU_MAX)).any():
            raise ValueError(
                f"TeleopConfig.follower_torque_limit: at most the FR3's "
                f"{FR3_TAU_MAX}, got {self.follower_torque_limit}"
            )
        if self.rate_hz <= 0:
            raise ValueError(f"TeleopConfig.rate_hz must be positive, got {self.rate_hz}")


@dataclass(frozen=True)
class BilateralCommand:
    """One evaluation of the law (all float ``(7,)``).

    Attributes:
        follower_target: Impedance target ``q_fol + e`` (rad), inside the FR3 joint limits.
        follower_torque: ``Kp e - Kd dq_fol`` clipped to the follower torque limit (Nm).
        leader_torque: ``-G_h tau_ext_fol`` clipped to the leader torque limit (Nm).
    """

    follower_target: np.ndarray
    follower_torque: np.ndarray
    leader_torque: np.ndarray


def bilateral_law(
    q_lead: Sequence[float] | np.ndarray,
    q_fol: Sequence[float] | np.ndarray,
    dq_fol: Sequence[float] | np.ndarray,
    tau_ext_fol: Sequence[float] | np.ndarray,
    config: TeleopConfig,
) -> BilateralCommand:
    """The paper's bilateral law with ``config``'s limits (module docstring); pure.

    Within the limits it is exactly eq. 1-2. The limits: the tracking error ``e = q_lead -
    q_fol`` is clipped to ``|Kp e| <= follower_torque_limit`` and so that ``q_fol + e`` stays in
    the FR3 joint limits; where ``|dq_fol| > velocity_limit`` and ``e`` would push further along
    ``dq_fol``, ``e`` is zero (damping only); both torques are clipped to their limits.
    """
    arrays = []
    for name, value in (
        ("q_lead", q_lead),
        ("q_fol", q_fol),
        ("dq_fol", dq_fol),
        ("tau_ext_fol", tau_ext_fol),
    ):
        arr = np.asarray(value, np.float64)
        if arr.shape != (7,) or not np.isfinite(arr).all():
            raise ValueError(f"bilateral_law: {name} must be 7 finite values, got {arr.tolist()}")
        arrays.append(arr)
    q_lead_a, q_fol_a, dq_fol_a, tau_ext_a = arrays
    kp, kd = np.asarray(config.kp), np.asarray(config.kd)
    tau_f_max = np.asarray(config.follower_torque_limit)
    e_max = tau_f_max / kp
    e = np.clip(q_lead_a - q_fol_a, -e_max, e_max)
    target = np.clip(q_fol_a + e, FR3_Q_MIN, FR3_Q_MAX)
    e = target - q_fol_a
    too_fast = (np.abs(dq_fol_a) > np.asarray(config.velocity_limit)) & (e * dq_fol_a > 0)
    e = np.where(too_fast, 0.0, e)
    target = np.where(too_fast, np.clip(q_fol_a, FR3_Q_MIN, FR3_Q_MAX), target)
    tau_f = np.clip(kp * e - kd * dq_fol_a, -tau_f_max, tau_f_max)
    tau_l_max = np.asarray(config.leader_torque_limit)
    tau_l = np.clip(-config.feedback_gain * tau_ext_a, -tau_l_max, tau_l_max)
    return BilateralCommand(target, tau_f, tau_l)


@dataclass
class TeleopStats:
    """Counters of a running :class:`BilateralTeleop`.

    Attributes:
        steps: Loop iterations done.
        overruns: Iterations that took longer than one period.
        last: The last command sent (None before the first).
    """

    steps: int = 0
    overruns: int = 0
    last: BilateralCommand | None = None


class BilateralTeleop:
    """Run :func:`bilateral_law` between a leader and a follower :class:`~tactile_zoo.hw.franka.Arm`.

    ``start()`` runs the loop in a thread at ``config.rate_hz`` (``step()`` is one iteration,
    for a caller-driven loop); ``stop()`` ends it and holds both arms. The gripper follows the
    leader's gripper (closed when it is). A device error in the loop stops it, holds the
    follower, and is re-raised by the next :meth:`action`/:meth:`stop`.

    As an action source of a :class:`~tactile_zoo.rollout.Recorder`, :meth:`action` returns the
    current follower target and gripper command, ``(8,)`` in the FR3 station's action layout.

    Every follower target passes :attr:`guard`
    (:class:`~tactile_zoo.rollout.safety.CommandGuard`): inside the FR3 joint limits and within
    the law's tracking-error bound (``follower_torque_limit / kp`` per joint) of the measured
    follower position. A non-finite or out-of-range reading of either arm holds both arms and
    raises :class:`~tactile_zoo.hw.device.DeviceError` naming it; nothing is sent.
    """

    def __init__(self, leader: Arm, follower: Arm, config: TeleopConfig | None = None) -> None:
        self.leader = leader
        self.follower = follower
        self.config = config or TeleopConfig()
        joints = tuple(f"joint{i}" for i in range(1, 8))
        #: The safety invariants of every follower target (class docstring).
        self.guard = CommandGuard(
            names=joints,
            low=np.asarray(FR3_Q_MIN),
            high=np.asarray(FR3_Q_MAX),
            max_step=np.asarray(self.config.follower_torque_limit) / np.asarray(self.config.kp),
            state_index={j: j for j in range(7)},
            state_dim=7,
        )
        self.stats = TeleopStats()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._lock = threading.Lock()

    def step(self) -> BilateralCommand:
        """Read both arms, evaluate the law, send the follower target and the leader torque."""
        q_lead = self.leader.joint_positions()
        q_fol = self.follower.joint_positions()
        try:
            for arm, q in ((self.leader, q_lead), (self.follower, q_fol)):
                self.guard.require_state(q, arm.name)
            command = bilateral_law(
                q_lead,
                q_fol,
                self.follower.joint_velocities(),
                self.follower.external_torques(),
                self.config,
            )
            target = self.guard.command(command.follower_target, q_fol)
        except (UnsafeCommand, ValueError) as err:
            self._hold_both()
            raise DeviceError(f"teleoperation held: {err}") from err
        command = BilateralCommand(target, command.follower_torque, command.leader_torque)
        self.follower.track(command.follower_target)
        if self.config.force_feedback:
            self.leader.command_torque(command.leader_torque)
        closed = self.leader.gripper_closed()
        self.follower.set_gripper(closed)
        with self._lock:
            self.stats.steps += 1
            self.stats.last = command
        return command

    def start(self) -> BilateralTeleop:
        if self._thread is not None:
            return self
        self._stop.clear()
        self._error = None
        self.stats = TeleopStats()
        self._thread = threading.Thread(target=self._loop, name="tactile_zoo teleop", daemon=True)
        self._thread.start()
        return self

    def _loop(self) -> None:
        period = 1.0 / self.config.rate_hz
        next_t = time.monotonic()
        try:
            while not self._stop.is_set():
                self.step()
                next_t += period
                delay = next_t - time.monotonic()
                if delay < 0:
                    self.stats.overruns += 1
                    next_t = time.monotonic()
                self._stop.wait(max(0.0, delay))
        except BaseException as err:  # kept for the caller; the arms are held
            logger.error("teleoperation stopped: %s", err)
            self._error = err
            self._hold_both()

    def _hold_both(self) -> None:
        for arm in (self.follower, self.leader):
            try:
                arm.hold()
            except Exception as hold_err:  # the arm that failed may not answer
                logger.error("%s: hold failed: %s", arm.name, hold_err)

    def _raise_error(self) -> None:
        if self._error is not None:
            raise DeviceError(f"teleoperation stopped: {self._error}") from self._error

    def action(self) -> np.ndarray:
        """The follower target + gripper command now, float ``(8,)`` (station action order)."""
        self._raise_error()
        with self._lock:
            last = self.stats.last
        target = last.follower_target if last is not None else self.follower.joint_positions()
        return np.concatenate([target, [1.0 if self.leader.gripper_closed() else 0.0]])

    # The ActionSource protocol of the rollout Recorder: reset(obs), __call__(obs) -> action.
    def reset(self, obs: Any) -> None:
        """Start an episode: stop a running loop, bring the leader to the follower's
        configuration (so that the follower does not jump), start the loop."""
        self.stop()
        self.leader.move_to(self.follower.joint_positions())
        self.start()

    def __call__(self, obs: Any) -> np.ndarray:
        return self.action()

    def stop(self) -> None:
        """End the loop and hold both arms; re-raise an error the loop stopped on."""
        thread = self._thread
        if thread is not None:
            self._stop.set()
            thread.join(timeout=5.0)
            self._thread = None
            if self._error is None:
                self.follower.hold()
                self.leader.hold()
        self._raise_error()

    def __enter__(self) -> BilateralTeleop:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
