"""Synthetic grasp episodes built from the bundled real DIGIT frame, for demos and tests.

A scripted pick: the arm reaches an object placed at random, the gripper closes (at a slightly
random time), squeezes it (the contact force ramps up and holds) while the arm lifts, opens
again and the arm returns. The motion is one template for all episodes (only the object
position, the grasp timing and small offsets vary), so the next state is a function of the
current observation. What a small policy can learn from it:

- the **tactile** frames are the bundled DIGIT background (``tactile_zoo.assets.load_digit_frame``)
  with a contact blob whose radius and shading grow with the gripper force, at a per-episode
  position on each sensor, plus +-2 levels of sensor noise (frames before the grasp are blank,
  so the first ``num_blank_frames`` make a background);
- the **cameras** show the end effector (a disc placed by the first two joints), the two
  fingers (their gap is the gripper opening) and the object, which reddens under force;
- the **state** is seven joints and the gripper opening; joints 1 and 3 lift with the force,
  so state and action are correlated with the tactile contact;
- the **action** is the next step's joint targets and the gripper command (1 closed, 0 open).

:class:`SyntheticScene` renders observations from ``(qpos, closure)``, and
:meth:`SyntheticScene.step` advances the gripper by one control step, so a policy's actions
can be fed back into the same scene (closed-loop replay in ``tactile-zoo demo``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..assets import load_digit_frame
from .episode import Episode
from .hdf5 import episode_path, write_episode

NUM_JOINTS = 7
# Gripper closure moves at most this much per control step (about 0.2 s from open to closed at
# 30 Hz), which is also what the closed-loop replay simulates.
CLOSURE_RATE = 1.0 / 6.0
# Fraction of the opening lost when fully closed on the object.
SQUEEZE = 0.6
# Depth range of digit_contact_frames: peak changes of about 90-150 levels, a little above the
# 50-110 of real pressed-sphere frames, so the soft bump is as salient as a real contact.
_DEPTH = (1.2, 2.0)


def _digit_frame(hw: tuple[int, int] | None) -> np.ndarray:
    frame = load_digit_frame()
    if hw is not None and tuple(hw) != frame.shape[:2]:
        frame = cv2.resize(frame, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)
    return frame


def contact_shading(
    grid: tuple[np.ndarray, np.ndarray],
    centre: tuple[float, float],
    radii: tuple[float, float],
    depth: float,
) -> np.ndarray:
    """``(H, W, 3)`` float32 BGR change a pressed elliptical indentation makes on a DIGIT frame.

    The indentation is a Gaussian bump of ``radii = (ry, rx)`` pixels (1 sigma) at ``centre =
    (y, x)`` on the pixel ``grid = (yy, xx)`` (``np.mgrid`` rows and columns); ``depth`` scales
    it (the synthetic episodes use the contact force, 0-1). A GelSight-style sensor
    lights the gel from the sides, so an indentation shows as opposite colour shifts on opposite
    slopes plus an overall brightening.
    """
    yy, xx = grid
    dy, dx = (yy - centre[0]) / radii[0], (xx - centre[1]) / radii[1]
    g = np.exp(-0.5 * (dx * dx + dy * dy))
    return depth * np.stack(
        (60 * g - 45 * dx * g, 50 * g + 45 * dy * g, 40 * g + 45 * dx * g), axis=-1
    )


def digit_contact_frames(
    count: int, *, seed: int = 0, hw: tuple[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` DIGIT-like contact frames on the bundled blank frame, and that blank frame.

    Each frame is the bundled tacto background (:func:`tactile_zoo.assets.load_digit_frame`)
    with one :func:`contact_shading` indentation at a seeded position (middle 60% of the gel),
    size (1-sigma radii 6-16% of the shorter side, aspect up to 1.5) and depth (1.2-2), plus
    +-2 levels of sensor noise, so they stand in for real sensor frames in tests and the demo
    (the real ones in ``digit-depth`` carry no licence and cannot be bundled).

    Compared by eye with the six real frames of a pressed sphere in vocdex/digit-depth: they
    share the geometry (uint8 BGR, portrait 320x240 by default), the colours and static pattern
    of a real background, one localised contact of similar size with a peak change of 90-150
    levels (the real ones: 50-110), and no change away from the contact. They differ in the
    contact itself: a real indenter leaves a sharp-rimmed disc with a saturated rainbow of
    surface normals and a dark lower rim; here it is a soft Gaussian bump, a brightening with
    opposite tints on opposite slopes, without shadow, gel texture, markers or shear; and the
    background is always exactly the bundled frame (a real sensor drifts).

    Args:
        count: Number of contact frames.
        seed: Seeds positions, sizes, depths and noise.
        hw: Frame size ``(H, W)``; ``None`` keeps the native ``(320, 240)``.

    Returns:
        ``(frames (count, H, W, 3) uint8, background (H, W, 3) uint8)``, BGR.
    """
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"digit_contact_frames: count must be an int >= 1, got {count!r}")
    rng = np.random.default_rng(seed)
    background = _digit_frame(hw)
    h, w = background.shape[:2]
    grid = tuple(a.astype(np.float32) for a in np.mgrid[0:h, 0:w])
    frames = []
    for _ in range(count):
        centre = (h * rng.uniform(0.2, 0.8), w * rng.uniform(0.2, 0.8))
        radius = min(h, w) * rng.uniform(0.06, 0.16)
        aspect = rng.uniform(1 / 1.5, 1.5)
        shade = contact_shading(
            grid, centre, (radius * aspect, radius / aspect), rng.uniform(*_DEPTH)
        )
        frame = background + shade + rng.integers(-2, 3, size=background.shape)
        frames.append(np.clip(frame, 0, 255).astype(np.uint8))
    return np.stack(frames), background


