"""Raw robot or simulator observations -> the policy's model tensors, exactly as in training.

A policy carries its preprocessing (LeRobot's policy preprocessor): ``policy.preprocessor`` is an
:class:`ObservationPreprocessor`, its settings (:class:`PreprocessorConfig`) are saved in the
policy's ``config.json``. It maps one raw observation, as a robot or simulator delivers it::

    observation.images.<camera>   uint8 (H, W, 3) RGB --/255, (3, H, W), resized to the
                                  training size if it differs--> (1, 3, H, W) float32
    observation.tactile.<sensor>  uint8 (H, W, 3) in the recorded colour order --the encoder's
                                  pipeline, one live stream per sensor--> (1, C, H', W') float32
    observation.state             (S,) --> (1, S) float32
    observation.gripper_closed    bool --> (1,) bool

to what :class:`~tactile_zoo.data.EpisodeDataset` serves in training (camera scaling, the tactile
pipeline with each sensor's background and frame history). The background of each sensor is the
mean of ``num_background_frames`` blank frames given at the start of every episode::

    policy.reset()                                   # resets the streams too
    for obs in blank_observations:                   # before contact
        policy.add_blank(obs)
    action = policy.select_action(raw_obs)           # raw in, absolute targets out

The way out is :class:`ActionPostprocessor`: the network's normalised chunk back to dataset
units, then delta -> absolute targets (``action_mode="delta"``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from ..constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX
from ..data.actions import to_absolute
from ..data.camera import camera_to_tensor, uint8_frame
from ..observation import ObservationEncoder
from ..transforms import TactileStream, for_encoder
from ..validation import check_raw_observation
from .config import ACTConfig
from .config import PreprocessorConfig as PreprocessorConfig  # its home; imported from here too
from .normalization import unnormalize


class ObservationPreprocessor:
    """Raw observations of one robot -> a model-ready batch of one (see the module docstring).

    Args:
        obs_encoder: The policy's observation encoder (its cameras, sensors and tactile
            encoder's ``input_spec`` define the inputs).
        policy_config: The policy's config; camera frames are resized to the sizes recorded in
            its ``input_shapes`` (the training size) when they differ.
        config: Colour order and background settings (default :class:`PreprocessorConfig`).

    Frames are processed on the CPU; ``device`` moves the result.
    """

    def __init__(
        self,
        obs_encoder: ObservationEncoder,
        policy_config: ACTConfig,
        config: PreprocessorConfig | None = None,
    ) -> None:
        self.config = config or PreprocessorConfig()
        if not isinstance(self.config, PreprocessorConfig):
            raise TypeError(f"config must be a PreprocessorConfig, got {type(config).__name__}")
        self.cameras = obs_encoder.cameras
        self.tactile_sensors = obs_encoder.tactile_sensors
        self.uses_gripper_state = obs_encoder.uses_gripper_state
        self._policy_config = policy_config
        self.streams: dict[str, TactileStream] = {}
        if obs_encoder.tactile_encoder is not None:
            pipeline = for_encoder(
                obs_encoder.tactile_encoder,
                color_order=self.config.tactile_color_order,  # type: ignore[arg-type]
                num_background_frames=self.config.num_background_frames,
            )
            self.streams = {s: pipeline.stream() for s in self.tactile_sensors}

    def reset(self) -> None:
        """Start an episode: forget every sensor's blank frames, background and history."""
        for stream in self.streams.values():
            stream.reset()

    @property
    def ready(self) -> bool:
        """Whether every sensor has its background (or needs none)."""
        return all(stream.ready for stream in self.streams.values())

    def add_blank(self, raw_obs: Mapping[str, Any]) -> bool:
        """Add one blank (no contact) frame per sensor from a raw observation (its
        ``observation.tactile.<sensor>`` entries; others are ignored). Returns :attr:`ready`."""
        for s, stream in self.streams.items():
            key = TACTILE_PREFIX + s
            if key not in raw_obs:
                raise KeyError(f"add_blank: the observation has no {key!r} (got {sorted(raw_obs)})")
            stream.add_blank(uint8_frame(raw_obs[key], key))
        return self.ready

    def _camera(self, x: object, key: str) -> torch.Tensor:
        # The conversion EpisodeDataset applies in training, resized to the recorded size.
        shapes = self._policy_config.input_shapes or {}
        return camera_to_tensor(x, key, shapes[key][1:] if key in shapes else None)

    def __call__(
        self, raw_obs: Mapping[str, Any], *, device: torch.device | str | None = None
    ) -> dict[str, torch.Tensor]:
        """One raw observation -> ``{key: tensor with batch dimension 1}`` (see the module
        docstring); advances each sensor's stream by one frame, so call it once per step."""
        check_raw_observation(
            raw_obs, self.cameras, self.tactile_sensors, gripper=self.uses_gripper_state
        )
        out: dict[str, torch.Tensor] = {}
        for key in (CAMERA_PREFIX + c for c in self.cameras):
            if isinstance(raw_obs[key], torch.Tensor) and raw_obs[key].dtype.is_floating_point:
                raise TypeError(
                    f"{key}: select_action takes one raw observation (uint8 (H, W, 3) frames); "
                    "a model-ready float batch goes through select_action_from_batch"
                )
            out[key] = self._camera(raw_obs[key], key)[None]
        for s, stream in self.streams.items():
            key = TACTILE_PREFIX + s
            if not stream.ready:
                raise ValueError(
                    f"{key}: no background yet ({stream.num_blank} of "
                    f"{self.config.num_background_frames} blank frames): at each episode start "
                    "call policy.reset(), then policy.add_blank(raw_obs) for "
                    f"{self.config.num_background_frames} observations without contact"
                )
            out[key] = stream(uint8_frame(raw_obs[key], key))
        state = torch.as_tensor(np.asarray(raw_obs[STATE_KEY]), dtype=torch.float32)
        if state.dim() != 1:
            raise ValueError(
                f"{STATE_KEY}: a raw observation holds one (S,) state vector, got shape "
                f"{tuple(state.shape)}"
            )
        out[STATE_KEY] = state[None]
        if GRIPPER_CLOSED_KEY in raw_obs:
            flag = np.asarray(raw_obs[GRIPPER_CLOSED_KEY])
            if flag.size != 1:
                raise ValueError(f"{GRIPPER_CLOSED_KEY}: expected one flag, got shape {flag.shape}")
            out[GRIPPER_CLOSED_KEY] = torch.tensor([bool(flag.reshape(()))])
        if device is not None:
            out = {k: v.to(device) for k, v in out.items()}
        return out


