"""The numpy preprocessing and ensembling of tactile_zoo.deploy against their torch originals:
camera resizing, every registered encoder's tactile pipeline (background, colour order,
portrait, crops, frame stacking, mean/std) and temporal ensembling."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

import tactile_zoo as tz
from tactile_zoo.act import TemporalEnsembler as TorchEnsembler
from tactile_zoo.data.camera import camera_to_tensor
from tactile_zoo.deploy.ensemble import TemporalEnsembler
from tactile_zoo.deploy.preprocess import TactilePipeline, TactileStream, camera_input, resize
from tactile_zoo.transforms import for_spec
from tests.test_contracts import ENCODER_CASES


@settings(max_examples=30, deadline=None)
@given(
    hw=st.tuples(st.integers(1, 40), st.integers(1, 40)),
    out=st.tuples(st.integers(1, 40), st.integers(1, 40)),
)
def test_resize_is_torchs_antialiased_bilinear(hw: tuple[int, int], out: tuple[int, int]) -> None:
    x = torch.rand(3, *hw, generator=torch.Generator().manual_seed(sum(hw) + sum(out)))
    ref = F.interpolate(x[None], size=out, mode="bilinear", antialias=True, align_corners=False)
    got = resize(x.numpy(), out)
    assert got.shape == (3, *out)
    # Within a few float32 rounding steps of [0, 1] values (torch builds its weights in float).
    np.testing.assert_allclose(got, ref[0].numpy(), atol=1e-5, rtol=0)


def test_camera_input_matches_the_training_conversion() -> None:
    frame = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    for size in ((48, 64), (24, 32), (60, 50)):
        ref = camera_to_tensor(frame, "cam", size).numpy()
        np.testing.assert_allclose(camera_input(frame, "cam", size), ref, atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="uint8"):
        camera_input(frame.astype(np.float32), "cam", None)


@cache
def _spec(name: str) -> tz.InputSpec:
    overrides, _ = ENCODER_CASES[name]
    return tz.create_encoder(name, **overrides).input_spec


def _spec_dict(spec: tz.InputSpec) -> dict[str, object]:
    return dataclasses.asdict(spec)


@pytest.mark.parametrize("name", sorted(ENCODER_CASES))
@pytest.mark.parametrize("color_order", ["BGR", "RGB"])
def test_tactile_stream_matches_the_torch_stream(name: str, color_order: str) -> None:
    spec = _spec(name)
    if name == "resnet18":  # the stacking and cropping paths on an encoder that has neither
        spec = dataclasses.replace(spec, frame_stride=2, channels=6, mean=None, std=None,
                                   crop_aspect=4 / 3, portrait=True)  # fmt: skip
    rng = np.random.default_rng(1)
    # Landscape frames: the portrait rotation runs where the spec asks for it.
    blanks = rng.integers(0, 256, (3, 48, 64, 3), dtype=np.uint8)
    frames = rng.integers(0, 256, (5, 48, 64, 3), dtype=np.uint8)
    torch_stream = for_spec(spec, color_order=color_order, num_background_frames=3).stream()
    ours = TactileStream(TactilePipeline(_spec_dict(spec), color_order, 3))
    for blank in blanks:
        assert ours.add_blank(blank) == torch_stream.add_blank(blank)
    # torch's float32 resize weights are up to 2e-6 off the exact (float64) resize, which ours
    # matches to 1e-7; the std division scales that.
    atol = 5e-6 / min(min(spec.std or (1.0,)), 1.0)
    for frame in frames:
        ref = torch_stream(frame).numpy()
        got = ours(frame)
        assert got.shape == ref.shape
        np.testing.assert_allclose(got, ref, atol=atol, rtol=0)
    ours.reset()
    assert ours.ready == (not spec.needs_background)


@pytest.mark.parametrize("coeff", [0.01, 0.0, -0.2])
def test_ensembler_matches_the_torch_ensembler(coeff: float) -> None:
    k, a = 6, 3
    ours, ref = TemporalEnsembler(coeff, k), TorchEnsembler(coeff, k)
    g = torch.Generator().manual_seed(2)
    for _episode in range(2):
        for _ in range(20):
            chunk = torch.randn(1, k, a, generator=g) * 10
            expected = ref.update(chunk).numpy()
            np.testing.assert_allclose(ours.update(chunk.numpy()), expected, atol=1e-5, rtol=1e-6)
        ours.reset()
        ref.reset()
    with pytest.raises(ValueError, match="shape"):
        ours.update(np.zeros((1, k + 1, a), np.float32))
    with pytest.raises(ValueError, match="beyond float32"):
        TemporalEnsembler(-1.0, 100)
