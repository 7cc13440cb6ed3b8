""":class:`SimStation`: the simulated FR3 station, a :class:`~tactile_zoo.rollout.Station`.

``mode="fast"`` runs the whole control period in C: the arm's MJCF position servos plus
gravity compensation track the joint targets, the finger servo the opening, and one
``mj_step(model, data, SUBSTEPS)`` call advances a control step (sensors are switched off for
all but the last substep, since only the last reading is used). Observations follow the
station protocol: two RGB cameras, two DIGIT frames (:mod:`tactile_zoo.sim.digit`), the 7 joint
positions (rounded to the task's ``joint_resolution``; exact by default) + finger opening
(rounded to the hand encoder's :data:`~tactile_zoo.sim.scene.WIDTH_RESOLUTION`), and the
gripper flag. Each camera renders on a thread of its own while the DIGIT frames are shaded on
the caller's (about 1.3x faster than one after the other on two cores;
``benchmarks/sim_speed.py``).

Time: with ``clock="sim"`` (default) the station's :attr:`SimStation.clock` is a
:class:`SimClock` on the simulated time, which the
:class:`~tactile_zoo.rollout.Recorder` and :class:`~tactile_zoo.rollout.PolicyRunner` pick up:
they then run as fast as the CPU allows, every stream is stamped with the simulated time, and
two runs from one seed give identical observations, timestamps included. ``clock="host"``
stamps ``time.monotonic_ns()`` and paces at real time, as a hardware station does.
"""

from __future__ import annotations

import contextlib
import weakref
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from ..constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX
from ..rollout.clock import Clock, MonotonicClock
from ..rollout.station import Observation, StationSpec, timestamp_key
from ._gl import check_rendering, import_mujoco
from .catalog import make_task
from .digit import DIGIT_SHAPE, DigitShader
from .gel import GelModel
from .ood import OODScene
from .physics import GelTouch, gel_touch
from .scene import (
    ARM_JOINTS,
    CAMERAS,
    CONTROL_HZ,
    FINGERS,
    GRIPPER_CLOSED_MARGIN,
    GRIPPER_MAX,
    HOME_Q,
    SUBSTEPS,
    TAXEL_GRID,
    WIDTH_RESOLUTION,
    Scene,
    build_scene,
    scene_option,
    set_arm_servo,
    set_gripper_servo,
)
from .task_base import Task

#: ``mode`` values of :class:`SimStation`. Server mode (the scene under franky-sim's
#: libfranka-protocol server, driven through ``tactile_zoo.hw.FrankaArm``) runs in a child
#: process: :class:`tactile_zoo.sim.server.SimServer`.
MODES = ("fast",)
CLOCKS = ("host", "sim")
#: Largest joint change per control step (rad): 1.5 rad/s at 30 Hz.
MAX_JOINT_STEP = 0.05
MAX_GRIPPER_STEP = 0.01


class SimClock:
    """The simulated time of a :class:`SimStation` as a :class:`~tactile_zoo.rollout.Clock`:
    it moves only when the station steps (``sleep`` does nothing), and keeps increasing across
    episodes."""

    def __init__(self, station: SimStation) -> None:
        self._station = station
        self._offset_ns = 0

    def now_ns(self) -> int:
        return self._offset_ns + int(round(self._station.data.time * 1e9))

    def sleep(self, seconds: float) -> None:
        """Nothing: simulated time advances by stepping, not by waiting."""

    def new_episode(self) -> None:
        """Keep the clock monotonic across the reset that sets the simulated time to 0."""
        self._offset_ns = self.now_ns() + 1


