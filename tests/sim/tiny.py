"""A tiny ACT policy for the simulated station (8 joint targets, one camera, two DIGITs)."""

from __future__ import annotations

import tactile_zoo as tz
from tactile_zoo.act import ACTPolicy
from tactile_zoo.act.preprocess import PreprocessorConfig

from ..act.tiny import tiny_config


def sim_policy(camera: str = "wrist") -> ACTPolicy:
    """ResNet-18 camera and touch at 32x32, D=32, a forward every 8 steps from an action
    queue (as a deployed ACT can run), 2 background frames."""
    obs = tz.build(
        "resnet18",
        cameras=(camera,),
        dim=32,
        vision_pretrained=False,
        encoder_kwargs={"img_size": (32, 32)},
    )
    return ACTPolicy(
        tiny_config(n_action_steps=8, temporal_ensemble_coeff=None),
        obs,
        action_dim=8,
        state_dim=8,
        preprocessor=PreprocessorConfig(num_background_frames=2),
    )
