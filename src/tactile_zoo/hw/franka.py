"""Franka FR3 arms (and the Franka Hand) through ``franky-control`` (extra ``tactile-zoo[hw]``).

franky bundles libfranka 0.21 (FR3 system >= 5.9). Its motions run in franky's 1 kHz C++ loop:
:meth:`FrankaArm.track` feeds a joint impedance tracking motion (the follower of a teleoperation,
a policy's targets), :meth:`FrankaArm.command_torque` a torque motion (the leader's force
feedback; franky stops it when no torque arrives for 50 ms). On a kernel without real-time
scheduling construct with ``realtime=False`` (the default; ``RealtimeConfig.Ignore``): fine for
franky-sim, marginal on a real robot (docs/hardware.md). ``franky`` and ``pylibfranka`` cannot
be imported in one process.

:class:`Arm` is the interface the station and the teleoperation use; :class:`FrankaArm` is the
real one, :class:`tactile_zoo.hw.fakes.FakeArm` an in-memory one.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .device import DeviceError, DeviceNotConnectedError, DeviceNotFoundError, import_sdk

logger = logging.getLogger(__name__)

#: FR3 joint position limits (rad), as in the FR3 datasheet and franky-sim's MJCF.
FR3_Q_MIN = (-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159)
FR3_Q_MAX = (2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159)
#: FR3 joint velocity limits (rad/s), datasheet.
FR3_DQ_MAX = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
#: FR3 joint torque limits (Nm).
FR3_TAU_MAX = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
#: A neutral start configuration (rad), franky-sim's initial pose.
FR3_HOME = (0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785)
#: Franka Hand opening range (m).
GRIPPER_MAX_WIDTH = 0.08
#: Default joint impedance gains of the tracking motion (Nm/rad, Nms/rad).
DEFAULT_STIFFNESS = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
DEFAULT_DAMPING = (50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0)

# franky can lose a stop that arrives while an asynchronous motion is still starting; the
# motion then runs on and an unbounded join (or the robot's destructor) waits forever. A stop
# is therefore repeated until the motion has ended: this often, waiting this long each time.
_STOP_TRIES = 50
_STOP_WAIT_S = 0.1
# ... and a started motion is waited for until the robot runs it (its mode Move: 2-8 ms on
# franky-sim), so that no stop can arrive in that window at all.
_START_WAIT_S = 2.0


def _vec7(value: Any, what: str) -> np.ndarray:
    arr = np.asarray(value, np.float64)
    if arr.shape != (7,) or not np.isfinite(arr).all():
        raise ValueError(f"{what}: expected 7 finite values, got {np.asarray(value).tolist()}")
    return arr


@runtime_checkable
class Arm(Protocol):
    """A 7-joint arm with a gripper, as :class:`~tactile_zoo.hw.station.FR3Station` and
    :class:`~tactile_zoo.hw.teleop.BilateralTeleop` use it. Vectors are float ``(7,)``."""

    name: str

    def connect(self) -> Any: ...

    def joint_positions(self) -> np.ndarray: ...

    def joint_velocities(self) -> np.ndarray: ...

    def external_torques(self) -> np.ndarray: ...

    def gripper_width(self) -> float: ...

    def gripper_closed(self) -> bool: ...

    def set_gripper(self, closed: bool) -> None: ...

    def track(self, q: np.ndarray) -> None: ...

    def move_to(self, q: np.ndarray, *, speed_factor: float = 0.1) -> None: ...

    def command_torque(self, tau: np.ndarray) -> None: ...

    def hold(self) -> None: ...

    def close(self) -> None: ...


class FrankaArm:
    """One FR3 (+ optional Franka Hand) over franky.

    Args:
        host: The robot's FCI address (franky-sim: its loopback address, e.g. ``127.0.0.2``).
        realtime: Enforce real-time scheduling (a PREEMPT_RT kernel); ``False`` ignores it.
        gripper: Connect the Franka Hand too (port 1338 of the same host).
        stiffness: Joint impedance stiffness of :meth:`track` (Nm/rad).
        damping: Joint impedance damping of :meth:`track` (Nms/rad).
        speed_factor: Relative dynamics factor (0..1] of :meth:`move_to`.
        grasp_force: Force (N) of a gripper close.
        gripper_speed: Finger speed (m/s).
        torque_timeout_s: A torque motion not refreshed for this long stops (franky's safety;
            50 ms on a real robot).
    """

    def __init__(
        self,
        host: str,
        *,
        realtime: bool = False,
        gripper: bool = True,
        stiffness: tuple[float, ...] = DEFAULT_STIFFNESS,
        damping: tuple[float, ...] = DEFAULT_DAMPING,
        speed_factor: float = 0.1,
        grasp_force: float = 20.0,
        gripper_speed: float = 0.05,
        torque_timeout_s: float = 0.05,
        name: str | None = None,
    ) -> None:
        self.host = host
        self.name = name or f"FR3@{host}"
        self.realtime = realtime
        self.use_gripper = gripper
        self.stiffness = _vec7(stiffness, f"{self.name} stiffness")
        self.damping = _vec7(damping, f"{self.name} damping")
        if not 0 < speed_factor <= 1:
            raise ValueError(f"{self.name}: speed_factor must be in (0, 1], got {speed_factor}")
        self.speed_factor = speed_factor
        self.grasp_force = grasp_force
        self.gripper_speed = gripper_speed
        self.torque_timeout_s = torque_timeout_s
        self._franky: Any = None
        self._robot: Any = None
        self._gripper: Any = None
        self._motion: Any = None
        self._mode: str | None = None  # "track" | "torque" | None
        self._closed = False
        self._gripper_thread: _GripperThread | None = None
        self._lock = threading.RLock()

    # ------------------------------------------------------------------ connection
    def connect(self) -> FrankaArm:
        if self._robot is not None:
            return self
        franky = import_sdk("franky", "FrankaArm")
        config = franky.RealtimeConfig.Enforce if self.realtime else franky.RealtimeConfig.Ignore
        try:
            self._robot = franky.Robot(self.host, realtime_config=config)
            self._gripper = franky.Gripper(self.host) if self.use_gripper else None
        except franky.NetworkException as err:
            self._robot = None
            raise DeviceNotFoundError(f"{self.name}: cannot reach the robot: {err}") from err
        except franky.Exception as err:
            self._robot = None
            raise DeviceError(f"{self.name}: {err}") from err
        self._franky = franky
        self._robot.relative_dynamics_factor = self.speed_factor
        if self._robot.has_errors:
            self._robot.recover_from_errors()
        logger.info("%s: connected (realtime=%s)", self.name, self.realtime)
        return self

    def close(self) -> None:
        """Stop any motion, abort a running gripper command and drop the connection."""
        with self._lock:
            if self._robot is None:
                return
            if self._gripper_thread is not None:
                # A grasp blocks in libfranka until it ends (on franky-sim: never); left
                # running, it outlives the connection and keeps polling a dead server.
                self._gripper_thread.shutdown()
                self._gripper_thread = None
            try:
                if self._mode is not None:
                    self._halt(self._robot)
                else:
                    self._robot.stop()
            except (self._franky.Exception, DeviceError) as err:
                logger.warning("%s: stop on close failed: %s", self.name, err)
            self._robot, self._gripper, self._motion, self._mode = None, None, None, None

    def __enter__(self) -> FrankaArm:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _require(self) -> Any:
        if self._robot is None:
            raise DeviceNotConnectedError(f"{self.name}: not connected (call connect() first)")
        return self._robot

    def _call(self, what: str, fn: Any, *args: Any) -> Any:
        try:
            return fn(*args)
        except self._franky.Exception as err:
            raise DeviceError(f"{self.name}: {what}: {err}") from err

    # ------------------------------------------------------------------ state
    def _state(self) -> Any:
        robot = self._require()
        return self._call("reading the state", lambda: robot.state)

    def joint_positions(self) -> np.ndarray:
        """Measured joint positions ``q`` (rad)."""
        return np.asarray(self._state().q, np.float64)

    def joint_velocities(self) -> np.ndarray:
        """Measured joint velocities ``dq`` (rad/s)."""
        return np.asarray(self._state().dq, np.float64)

    def external_torques(self) -> np.ndarray:
        """Estimated external joint torques ``tau_ext_hat_filtered`` (Nm). franky-sim reports the
        applied torques here, not contact ones."""
        return np.asarray(self._state().tau_ext_hat_filtered, np.float64)

    def commanded_torques(self) -> np.ndarray:
        """Desired joint torques ``tau_J_d`` of the running motion (Nm)."""
        return np.asarray(self._state().tau_J_d, np.float64)

    def gripper_width(self) -> float:
        """Finger opening (m); 0 without a gripper."""
        if self._gripper is None:
            return 0.0
        return float(self._call("reading the gripper", lambda: self._gripper.width))

    def gripper_closed(self) -> bool:
        """True after a close command (until the next open): the grasp state the policy was
        trained with, independent of the object's width."""
        return self._closed

    # ------------------------------------------------------------------ commands
    def set_gripper(self, closed: bool) -> None:
        """Close (grasp with :attr:`grasp_force`) or open; returns at once, repeats are ignored.

        The command runs on the gripper's own thread: libfranka's gripper calls block until the
        fingers stop (about a second), longer than a control step. A command that arrives while
        another is running aborts it (``Gripper.stop``) and runs next.
        """
        if self._gripper is None or bool(closed) == self._closed:
            return
        self._closed = bool(closed)
        if self._gripper_thread is None:
            self._gripper_thread = _GripperThread(self)
        self._gripper_thread.request(self._closed)

    def _run_gripper_command(self, closed: bool) -> None:
        g = self._gripper
        if g is None:
            return
        if closed:
            # A wide epsilon: any width counts as grasped, so the fingers keep pressing.
            self._call("gripper", g.grasp, 0.0, self.gripper_speed, self.grasp_force, 1.0, 1.0)
        else:
            self._call("gripper", g.move, GRIPPER_MAX_WIDTH, self.gripper_speed)

    def track(self, q: np.ndarray) -> None:
        """Set the joint impedance target to ``q`` (rad), starting the tracking motion if
        needed; franky's 1 kHz loop applies ``K (q - q_meas) - D dq_meas``."""
        q = np.clip(_vec7(q, f"{self.name} target"), FR3_Q_MIN, FR3_Q_MAX)
        with self._lock:
            robot = self._require()
            if self._mode != "track":
                self._stop_motion()
                franky = self._franky
                motion = franky.JointImpedanceTrackingMotion(
                    stiffness=self.stiffness, damping=self.damping
                )
                motion.set_reference(franky.JointReference(q=q, dq=np.zeros(7)))
                self._start(robot, motion, "starting the tracking motion")
                self._motion, self._mode = motion, "track"
                return
            self._motion.set_reference(self._franky.JointReference(q=q, dq=np.zeros(7)))

    def command_torque(self, tau: np.ndarray) -> None:
        """Command joint torques (Nm, on top of the robot's gravity compensation), starting
        the torque motion if needed; repeat within 50 ms or franky stops it."""
        tau = np.clip(_vec7(tau, f"{self.name} torque"), -np.asarray(FR3_TAU_MAX), FR3_TAU_MAX)
        with self._lock:
            robot = self._require()
            if self._mode != "torque":
                self._stop_motion()
                motion = self._franky.SimpleTorqueMotion(
                    initial_torque=tau, signal_timeout=self.torque_timeout_s
                )
                self._start(robot, motion, "starting the torque motion")
                self._motion, self._mode = motion, "torque"
                return
            self._motion.set_torque(tau)

    def move_to(
        self,
        q: np.ndarray,
        *,
        speed_factor: float | None = None,
        settle_tol: float = 0.005,
        settle_s: float = 3.0,
    ) -> None:
        """Move to ``q`` (rad) with a joint motion and return when there (blocking): the
        joints within ``settle_tol`` rad of ``q``, or ``settle_s`` after the motion ended."""
        q = np.clip(_vec7(q, f"{self.name} move_to"), FR3_Q_MIN, FR3_Q_MAX)
        with self._lock:
            robot = self._require()
            self._stop_motion()
            motion = self._franky.JointMotion(
                q.tolist(), relative_dynamics_factor=speed_factor or self.speed_factor
            )
            self._call("move_to", lambda: robot.move(motion, asynchronous=False))
        # The motion ends at the commanded target; wait for the measured joints to settle there
        # (a real FR3 already is; a simulated one may still be catching up).
        deadline = time.monotonic() + settle_s
        while np.abs(self.joint_positions() - q).max() > settle_tol and time.monotonic() < deadline:
            time.sleep(0.02)

    def hold(self) -> None:
        """Keep the current configuration: impedance tracking of the measured ``q``."""
        q = self.joint_positions()
        with self._lock:
            if self._mode == "torque":
                self._stop_motion()
            self.track(q)

    def _start(self, robot: Any, motion: Any, what: str) -> None:
        """Start ``motion`` asynchronously; return once the robot reports it running (see
        ``_START_WAIT_S``)."""
        self._call(what, lambda: robot.move(motion, asynchronous=True))
        modes = self._franky.RobotMode
        deadline = time.monotonic() + _START_WAIT_S
        mode = None
        while time.monotonic() < deadline:
            mode = self._call(what, lambda: robot.state.robot_mode)
            if mode == modes.Move:
                return
            if mode != modes.Idle:  # a reflex or a user stop: the motion failed at its start
                break
            time.sleep(0.001)
        # The motion's own error says more than the mode; a join raises it.
        self._call(what, robot.join_motion, 0.0)
        raise DeviceError(
            f"{self.name}: {what}: the robot did not run the motion within {_START_WAIT_S} s "
            f"(robot mode {mode})"
        )

    def _halt(self, robot: Any) -> None:
        """Stop the running motion and wait until it has ended (see ``_STOP_TRIES``)."""
        for _ in range(_STOP_TRIES):
            try:
                robot.stop()
                if robot.join_motion(_STOP_WAIT_S):
                    return
            except self._franky.Exception as err:  # e.g. the torque signal had timed out
                logger.info("%s: the previous motion ended with: %s", self.name, err)
                return
        raise DeviceError(
            f"{self.name}: the running motion did not stop after {_STOP_TRIES} stops "
            f"{_STOP_WAIT_S} s apart"
        )

    def _stop_motion(self) -> None:
        robot = self._require()
        if self._mode is not None:
            self._halt(robot)
        if robot.has_errors:
            self._call("recovering from errors", robot.recover_from_errors)
        self._motion, self._mode = None, None


