"""Server mode: the simulated scene under franky-sim's libfranka-protocol server.

``mode="fast"`` (:class:`~tactile_zoo.sim.env.SimStation`) steps the scene from Python with
MuJoCo's position servos. Server mode runs the *same* scene (table, task objects, gels,
hidden parameters) in a child process under franky-sim's ``SimulationServer``: the robot
speaks the libfranka protocol on a loopback address (robot port 1337, Franka Hand 1338), so
the hardware adapters (:class:`tactile_zoo.hw.FrankaArm`, franky) drive it exactly as they
drive a real FR3: joint motions, impedance tracking, torques, gripper grasps.

What differs from fast mode, on purpose:

- franky-sim controls the joints with torques at 1 kHz (``qfrc_applied``, its own gravity
  compensation from Pinocchio), so the scene's position servos and gravity compensation are
  switched off and the time step is 1 ms; the loop is real-time bound (about 0.9x real time
  on a 2-core CPU): a mode for testing robot code, not for recording demonstrations;
- no images: the cameras and DIGITs are not rendered (the ``<tactile>`` sensors are off).
  Instead the child prints a status line ten times a second with what the gels feel (the
  solver's normal forces), the task's stage outcomes (its detectors run at the control rate,
  30 Hz) and the object's position; :class:`SimServer` parses them.

Start it from Python with :class:`SimServer` (a context manager) or from a shell with
``tactile-zoo sim serve --task TouchSqueeze --host 127.0.0.2``. Needs the ``sim`` extra and
franky-sim's full install (pinocchio), which server mode imports in the child only.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..rollout.process import LIBFRANKA_ROBOT_PORT, server_process
from ._gl import SIM_EXTRA_HINT, import_mujoco
from .catalog import SIM_TASKS, make_task
from .env import SimStation
from .options import add_serve_arguments
from .physics import gel_touch
from .scene import CONTROL_HZ
from .task_base import Task

#: Prefix of the child's status lines on stdout (each followed by one JSON object).
STATUS_PREFIX = "tactile_zoo.sim.server "
#: Physics time step of server mode (s): franky-sim's control loop is 1 kHz.
SERVER_TIMESTEP = 0.001
#: Status lines per simulated second.
STATUS_HZ = 10.0
# franky-sim's Franka Hand model: finger PD stiffness (N/m), speed (m/s) and force (N) limits.
_FRANKY_HAND_KP = 1000.0
_FRANKY_HAND_SPEED = 0.05
_FRANKY_HAND_FORCE = 70.0


# ---------------------------------------------------------------------------- the child side
def _scene_simulator(task: Task, seed: int) -> Any:
    """A franky-sim ``MujocoSimulator`` whose model is the :class:`SimStation` scene of
    ``task`` at the start of episode ``seed``, with one robot added (names unprefixed)."""
    try:
        from franky_sim.mujoco_simulator import MujocoSimulator
    except ImportError as err:
        raise ImportError(
            f"sim server mode needs franky-sim's simulator: {SIM_EXTRA_HINT}"
        ) from err
    mj = import_mujoco()
    # The episode's start exactly as fast mode makes it for this seed (placement, hidden
    # parameters, an in-hand object settled between the closed fingers), then handed over.
    station = SimStation(task, cameras=(), tactile=False, grasp_at_start=True)
    station.reset(seed=seed)
    scene, model, data = station.scene, station.model, station.data
    touch = station.touch()
    q0, width = station.qpos, station.gripper_width
    # franky-sim's finger PD (1000 N/m per finger) presses with the force the gels feel now.
    squeeze = float(np.mean([t.normal for t in touch.values()]))
    hand_goal = max(0.0, width - 2 * squeeze / _FRANKY_HAND_KP)
    model.opt.timestep = SERVER_TIMESTEP
    # franky-sim's finger PD drives the hand (the scene's servo gains are zeroed below) with
    # the task's finger armature. With the scene's light one (0.05, not TouchSqueeze's 0.5 of
    # its rigid servo) the fingers chattered by 0.1-0.14 mm on TouchSqueeze's block under that
    # PD (mujoco 4.1.0, seed 5), so franky-sim's grasp never settled and never answered (its
    # stop does not answer a grasp either) and the gripper thread outlived FrankaArm.close().
    # franky-sim adds gravity torques itself and reads no sensor: no gravcomp, no tactile pass.
    model.body_gravcomp[:] = 0.0
    model.opt.disableflags |= int(mj.mjtDisableBit.mjDSBL_SENSOR)
    for act in (*scene.arm_actuators, scene.gripper_actuator):
        model.actuator_gainprm[act, :] = 0.0
        model.actuator_biasprm[act, :] = 0.0

    class SceneSimulator(MujocoSimulator):  # type: ignore[misc]
        """franky-sim's MuJoCo simulator on the tactile_zoo scene instead of its own."""

        def _start(self) -> None:
            self._mj_model, self._mj_data = model, data
            robot = self._robots[0]
            robot._attach_to_scene(model, data, "")
            data.qfrc_applied[:] = 0.0
            mj.mj_forward(model, data)

    sim = SceneSimulator()
    robot = sim.add_robot(initial_q=tuple(float(v) for v in q0), initial_hand_width=float(width))
    if squeeze > 0:
        robot.set_hand_goal(hand_goal, _FRANKY_HAND_SPEED, _FRANKY_HAND_FORCE)
    sim.tz_scene = scene
    return sim


