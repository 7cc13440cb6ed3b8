from __future__ import annotations

import numpy as np
import pytest
import torch

import tactile_zoo as tz
from tactile_zoo.demo import load_digit_frame
from tactile_zoo.transforms import ToFloat, for_encoder


def test_pipeline_from_spec_on_the_bundled_digit_frame() -> None:
    enc = tz.create_encoder("resnet18")
    frame = load_digit_frame()
    assert frame.shape == (320, 240, 3) and frame.dtype == np.uint8
    x = for_encoder(enc, color_order="BGR")(frame)
    assert x.shape == (1, 3, 224, 224) and x.dtype == torch.float32
    mean = torch.tensor(enc.input_spec.mean).view(1, 3, 1, 1)
    std = torch.tensor(enc.input_spec.std).view(1, 3, 1, 1)
    unnormalised = x * std + mean
    assert unnormalised.min() >= -1e-5 and unnormalised.max() <= 1 + 1e-5


def test_colour_order_is_swapped_only_when_needed() -> None:
    frame = np.zeros((2, 4, 4, 3), dtype=np.uint8)
    frame[..., 0] = 255  # blue in BGR
    rgb = ToFloat("BGR", "RGB")(frame)
    assert rgb[:, 2].eq(1).all() and rgb[:, 0].eq(0).all()
    same = ToFloat("RGB", "RGB")(frame)
    assert same[:, 0].eq(1).all()


def test_rejects_non_uint8_and_bad_shapes() -> None:
    to_float = ToFloat("RGB", "RGB")
    with pytest.raises(TypeError, match="uint8"):
        to_float(np.zeros((4, 4, 3), dtype=np.float32))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        to_float(np.zeros((4, 4), dtype=np.uint8))