@dataclass
class SyntheticScene:
    """Renders the cameras and tactile sensors of one synthetic episode.

    Attributes:
        cameras: Camera names.
        camera_hw: Camera frame size ``(H, W)`` in pixels.
        tactile_sensors: Tactile sensor names.
        tactile_hw: Tactile frame size ``(H, W)``; ``None`` keeps the DIGIT's native
            ``(320, 240)`` portrait frame.
        peak_force: Contact force at full closure, arbitrary units in ``[0.5, 1]``.
        seed: Seeds the contact positions, the object placement and the sensor noise.
    """

    cameras: Sequence[str] = ("wrist", "side")
    camera_hw: tuple[int, int] = (96, 128)
    tactile_sensors: Sequence[str] = ("left", "right")
    tactile_hw: tuple[int, int] | None = None
    peak_force: float = 0.8
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self.background = _digit_frame(self.tactile_hw).astype(np.float32)
        h, w = self.background.shape[:2]
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        self._grid = (yy, xx)
        # Contact centres in the middle 60% of each gel, different on each finger.
        self._centres = {
            s: (h * self._rng.uniform(0.2, 0.8), w * self._rng.uniform(0.2, 0.8))
            for s in self.tactile_sensors
        }
        # Joints 0 and 1 that put the end effector on the object; the cameras draw it there.
        self.target = self._rng.uniform(-0.6, 0.6, size=2)
        self._camera_tint = {
            c: self._rng.integers(40, 120, size=3).astype(np.uint8) for c in self.cameras
        }

    def force(self, closure: float) -> float:
        """Contact force for a gripper ``closure`` in ``[0, 1]`` (0 = open, no contact)."""
        return float(self.peak_force * closure**2)

    def step(self, closure: float, command_closed: bool) -> float:
        """Closure after one control step towards the commanded state (rate-limited)."""
        target = 1.0 if command_closed else 0.0
        return float(
            np.clip(closure + np.clip(target - closure, -CLOSURE_RATE, CLOSURE_RATE), 0, 1)
        )

    def tactile(self, force: float) -> dict[str, np.ndarray]:
        """Sensor name -> ``(H, W, 3)`` uint8 BGR frame for a contact ``force`` (0 = blank)."""
        h, w = self.background.shape[:2]
        out = {}
        for s, centre in self._centres.items():
            frame = self.background.copy()
            if force > 0:
                sigma = min(h, w) * (0.04 + 0.12 * force)
                frame += contact_shading(self._grid, centre, (sigma, sigma), force)
            frame += self._rng.integers(-2, 3, size=frame.shape)
            out[s] = np.clip(frame, 0, 255).astype(np.uint8)
        return out

    def images(self, qpos: np.ndarray, force: float) -> dict[str, np.ndarray]:
        """Camera name -> ``(H, W, 3)`` uint8 RGB frame of the arm at ``qpos`` under ``force``."""
        h, w = self.camera_hw
        opening = float(qpos[-1])
        out = {}
        for i, cam in enumerate(self.cameras):
            # Each camera sees the workspace at its own scale; the wrist view is closer.
            scale = 0.35 if i == 0 else 0.2
            frame = np.empty((h, w, 3), np.uint8)
            frame[:] = self._camera_tint[cam]
            frame[:, :, 2] = np.linspace(40, 160, w, dtype=np.float32).astype(np.uint8)[None]
            ox = int(w * (0.5 + scale * np.tanh(self.target[0])))
            oy = int(h * (0.5 + scale * np.tanh(self.target[1])))
            red = int(np.clip(90 + 160 * force, 0, 255))
            size = max(2, int(min(h, w) * 0.08))
            cv2.rectangle(frame, (ox - size, oy - size), (ox + size, oy + size), (red, 60, 60), -1)
            ex = int(w * (0.5 + scale * np.tanh(qpos[0])))
            ey = int(h * (0.5 + scale * np.tanh(qpos[1])))
            gap = int(min(h, w) * (0.05 + 0.15 * opening))
            finger = max(1, int(min(h, w) * 0.03))
            for sign in (-1, 1):
                x = ex + sign * gap
                cv2.rectangle(
                    frame,
                    (x - finger, ey - 3 * finger),
                    (x + finger, ey + 3 * finger),
                    (230,) * 3,
                    -1,
                )
            cv2.circle(frame, (ex, ey), max(2, finger * 2), (30, 200, 90), -1)
            out[cam] = frame
        return out


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _template_joints(
    length: int, t_close: int, t_open: int, target: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """``(T, 7)`` joints of a reach-grasp-lift-return motion shared by all episodes.

    Joints 0 and 1 reach the object (``target``, drawn per episode and visible in the cameras)
    by the time the gripper closes and return after it opens; joint 2 advances linearly (the
    task's progress); joints 3-6 follow a fixed smooth template with small per-episode offsets.
    The motion is the same function of the state in every episode, so it can be learned.
    """
    t = np.arange(length, dtype=np.float64)
    phase = t / (length - 1)
    reach = _smoothstep(t / max(t_close, 1)) - _smoothstep(
        (t - t_open) / max(length - 1 - t_open, 1)
    )
    start = rng.uniform(-0.05, 0.05, size=2)
    joints = np.empty((length, NUM_JOINTS))
    joints[:, :2] = start + (target - start) * reach[:, None]
    joints[:, 2] = -0.8 + 1.6 * phase
    offsets = rng.uniform(-0.05, 0.05, size=NUM_JOINTS - 3)
    for j in range(3, NUM_JOINTS):
        joints[:, j] = 0.3 * np.sin(2 * np.pi * phase + 0.9 * j) + offsets[j - 3]
    return joints


@dataclass
class GraspScript:
    """The scripted plan of one synthetic episode, before rendering.

    Attributes:
        scene: The renderer (contact positions, object, noise) of this episode.
        qpos: ``(T, 8)`` float32 state: 7 joints and the gripper opening.
        action: ``(T, 8)`` float32: the next step's joints and the gripper command.
        command: ``(T,)`` bool gripper command (closed = True), the action's last entry.
        closure: ``(T,)`` gripper closure in ``[0, 1]``.
        force: ``(T,)`` contact force.
        num_blank_frames: Leading steps with the gripper open (blank tactile frames).
        fps: Control rate in Hz.
    """

    scene: SyntheticScene
    qpos: np.ndarray
    action: np.ndarray
    command: np.ndarray
    closure: np.ndarray
    force: np.ndarray
    num_blank_frames: int
    fps: float = 30.0

    def __len__(self) -> int:
        return len(self.qpos)

    @property
    def gripper_closed(self) -> np.ndarray:
        """``(T,)`` bool measured gripper state: closed once past half closure (lags the command)."""
        return self.closure > 0.5


def grasp_script(
    *,
    length: int = 90,
    seed: int = 0,
    cameras: Sequence[str] = ("wrist", "side"),
    camera_hw: tuple[int, int] = (96, 128),
    tactile_sensors: Sequence[str] = ("left", "right"),
    tactile_hw: tuple[int, int] | None = None,
    num_blank_frames: int = 10,
    fps: float = 30.0,
) -> GraspScript:
    """The plan of :func:`synthetic_episode` (same arguments), without rendering any frame."""
    if num_blank_frames < 0:
        raise ValueError(f"num_blank_frames must be >= 0, got {num_blank_frames}")
    if length < num_blank_frames + 20:
        raise ValueError(
            f"length must be >= num_blank_frames + 20 = {num_blank_frames + 20}, got {length}"
        )
    rng = np.random.default_rng(seed)
    scene = SyntheticScene(
        cameras=tuple(cameras),
        camera_hw=(int(camera_hw[0]), int(camera_hw[1])),
        tactile_sensors=tuple(tactile_sensors),
        tactile_hw=tactile_hw,
        peak_force=float(rng.uniform(0.5, 1.0)),
        seed=int(rng.integers(2**31)),
    )
    span = length - num_blank_frames
    t_close = num_blank_frames + int(rng.integers(int(0.1 * span), int(0.3 * span) + 1))
    t_open = num_blank_frames + int(rng.integers(int(0.65 * span), int(0.85 * span) + 1))
    command = np.zeros(length, dtype=bool)
    command[t_close:t_open] = True
    joints = _template_joints(length, t_close, t_open, scene.target, rng)
    closure = np.zeros(length)
    for t in range(1, length):
        closure[t] = scene.step(closure[t - 1], bool(command[t - 1]))
    force = np.array([scene.force(c) for c in closure])
    # Lifting the object under grip: the contact shows up in the state as well as in touch.
    joints[:, 1] += 0.5 * force
    joints[:, 3] -= 0.4 * force
    opening = 1.0 - SQUEEZE * closure
    qpos = np.concatenate([joints, opening[:, None]], axis=1).astype(np.float32)
    action = np.concatenate(
        [np.concatenate([joints[1:], joints[-1:]]), command[:, None].astype(np.float64)], axis=1
    ).astype(np.float32)
    return GraspScript(scene, qpos, action, command, closure, force, num_blank_frames, fps)


def synthetic_episode(
    *,
    length: int = 90,
    seed: int = 0,
    cameras: Sequence[str] = ("wrist", "side"),
    camera_hw: tuple[int, int] = (96, 128),
    tactile_sensors: Sequence[str] = ("left", "right"),
    tactile_hw: tuple[int, int] | None = None,
    num_blank_frames: int = 10,
    fps: float = 30.0,
    task: str = "synthetic_grasp",
) -> Episode:
    """One scripted grasp of ``length`` steps (see the module docstring).

    Args:
        length: Number of control steps ``T`` (at least ``num_blank_frames + 20``).
        seed: Seeds the trajectory, grasp timing, contact positions and noise.
        cameras: Camera names; frames are ``camera_hw`` RGB.
        camera_hw: Camera frame size ``(H, W)``.
        tactile_sensors: Tactile sensor names; frames are raw BGR like digit-interface's.
        tactile_hw: Tactile frame size; ``None`` = the DIGIT's native ``(320, 240)``.
        num_blank_frames: Steps before the gripper may close (tactile frames stay blank).
        fps: Control rate in Hz.
        task: Task name stored with the episode.

    Returns:
        An :class:`Episode` with 8-D state (7 joints + opening) and 8-D action (7 joint targets
        + gripper command).
    """
    script = grasp_script(
        length=length,
        seed=seed,
        cameras=cameras,
        camera_hw=camera_hw,
        tactile_sensors=tactile_sensors,
        tactile_hw=tactile_hw,
        num_blank_frames=num_blank_frames,
        fps=fps,
    )
    scene = script.scene
    images: dict[str, list[np.ndarray]] = {c: [] for c in scene.cameras}
    tactile: dict[str, list[np.ndarray]] = {s: [] for s in scene.tactile_sensors}
    for t in range(length):
        for c, frame in scene.images(script.qpos[t], script.force[t]).items():
            images[c].append(frame)
        for s, frame in scene.tactile(script.force[t]).items():
            tactile[s].append(frame)
    return Episode(
        images={c: np.stack(v) for c, v in images.items()},
        tactile={s: np.stack(v) for s, v in tactile.items()},
        qpos=script.qpos,
        gripper_closed=script.gripper_closed,
        action=script.action,
        fps=fps,
        task=task,
        sensor_serials={s: f"SYN{seed:04d}{i}" for i, s in enumerate(scene.tactile_sensors)},
        tactile_color_order="BGR",
    )


def make_synthetic_episodes(
    root: str | Path,
    n_episodes: int,
    *,
    seed: int = 0,
    length: int = 90,
    overwrite: bool = False,
    **kwargs: object,
) -> list[Path]:
    """Write ``n_episodes`` synthetic grasps to ``root/episode_%06d.hdf5`` and return the paths.

    Episode ``i`` is :func:`synthetic_episode` with ``seed = seed * 100003 + i`` (so different
    ``seed`` values give disjoint sets); ``kwargs`` go to :func:`synthetic_episode`.
    """
    if n_episodes <= 0:
        raise ValueError(f"n_episodes must be positive, got {n_episodes}")
    root = Path(root)
    return [
        write_episode(
            episode_path(root, i),
            synthetic_episode(length=length, seed=seed * 100003 + i, **kwargs),  # type: ignore[arg-type]
            overwrite=overwrite,
        )
        for i in range(n_episodes)
    ]