def _status(task: Task, scene: Any, data: Any, touch: dict[str, Any]) -> dict[str, Any]:
    status: dict[str, Any] = {
        "time": float(data.time),
        "task": task.name,
        "params": task.params,
        "stages": task.stages(),
        "normal": {s: float(t.normal) for s, t in touch.items()},
        "q": [float(v) for v in data.qpos[scene.arm_qpos]],
        "gripper_width": float(data.qpos[scene.finger_qpos].sum()),
    }
    position = getattr(task, "object_position", None)
    if callable(position):
        status["object"] = [float(v) for v in position(data)]
    return status


def serve(
    task: str = "TouchSqueeze",
    host: str = "127.0.0.2",
    *,
    seed: int = 0,
    realtime: float = 1.0,
    write: Callable[[str], None] | None = None,
) -> None:
    """Run the scene under franky-sim's server on ``host`` until interrupted (the child
    process of :class:`SimServer`; ``tactile-zoo sim serve``).

    Args:
        task: Task name (:data:`~tactile_zoo.sim.catalog.SIM_TASKS`).
        host: Loopback address to bind (robot port 1337, gripper 1338).
        seed: The episode's seed (object placement, hidden parameters).
        realtime: Real-time factor of franky-sim's loop (1.0: paced at real time).
        write: Where status lines go (default: stdout, flushed).
    """
    try:
        import franky_sim
    except ImportError as err:
        raise ImportError(f"sim server mode needs franky-sim: {SIM_EXTRA_HINT}") from err

    def emit(line: str) -> None:
        if write is not None:
            write(line)
        else:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    the_task = make_task(task)
    sim = _scene_simulator(the_task, seed)
    scene = sim.tz_scene
    control_every = max(1, round(1.0 / (CONTROL_HZ * SERVER_TIMESTEP)))
    status_every = max(1, round(1.0 / (STATUS_HZ * SERVER_TIMESTEP)))
    steps = 0
    touch: dict[str, Any] = {}

    def after_step(s: Any) -> None:
        nonlocal steps, touch
        steps += 1
        if steps % control_every == 0:
            touch = gel_touch(scene, s.data)
            the_task.update(scene, s.data, touch)
        if steps % status_every == 0:
            emit(STATUS_PREFIX + json.dumps(_status(the_task, scene, s.data, touch)))

    sim.register_post_step_callback(after_step)
    with sim, franky_sim.SimulationServer(sim, hostname_candidates=[host]) as server:
        first = _status(the_task, scene, sim.data, gel_touch(scene, sim.data))
        emit(STATUS_PREFIX + json.dumps(first))
        with contextlib.suppress(KeyboardInterrupt):
            server.run_forever(realtime)


