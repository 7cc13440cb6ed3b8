"""ACTConfig: LeRobot-compatible defaults, validation, JSON round trip."""

from __future__ import annotations

import json

import pytest

from tactile_zoo.act import ACTConfig


def test_defaults_match_lerobot_and_the_study() -> None:
    c = ACTConfig()
    assert (c.dim_model, c.n_heads, c.dim_feedforward, c.feedforward_activation) == (
        512,
        8,
        3200,
        "relu",
    )
    assert (c.n_encoder_layers, c.n_decoder_layers, c.pre_norm, c.dropout) == (4, 1, False, 0.1)
    assert (c.use_vae, c.n_vae_encoder_layers, c.latent_dim, c.kl_weight) == (True, 4, 32, 10.0)
    assert (c.chunk_size, c.temporal_ensemble_coeff, c.n_action_steps) == (120, 0.01, 1)
    assert (c.lr, c.backbone_lr, c.weight_decay, c.grad_clip_norm) == (1e-5, 1e-5, 1e-4, 10.0)


def test_round_trip_through_json() -> None:
    c = ACTConfig(chunk_size=10, input_shapes={"observation.images.top": (3, 48, 64)})
    back = ACTConfig.from_dict(json.loads(json.dumps(c.to_dict())))
    assert back == c
    assert back.input_shapes == {"observation.images.top": (3, 48, 64)}


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"dim_model": 30, "n_heads": 8}, "divisible by n_heads"),
        ({"chunk_size": 0}, "chunk_size must be a positive int"),
        ({"n_action_steps": 5}, "n_action_steps must be 1"),
        ({"temporal_ensemble_coeff": None, "n_action_steps": 200}, "cannot exceed chunk_size"),
        ({"feedforward_activation": "tanh"}, "feedforward_activation"),
        ({"dropout": 1.0}, "dropout"),
        ({"std_floor": 0.0}, "std_floor"),
        ({"input_shapes": {"observation.images.top": (48, 64)}}, r"must be \(C, H, W\)"),
    ],
)
def test_invalid_values_raise(overrides: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ACTConfig(**overrides)


def test_unknown_field_in_saved_config() -> None:
    with pytest.raises(TypeError, match=r"unknown ACTConfig fields \['chunk'\]"):
        ACTConfig.from_dict({"chunk": 3})
