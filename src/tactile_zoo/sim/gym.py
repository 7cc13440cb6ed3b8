"""The sim tasks as :mod:`gymnasium` environments, with the station's observation keys.

:func:`register` adds ``tactile_zoo/TouchSqueeze-v0``, ``tactile_zoo/PressHold-v0`` and
``tactile_zoo/Wipe-v0``; then
``gymnasium.make("tactile_zoo/TouchSqueeze-v0", seed=0)`` builds a :class:`SimEnv`. The
observation is the station's (``observation.images.<camera>``, ``observation.tactile.<sensor>``,
``observation.state``, ``observation.gripper_closed``; timestamps left out), the action 7 joint
targets + finger opening, absolute or (``action_mode="delta"``) relative to the current joint
positions (:func:`tactile_zoo.data.actions.to_absolute`). The reward is 1 on the step the task
succeeds; ``info["stages"]`` holds the stage outcomes.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX
from ..data.actions import check_action_mode, to_absolute
from ._gl import SIM_EXTRA_HINT
from .catalog import SIM_TASKS
from .env import SimStation

#: Environment ids registered by :func:`register`.
ENV_IDS = tuple(f"tactile_zoo/{name}-v0" for name in SIM_TASKS)


def _gymnasium() -> Any:
    try:
        import gymnasium
    except ImportError as err:
        raise ImportError(f"tactile_zoo.sim.gym needs gymnasium: {SIM_EXTRA_HINT}") from err
    return gymnasium


def register() -> tuple[str, ...]:
    """Register every sim task with gymnasium (idempotent); returns the ids."""
    gym = _gymnasium()
    for env_id, name in zip(ENV_IDS, SIM_TASKS, strict=True):
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="tactile_zoo.sim.gym:make_env",
                kwargs={"task": name},
            )
    return ENV_IDS


def make_env(**kwargs: Any) -> Any:
    """A :class:`SimEnv` (its class is built on first use, so gymnasium stays optional)."""
    return _env_class()(**kwargs)


_CLASS: list[type] = []


def _env_class() -> type:
    if _CLASS:
        return _CLASS[0]
    gym = _gymnasium()
    spaces = gym.spaces

    class SimEnv(gym.Env):  # type: ignore[misc, name-defined]
        """A :class:`SimStation` episode as a gymnasium environment (module docstring).

        Args: ``task``, ``action_mode`` (``"absolute"`` or ``"delta"``), and any
        :class:`SimStation` keyword (``seed``, ``cameras``, ``camera_hw``, ``tactile``, ...).
        """

        metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

        def __init__(self, task: str, action_mode: str = "absolute", **station: Any) -> None:
            self.station = SimStation(task, **station)
            self.action_mode = check_action_mode(action_mode)
            spec = self.station.spec
            obs: dict[str, Any] = {}
            for c, shape in spec.cameras.items():
                obs[CAMERA_PREFIX + c] = spaces.Box(0, 255, shape, np.uint8)
            for s, shape in spec.tactile.items():
                obs[TACTILE_PREFIX + s] = spaces.Box(0, 255, shape, np.uint8)
            obs[STATE_KEY] = spaces.Box(-np.inf, np.inf, (spec.state_dim,), np.float32)
            obs[GRIPPER_CLOSED_KEY] = spaces.Discrete(2)
            self.observation_space = spaces.Dict(obs)
            low, high = np.asarray(spec.action_low), np.asarray(spec.action_high)
            if self.action_mode == "delta":
                span = np.asarray(spec.max_step) * 10
                low, high = np.r_[-span[:7], low[7]], np.r_[span[:7], high[7]]
            self.action_space = spaces.Box(low, high, dtype=np.float64)
            self.render_mode = "rgb_array"

        def _obs(self) -> dict[str, Any]:
            raw = self.station.observe()
            out = {k: raw[k] for k in self.observation_space.spaces}
            out[GRIPPER_CLOSED_KEY] = int(out[GRIPPER_CLOSED_KEY])
            return out

        def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
            super().reset(seed=seed)
            self.station.reset(seed=seed)
            return self._obs(), {"stages": self.station.stages()}

        def step(self, action: Any) -> Any:
            action = np.asarray(action, dtype=np.float64)
            if self.action_mode == "delta":
                state = self.station.observe()[STATE_KEY].astype(np.float64)
                action = to_absolute(action[None], state, 7)[0]
            before = self.station.task.success
            self.station.apply(action)
            success = self.station.task.success
            reward = float(success and not before)
            info = {"stages": self.station.stages(), "params": dict(self.station.task.params)}
            return self._obs(), reward, success, self.station.done, info

        def render(self) -> np.ndarray:
            return self.station.render_camera(self.station.cameras[0])

        def close(self) -> None:
            self.station.close()

    _CLASS.append(SimEnv)
    return SimEnv