# ---------------------------------------------------------------------------- the parent side
class SimServer:
    """The simulated scene served over the libfranka protocol by a child process.

    Use as a context manager; inside it, connect a :class:`tactile_zoo.hw.FrankaArm` to
    :attr:`host`::

        with SimServer("TouchSqueeze", host="127.0.0.2") as server:
            arm = FrankaArm(server.host).connect()
            ...
            server.wait_for(lambda s: s["stages"]["grasp"])

    Args:
        task: Task name (:data:`~tactile_zoo.sim.catalog.SIM_TASKS`).
        host: Loopback address for the robot (one per server; other processes may hold
            ``127.0.0.x``: pick a block of your own).
        seed: The episode's seed.
        realtime: Real-time factor of the child's loop.
        timeout_s: How long to wait for the server to come up.
    """

    def __init__(
        self,
        task: str = "TouchSqueeze",
        *,
        host: str = "127.0.0.2",
        seed: int = 0,
        realtime: float = 1.0,
        timeout_s: float = 90.0,
    ) -> None:
        if task not in SIM_TASKS:
            raise ValueError(f"SimServer: unknown task {task!r}; known: {sorted(SIM_TASKS)}")
        if realtime <= 0:
            raise ValueError(f"SimServer: realtime must be > 0, got {realtime}")
        self.task, self.host, self.seed = task, host, seed
        self.realtime, self.timeout_s = realtime, timeout_s
        self._status: dict[str, Any] | None = None
        self._cond = threading.Condition()
        self._log: collections.deque[str] = collections.deque(maxlen=50)
        self._context: Any = None

    def command(self) -> list[str]:
        """The child's command line."""
        return [
            sys.executable,
            "-m",
            "tactile_zoo.sim.server",
            "--task",
            self.task,
            "--host",
            self.host,
            "--seed",
            str(self.seed),
            "--realtime",
            str(self.realtime),
        ]

    def __enter__(self) -> SimServer:
        self._context = server_process(
            self.command(),
            self.host,
            LIBFRANKA_ROBOT_PORT,
            name="tactile_zoo sim server",
            timeout_s=self.timeout_s,
            on_line=self._on_line,
        )
        self._context.__enter__()
        try:
            self.wait_for(lambda s: True, timeout_s=self.timeout_s)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._context is not None:
            self._context.__exit__(None, None, None)
            self._context = None

    def _on_line(self, line: str) -> None:
        if line.startswith(STATUS_PREFIX):
            with self._cond:
                self._status = json.loads(line[len(STATUS_PREFIX) :])
                self._cond.notify_all()
        else:
            self._log.append(line)

    def status(self) -> dict[str, Any]:
        """The newest status: ``time`` (simulated s), ``task``, ``params`` (the hidden
        parameters), ``stages`` (stage -> reached), ``normal`` (gel -> N), ``q`` (7 joints),
        ``gripper_width`` (m) and, for tasks with a free object, ``object`` (its position)."""
        with self._cond:
            if self._status is None:
                raise RuntimeError("SimServer: no status yet (is the server running?)")
            return dict(self._status)

    def wait_for(
        self, predicate: Callable[[dict[str, Any]], bool], *, timeout_s: float = 10.0
    ) -> dict[str, Any]:
        """Block until a status satisfies ``predicate``; returns it.

        Raises:
            TimeoutError: None did within ``timeout_s`` (with the newest status).
        """
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._status is None or not predicate(self._status):
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(
                        f"SimServer: condition not met within {timeout_s} s; newest status: "
                        f"{self._status}; last output: {list(self._log)[-5:]}"
                    )
                self._cond.wait(timeout=min(left, 0.5))
            return dict(self._status)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tactile_zoo.sim.server`` (the child of :class:`SimServer`)."""
    parser = argparse.ArgumentParser(prog="tactile_zoo.sim.server", description=__doc__)
    add_serve_arguments(parser)
    args = parser.parse_args(argv)
    serve(args.task, args.host, seed=args.seed, realtime=args.realtime)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