class ActionPostprocessor:
    """The network's normalised action chunk -> absolute targets in dataset units.

    Args:
        delta_dims: Leading action entries the network predicts relative to the state
            (``action_mode="delta"``); 0 for absolute actions.
    """

    def __init__(self, delta_dims: int) -> None:
        self.delta_dims = delta_dims

    def __call__(
        self, pred: torch.Tensor, state: torch.Tensor, mean: torch.Tensor, std: torch.Tensor
    ) -> torch.Tensor:
        """``pred`` ``(B, k, A)`` normalised, ``state`` ``(B, S)``, the action statistics
        ``(A,)`` -> ``(B, k, A)`` absolute targets."""
        chunk = unnormalize(pred.to(std.dtype), mean, std)
        return to_absolute(chunk, state, self.delta_dims) if self.delta_dims else chunk


def make_processors(
    obs_encoder: ObservationEncoder,
    policy_config: ACTConfig,
    config: PreprocessorConfig | None,
    delta_dims: int,
) -> tuple[ObservationPreprocessor, ActionPostprocessor]:
    """A policy's way in and way out (LeRobot's ``make_pre_post_processors``): the raw
    observation path of ``obs_encoder`` with the settings ``config``, and the action path for
    ``delta_dims`` relative entries."""
    return ObservationPreprocessor(obs_encoder, policy_config, config), ActionPostprocessor(
        delta_dims
    )