class _CameraRenderers:
    """One offscreen renderer per camera stream, each created, drawn and closed on a thread of
    its own (a GL context is current in one thread). llvmpipe spends most of a frame in the
    thread that draws it, so two cameras on two threads render side by side on two cores; the
    scenes are built (``mjv_updateScene``, which uses ``data``'s scratch stack) on the caller's
    thread first, so MuJoCo never touches ``data`` from two threads."""

    def __init__(self, mj: Any, model: Any, streams: Sequence[str], hw: tuple[int, int]) -> None:
        self._threads = {
            s: ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"tactile_zoo-render-{s}")
            for s in streams
        }
        self._renderers = {
            s: t.submit(mj.Renderer, model, *hw).result() for s, t in self._threads.items()
        }

    def start(
        self, data: Any, option: Any, cameras: Mapping[str, str]
    ) -> dict[str, Future[np.ndarray]]:
        """Build each stream's scene from ``data`` here, then render them all on their threads;
        ``cameras`` maps stream names (or any renderer's name, for other scene cameras) to
        scene cameras."""
        for stream, camera in cameras.items():
            self._renderers[stream].update_scene(data, camera=camera, scene_option=option)
        return {s: self._threads[s].submit(self._renderers[s].render) for s in cameras}

    def any_stream(self) -> str:
        return next(iter(self._renderers))

    def close(self) -> None:
        """Release each renderer on its own thread and end the threads (idempotent)."""
        for stream, thread in self._threads.items():
            # At interpreter shutdown the threads are already gone (submit raises).
            with contextlib.suppress(RuntimeError):
                thread.submit(self._renderers[stream].close).result()
            thread.shutdown(wait=False)
        self._threads.clear()
        self._renderers.clear()