class _GripperThread:
    """Runs one arm's gripper commands off the control loop, newest request first.

    A request while a command runs aborts that command (libfranka's ``Gripper.stop``, whose
    blocking call then returns) so an open never waits for a grasp to finish. Errors are logged
    (the next request tries again); the thread is a daemon and ends with the process.
    """

    def __init__(self, arm: FrankaArm) -> None:
        self._arm = arm
        self._cond = threading.Condition()
        self._pending: bool | None = None
        self._busy = False
        self._stopped = False
        self._thread = threading.Thread(target=self._loop, name=f"gripper-{arm.name}", daemon=True)
        self._thread.start()

    def request(self, closed: bool) -> None:
        with self._cond:
            self._pending = closed
            busy = self._busy
            self._cond.notify()
        if busy:
            self._abort_running()

    def _abort_running(self) -> None:
        # libfranka's blocking grasp/move returns once stopped. An abort that fails must stop
        # neither the control loop (request) nor closing (shutdown).
        gripper = self._arm._gripper
        if gripper is None:
            return
        try:
            gripper.stop()
        except Exception as err:
            logger.warning("%s: aborting the gripper command failed: %s", self._arm.name, err)

    def shutdown(self, timeout_s: float = 5.0) -> None:
        """Abort the running command (if any) and end the thread."""
        with self._cond:
            self._stopped, self._pending = True, None
            busy = self._busy
            self._cond.notify()
        if busy:
            self._abort_running()
        self._thread.join(timeout=timeout_s)
        if self._thread.is_alive():
            logger.warning(
                "%s: the gripper command did not end within %s s", self._arm.name, timeout_s
            )

    def _loop(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._stopped:
                    self._cond.wait()
                if self._stopped or self._pending is None:
                    return
                closed, self._pending = self._pending, None
                self._busy = True
            try:
                self._arm._run_gripper_command(closed)
            except DeviceError as err:
                logger.warning("%s", err)
            finally:
                with self._cond:
                    self._busy = False
