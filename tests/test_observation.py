from __future__ import annotations

import pytest
import torch

import tactile_zoo as tz
from tactile_zoo.pos_embed import sine_2d

TINY = {"img_size": (64, 64)}


def _obs(batch: int = 2, tactile_hw: tuple[int, int] = (64, 64)) -> dict[str, torch.Tensor]:
    return {
        "observation.images.wrist": torch.rand(batch, 3, 64, 96),
        "observation.images.side": torch.rand(batch, 3, 96, 64),
        "observation.tactile.left": torch.rand(batch, 3, *tactile_hw),
        "observation.tactile.right": torch.rand(batch, 3, *tactile_hw),
        "observation.state": torch.rand(batch, 8),
        "observation.gripper_closed": torch.tensor([True, False][:batch]),
    }


@pytest.fixture(scope="module")
def model() -> tz.ObservationEncoder:
    return tz.build("resnet18", "concat", dim=64, encoder_kwargs=TINY).eval()


def test_token_layout_and_positions(model: tz.ObservationEncoder) -> None:
    with torch.no_grad():
        tokens, pos = model(_obs())
    # wrist 64x96 -> 2x3, side 96x64 -> 3x2, each sensor 64x64 -> 2x2 tokens
    assert tokens.shape == (2, 6 + 6 + 4 + 4, 64)
    assert pos.shape == (1, 20, 64)
    assert model.token_groups == {
        "camera.wrist": slice(0, 6),
        "camera.side": slice(6, 12),
        "tactile.left": slice(12, 16),
        "tactile.right": slice(16, 20),
    }
    assert torch.equal(pos[0, :6], sine_2d(2, 3, 64))
    assert torch.equal(pos[0, 12:16], pos[0, 16:20])


def test_inputs_of_one_size_share_a_backbone_call(model: tz.ObservationEncoder) -> None:
    camera_calls, tactile_calls = [], []
    hooks = [
        model.camera_encoder.backbone.conv1.register_forward_hook(
            lambda m, i, o: camera_calls.append(tuple(i[0].shape))
        ),
        model.tactile_encoder.backbone.conv1.register_forward_hook(
            lambda m, i, o: tactile_calls.append(tuple(i[0].shape))
        ),
    ]
    obs = _obs()
    obs["observation.images.side"] = torch.rand(2, 3, 64, 96)
    try:
        with torch.no_grad():
            model(obs)
    finally:
        for h in hooks:
            h.remove()
    assert camera_calls == [(4, 3, 64, 96)]
    assert tactile_calls == [(4, 3, 64, 64)]


def test_batched_backbone_matches_per_camera_calls(model: tz.ObservationEncoder) -> None:
    obs = _obs()
    obs["observation.images.side"] = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        tokens, _ = model(obs)
        single = {k: v for k, v in obs.items() if k != "observation.images.side"}
        solo = tz.ObservationEncoder(
            cameras=("wrist",),
            tactile_sensors=("left", "right"),
            dim=64,
            tactile_encoder=model.tactile_encoder,
            fusion=model.fusion,
        ).eval()
        solo.camera_encoder.load_state_dict(model.camera_encoder.state_dict())
        solo.camera_proj.load_state_dict(model.camera_proj.state_dict())
        solo_tokens, _ = solo(single)
    torch.testing.assert_close(tokens[:, :6], solo_tokens[:, :6], rtol=1e-5, atol=1e-5)


def test_vision_only_baseline() -> None:
    model = tz.build(None).eval()
    assert model.tactile_encoder is None and model.fusion is None
    obs = {
        "observation.images.wrist": torch.rand(1, 3, 64, 64),
        "observation.images.side": torch.rand(1, 3, 64, 64),
    }
    with torch.no_grad():
        tokens, pos = model(obs)
    assert tokens.shape == (1, 8, 512) and pos.shape == (1, 8, 512)
    assert set(model.token_groups) == {"camera.wrist", "camera.side"}


@pytest.mark.parametrize(
    "mutate, error, message",
    [
        (lambda o: o.pop("observation.tactile.left"), KeyError, "observation.tactile.left"),
        (
            lambda o: o.__setitem__("observation.tactile.left", torch.rand(3, 64, 64)),
            ValueError,
            r"4-D image batch \(B, C, H, W\), got 3-D shape \(3, 64, 64\)",
        ),
        (
            lambda o: o.__setitem__("observation.tactile.left", torch.rand(2, 6, 64, 64)),
            ValueError,
            r"expected 3 channels.*got \(2, 6, 64, 64\)",
        ),
        (
            lambda o: o.__setitem__(
                "observation.tactile.left", torch.zeros(2, 3, 64, 64, dtype=torch.uint8)
            ),
            TypeError,
            "floating-point.*torch.uint8",
        ),
        (
            lambda o: o["observation.tactile.left"].__setitem__((0, 0, 0, 0), float("nan")),
            ValueError,
            "NaN",
        ),
        (
            lambda o: o.__setitem__("observation.tactile.right", torch.rand(1, 3, 64, 64)),
            ValueError,
            r"batch size 2, got 1",
        ),
        (
            lambda o: o.__setitem__("observation.tactile.right", torch.rand(2, 3, 32, 64)),
            ValueError,
            r"same size; expected \(64, 64\), got \(32, 64\)",
        ),
        (
            lambda o: o.__setitem__("observation.images.side", torch.rand(2, 1, 64, 64)),
            ValueError,
            "expected 3 channels",
        ),
        (lambda o: o.__setitem__("observation.images.side", [1, 2]), TypeError, "torch.Tensor"),
    ],
)
def test_bad_inputs_raise_clear_errors(
    model: tz.ObservationEncoder, mutate, error, message
) -> None:
    obs = _obs()
    mutate(obs)
    with pytest.raises(error, match=message):
        model(obs)


def test_frozen_encoder_stays_in_eval_and_gets_no_gradients() -> None:
    enc = tz.create_encoder("resnet18", frozen_in_policy=True, **TINY)
    fusion = tz.create_fusion("concat", dim=32, tactile_dim=enc.embed_dim)
    model = tz.ObservationEncoder(
        cameras=("wrist",),
        tactile_sensors=("left", "right"),
        dim=32,
        tactile_encoder=enc,
        fusion=fusion,
    )
    model.train()
    assert not enc.training and model.camera_encoder.training
    obs = _obs()
    del obs["observation.images.side"]
    tokens, _ = model(obs)
    tokens.sum().backward()
    assert all(p.grad is None for p in enc.parameters())
    assert model.camera_proj.weight.grad is not None


def test_mismatched_components_are_rejected() -> None:
    enc = tz.create_encoder("resnet18", **TINY)
    with pytest.raises(ValueError, match="go together"):
        tz.ObservationEncoder(
            cameras=("w",), tactile_sensors=(), dim=8, tactile_encoder=enc, fusion=None
        )
    with pytest.raises(ValueError, match="at least one camera"):
        tz.ObservationEncoder(
            cameras=(), tactile_sensors=(), dim=8, tactile_encoder=None, fusion=None
        )