class SimStation:
    """The simulated FR3 + Franka Hand station with two cameras and two DIGITs.

    Args:
        task: A task name (:data:`tactile_zoo.sim.catalog.SIM_TASKS`) or a :class:`Task`.
        seed: Seeds the first episode; each :meth:`reset` draws the next episode's seed from
            it (``reset(seed=...)`` restarts the sequence).
        cameras: Cameras to render (subset of ``("front", "wrist")``); ``()`` renders none. A
            mapping ``{stream: camera}`` names the streams otherwise (e.g. ``{"side":
            "front"}`` serves the front camera as ``observation.images.side``, for a policy
            trained on a station whose cameras had other names).
        camera_hw: Camera frame size ``(H, W)``.
        tactile: Render the DIGIT frames (``False``: the observation has no tactile key).
        fidelity: ``"fast"`` (collision meshes) or ``"full"`` (visual meshes) rendering.
        mode: ``"fast"`` only; the libfranka-protocol server mode is
            :class:`tactile_zoo.sim.server.SimServer`.
        clock: ``"sim"`` or ``"host"`` time (see the module docstring).
        grasp_at_start: For tasks that start with an object in hand: ``False`` (default)
            starts with the fingers open around the object, which floats there (gravity
            compensated) until both gels hold it, so the first frames are blank, no-contact
            DIGIT frames for the background (the policy or expert closes the hand); ``True``
            starts with it already grasped (the server mode's hand-over).
        ood: Out-of-distribution conditions (:data:`tactile_zoo.sim.ood.OOD_CONDITIONS`):
            ``"distractors"`` (objects beside the workspace) and ``"disco"`` (coloured lights
            changing every step), seeded per episode (:mod:`tactile_zoo.sim.ood`).
    """

    def __init__(
        self,
        task: str | Task = "TouchSqueeze",
        *,
        seed: int = 0,
        cameras: Sequence[str] | Mapping[str, str] = CAMERAS,
        camera_hw: tuple[int, int] = (240, 320),
        tactile: bool = True,
        fidelity: str = "fast",
        mode: str = "fast",
        clock: str = "sim",
        grasp_at_start: bool = False,
        ood: Sequence[str] = (),
    ) -> None:
        if mode not in MODES:
            hint = " (server mode: tactile_zoo.sim.server.SimServer)" if mode == "server" else ""
            raise ValueError(f"SimStation: mode must be one of {MODES}, got {mode!r}{hint}")
        if clock not in CLOCKS:
            raise ValueError(f"SimStation: clock must be one of {CLOCKS}, got {clock!r}")
        sources = dict(cameras) if isinstance(cameras, Mapping) else {c: c for c in cameras}
        unknown = [c for c in sources.values() if c not in CAMERAS]
        if unknown:
            raise ValueError(f"SimStation: unknown cameras {unknown}; known: {CAMERAS}")
        self._mj = mj = import_mujoco()
        self.task = make_task(task) if isinstance(task, str) else task
        self.ood = OODScene(ood)

        def add_objects(spec: Any) -> None:
            self.task.add_objects(spec)
            self.ood.add_to_spec(spec)

        self.scene: Scene = build_scene(add_objects, fidelity=fidelity)
        self.task.bind(self.scene)
        self.ood.bind(self.scene.model)
        if self.task.gripper_servo is not None:
            set_gripper_servo(self.scene, *self.task.gripper_servo)
        if self.task.arm_servo_scale != 1.0:
            set_arm_servo(self.scene, self.task.arm_servo_scale)
        self.model = self.scene.model
        self.data = mj.MjData(self.model)
        self.clock: Clock = SimClock(self) if clock == "sim" else MonotonicClock()
        self.cameras = tuple(sources)
        self._camera_source = sources
        self.sensors = tuple(FINGERS) if tactile else ()
        self._renderers: _CameraRenderers | None = None
        if self.cameras:
            check_rendering(self.model)
            # The offscreen buffer at the frame size: llvmpipe clears and resolves the whole
            # buffer on every render, so the scene's default 640x640 costs ~1 ms per frame.
            self.model.vis.global_.offheight, self.model.vis.global_.offwidth = camera_hw
            self._renderers = _CameraRenderers(mj, self.model, self.cameras, camera_hw)
            # A station dropped without close() still releases its renderers on their threads.
            weakref.finalize(self, self._renderers.close)
            self._option = scene_option(self.scene)
        self._shaders = {s: DigitShader(seed=i) for i, s in enumerate(self.sensors)}
        self.gel = GelModel()
        joints = [mj.mj_name2id(self.model, mj.mjtObj.mjOBJ_JOINT, n) for n in ARM_JOINTS]
        low = [*self.model.jnt_range[joints, 0], 0.0]
        high = [*self.model.jnt_range[joints, 1], GRIPPER_MAX]
        self.spec = StationSpec(
            cameras={c: (*camera_hw, 3) for c in self.cameras},
            tactile={s: DIGIT_SHAPE for s in self.sensors},
            state_names=(*(f"joint{i}" for i in range(1, 8)), "gripper_width"),
            action_names=(*(f"joint{i}" for i in range(1, 8)), "gripper"),
            action_low=tuple(float(v) for v in low),
            action_high=tuple(float(v) for v in high),
            max_step=(MAX_JOINT_STEP,) * 7 + (MAX_GRIPPER_STEP,),
            control_hz=CONTROL_HZ,
            tactile_color_order="BGR",
            extras={
                "simulator": "mujoco",
                "task": self.task.name,
                "fidelity": fidelity,
                "ood": list(self.ood.conditions),
            },
        )
        self._low, self._high = np.array(low), np.array(high)
        self._seeds = np.random.SeedSequence(seed)
        self._episode_rng = np.random.default_rng(self._seeds)
        self._action = np.array([*HOME_Q, GRIPPER_MAX])
        self._touch: dict[str, GelTouch] | None = None
        self._obs: dict[str, Any] | None = None
        self.episode_seed = seed
        self.grasp_at_start = grasp_at_start
        # The in-hand object's body while it floats between the open fingers.
        self._floating: int | None = None

    # ------------------------------------------------------------------ Station protocol
    def reset(self, seed: int | None = None) -> Observation:
        """Start an episode (the task's start state, new hidden parameters) and observe it."""
        mj, model, data, scene = self._mj, self.model, self.data, self.scene
        if seed is not None:
            self._episode_rng = np.random.default_rng(np.random.SeedSequence(seed))
        self.episode_seed = int(self._episode_rng.integers(2**31))
        rng = np.random.default_rng(self.episode_seed)
        if isinstance(self.clock, SimClock):
            self.clock.new_episode()
        mj.mj_resetData(model, data)
        data.qpos[scene.arm_qpos] = HOME_Q
        data.qpos[scene.finger_qpos] = GRIPPER_MAX / 2
        if self._floating is not None:  # an episode that ended before the grasp
            model.body_gravcomp[self._floating] = 0.0
            self._floating = None
        self.task.reset(scene, data, rng)
        self.ood.reset(model, data, self.episode_seed)
        self._action = np.array([*HOME_Q, GRIPPER_MAX])
        start = self.task.in_hand_start(scene)
        if start is not None:
            self._start_in_hand(*start)
        self._write_ctrl(self._action)
        mj.mj_forward(model, data)
        for i, shader in enumerate(self._shaders.values()):
            shader.reseed(self.episode_seed * 2 + i)
        self._touch, self._obs = None, None
        return self.observe()

    def skip_episodes(self, n: int) -> list[int]:
        """Advance the episode sequence past ``n`` episodes without running them (a resumed
        evaluation); returns their seeds, those :attr:`episode_seed` would have had."""
        return [int(self._episode_rng.integers(2**31)) for _ in range(n)]

    def observe(self) -> Observation:
        """The newest observation (rendered once per control step)."""
        if self._obs is None:
            self._obs = self._render()
        return self._obs

    def apply(self, action: np.ndarray) -> None:
        """Track ``action`` (7 joint targets in rad + finger opening in m) for one control step."""
        action = np.asarray(action, dtype=float)
        if action.shape != (self.spec.action_dim,) or not np.isfinite(action).all():
            raise ValueError(
                f"SimStation.apply: expected a finite ({self.spec.action_dim},) action, got "
                f"shape {action.shape}"
            )
        self._action = np.clip(action, self._low, self._high)
        self._write_ctrl(self._action)
        self.ood.step(model=self.model)  # before the physics: its kinematics aim the lights
        self._step_physics(SUBSTEPS)
        self._touch, self._obs = None, None
        touch = self.touch()
        self._release_when_held(touch)
        self.task.update(self.scene, self.data, touch)

    def hold(self) -> None:
        """Keep the current joint positions and finger opening as the targets."""
        q = self.data.qpos[self.scene.arm_qpos]
        self._action = np.array([*q, self._action[-1]])
        self._write_ctrl(self._action)

    def close(self) -> None:
        """Release the renderer."""
        if self._renderers is not None:
            self._renderers.close()
            self._renderers = None

    # ------------------------------------------------------------------ simulator extras
    def touch(self) -> dict[str, GelTouch]:
        """What each gel feels now (privileged: the solver's contact forces)."""
        if self._touch is None:
            self._touch = gel_touch(self.scene, self.data)
        return self._touch

    @property
    def action(self) -> np.ndarray:
        """The current (clipped) absolute target."""
        return self._action.copy()

    @property
    def qpos(self) -> np.ndarray:
        return self.data.qpos[self.scene.arm_qpos].copy()

    @property
    def gripper_width(self) -> float:
        return float(self.data.qpos[self.scene.finger_qpos].sum())

    def stages(self) -> dict[str, bool]:
        """The task's stage outcomes so far."""
        return self.task.stages()

    @property
    def done(self) -> bool:
        """The episode reached the task's horizon."""
        return self.task._step >= self.task.horizon

    def render_camera(self, camera: str) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB frame of ``camera`` (a scene camera or a stream name) now."""
        if self._renderers is None:
            raise RuntimeError("SimStation was built with cameras=(): nothing to render")
        stream = camera if camera in self._camera_source else self._renderers.any_stream()
        scene_camera = self._camera_source.get(camera, camera)
        return self._renderers.start(self.data, self._option, {stream: scene_camera})[
            stream
        ].result()

    def gel_depth(self, sensor: str) -> np.ndarray:
        """``(32, 24)`` indentation (m) of ``sensor``'s gel now: the ``<tactile>`` footprint
        with the solver's normal and shear force on it (:class:`~tactile_zoo.sim.gel.GelModel`)."""
        adr, _ = self.scene.tactile_adr[sensor]
        grid = self.data.sensordata[adr : adr + TAXEL_GRID[0] * TAXEL_GRID[1]]
        touch = self.touch()[sensor]
        # The shear in the gel's frame (x normal, y across = columns, z along = rows).
        axes = self.data.geom_xmat[self.scene.gels[sensor]].reshape(3, 3)
        local = axes.T @ touch.force
        return self.gel.indentation(
            grid.reshape(TAXEL_GRID[1], TAXEL_GRID[0]),
            touch.normal,
            (float(local[2]), float(local[1])),
        )

    def tactile_frame(self, sensor: str) -> np.ndarray:
        """``(320, 240, 3)`` uint8 BGR DIGIT frame of ``sensor`` now."""
        return self._shaders[sensor].render(self.gel_depth(sensor))

    # ------------------------------------------------------------------ internals
    def _write_ctrl(self, action: np.ndarray) -> None:
        self.data.ctrl[self.scene.arm_actuators] = action[:7]
        self.data.ctrl[self.scene.gripper_actuator] = action[7] / 2

    def _step_physics(self, n: int) -> None:
        mj, model = self._mj, self.model
        flag = int(mj.mjtDisableBit.mjDSBL_SENSOR)
        model.opt.disableflags |= flag
        if n > 1:
            mj.mj_step(model, self.data, n - 1)
        model.opt.disableflags &= ~flag
        mj.mj_step(model, self.data)

    def _start_in_hand(self, tcp: np.ndarray, width: float) -> None:
        # The arm at ``tcp`` (IK from home) and the object between the fingertips. Grasped at
        # start: 0.3 s of physics let the fingers close on it. Otherwise the fingers stay
        # open and the object floats, gravity compensated, until both gels hold it
        # (_release_when_held), so the episode's first frames touch nothing.
        from .ik import TcpIK

        q = TcpIK(self.scene).solve(np.array(HOME_Q), tcp)
        self.data.qpos[self.scene.arm_qpos] = q
        self._mj.mj_forward(self.model, self.data)
        self.task.place_in_hand(self.data, self.data.site_xpos[self.scene.tcp_site].copy())
        body = self.task.in_hand_body()
        if self.grasp_at_start or body is None:
            self._action = np.array([*q, width])
            self._write_ctrl(self._action)
            self._step_physics(int(0.3 / self.model.opt.timestep))
            return
        self.model.body_gravcomp[body] = 1.0
        self._floating = body
        self._action = np.array([*q, GRIPPER_MAX])
        self._write_ctrl(self._action)
        # Lower it out of any contact (the hand's own collision mesh above the gels would push
        # the floating object about; grasped, it slides down the same way).
        model, data = self.model, self.data
        z = int(model.jnt_qposadr[model.body_jntadr[body]]) + 2
        for _ in range(40):
            self._mj.mj_forward(model, data)
            pairs = data.contact.geom[: data.ncon]
            if not (model.geom_bodyid[pairs] == body).any():
                break
            data.qpos[z] -= 5e-4

    #: Normal force (N) on each gel at which a floating in-hand object counts as held.
    RELEASE_FORCE = 2.0

    def _release_when_held(self, touch: dict[str, GelTouch]) -> None:
        body = self._floating
        if body is None:
            return
        geoms = set(np.nonzero(self.model.geom_bodyid == body)[0].tolist())
        if all(t.normal >= self.RELEASE_FORCE and geoms & t.geoms for t in touch.values()):
            self.model.body_gravcomp[body] = 0.0
            self._floating = None

    def _stamp(self) -> int:
        return self.clock.now_ns()

    def _render(self) -> dict[str, Any]:
        obs: dict[str, Any] = {}
        # The cameras render on their threads while the DIGIT frames (numpy and OpenCV) are
        # shaded here.
        renders = (
            self._renderers.start(self.data, self._option, self._camera_source)
            if self._renderers is not None
            else {}
        )
        tactile = {s: self.tactile_frame(s) for s in self.sensors}
        for camera in self.cameras:
            obs[CAMERA_PREFIX + camera] = renders[camera].result()
            obs[timestamp_key(f"images.{camera}")] = self._stamp()
        for sensor, frame in tactile.items():
            obs[TACTILE_PREFIX + sensor] = frame
            obs[timestamp_key(f"tactile.{sensor}")] = self._stamp()
        # The opening as the hand's encoder reports it (WIDTH_RESOLUTION): the servo's sub-
        # resolution deflection under load does not show.
        width = round(self.gripper_width / WIDTH_RESOLUTION) * WIDTH_RESOLUTION
        q = self.qpos
        if self.task.joint_resolution > 0:
            q = np.round(q / self.task.joint_resolution) * self.task.joint_resolution
        obs[STATE_KEY] = np.array([*q, width], dtype=np.float32)
        obs[timestamp_key("state")] = self._stamp()
        obs[GRIPPER_CLOSED_KEY] = bool(self._action[-1] < GRIPPER_MAX - GRIPPER_CLOSED_MARGIN)
        return obs
