"""One recorded demonstration, in memory.

This is the contract between recording (hardware recorder, synthetic generator), storage (one
HDF5 file per episode) and every consumer (ACT training windows, CLIP batch samplers,
tactile-encoder pretraining).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..protocols import ColorOrder


@dataclass
class Episode:
    """A demonstration of ``T`` control steps.

    Attributes:
        images: Camera name -> ``(T, H, W, 3)`` uint8 RGB frames.
        tactile: Tactile sensor name -> ``(T, H, W, 3)`` uint8 raw frames in
            ``tactile_color_order`` (digit-interface returns portrait BGR ``(320, 240, 3)``).
        qpos: ``(T, state_dim)`` float32 proprioceptive state (joint positions and gripper).
        gripper_closed: ``(T,)`` bool, whether the gripper is closed at each step.
        action: ``(T, action_dim)`` float32 commanded action at each step.
        fps: Control rate in Hz (30 in the study).
        task: Task name (e.g. ``"board_wiping"``).
        sensor_serials: Tactile sensor name -> sensor serial number.
        tactile_color_order: Channel order of the tactile frames.
    """

    images: dict[str, np.ndarray]
    tactile: dict[str, np.ndarray]
    qpos: np.ndarray
    gripper_closed: np.ndarray
    action: np.ndarray
    fps: float = 30.0
    task: str = ""
    sensor_serials: dict[str, str] = field(default_factory=dict)
    tactile_color_order: ColorOrder = "BGR"

    def __post_init__(self) -> None:
        t = len(self.qpos)
        if self.qpos.ndim != 2:
            raise ValueError(f"Episode.qpos: expected (T, state_dim), got shape {self.qpos.shape}")
        if self.action.ndim != 2 or len(self.action) != t:
            raise ValueError(
                f"Episode.action: expected ({t}, action_dim), got shape {self.action.shape}"
            )
        if self.gripper_closed.shape != (t,):
            raise ValueError(
                f"Episode.gripper_closed: expected shape ({t},), got {self.gripper_closed.shape}"
            )
        for kind, streams in (("images", self.images), ("tactile", self.tactile)):
            for name, frames in streams.items():
                if frames.ndim != 4 or frames.shape[0] != t or frames.shape[-1] != 3:
                    raise ValueError(
                        f"Episode.{kind}[{name!r}]: expected ({t}, H, W, 3), got shape {frames.shape}"
                    )
                if frames.dtype != np.uint8:
                    raise TypeError(f"Episode.{kind}[{name!r}]: expected uint8, got {frames.dtype}")
        if self.fps <= 0:
            raise ValueError(f"Episode.fps must be positive, got {self.fps}")
        if self.tactile_color_order not in ("RGB", "BGR"):
            raise ValueError(
                f"Episode.tactile_color_order must be 'RGB' or 'BGR', got {self.tactile_color_order!r}"
            )

    def __len__(self) -> int:
        return len(self.qpos)

    @property
    def state_dim(self) -> int:
        return int(self.qpos.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.action.shape[1])
