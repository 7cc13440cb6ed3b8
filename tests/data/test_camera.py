"""The one camera conversion shared by the dataset and the policy's processor."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from tactile_zoo.data.camera import camera_to_tensor


@settings(max_examples=25, deadline=None)
@given(
    h=st.integers(1, 12),
    w=st.integers(1, 12),
    size=st.none() | st.tuples(st.integers(1, 12), st.integers(1, 12)),
    seed=st.integers(0, 2**16),
)
def test_camera_to_tensor_is_chw_in_unit_range(
    h: int, w: int, size: tuple[int, int] | None, seed: int
) -> None:
    frame = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    out = camera_to_tensor(frame, "observation.images.x", size)
    assert out.dtype == torch.float32 and out.shape == (3, *(size or (h, w)))
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    if size is None or size == (h, w):  # exactly the recorded value / 255, numpy or tensor
        expected = torch.from_numpy(frame).permute(2, 0, 1).float() / 255
        assert torch.equal(out, expected)
        assert torch.equal(camera_to_tensor(torch.from_numpy(frame), "x"), expected)


def test_camera_to_tensor_refuses_what_is_not_one_uint8_frame() -> None:
    with pytest.raises(ValueError, match=r"observation.images.x: .*uint8 \(H, W, 3\)"):
        camera_to_tensor(np.zeros((2, 4, 4, 3), np.uint8), "observation.images.x")
    with pytest.raises(TypeError, match="observation.images.x: expected a uint8"):
        camera_to_tensor([[0]], "observation.images.x")
