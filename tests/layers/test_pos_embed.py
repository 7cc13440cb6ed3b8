"""The fixed position embeddings against their published formulas, written out here.

``sine_2d`` is DETR's ``PositionEmbeddingSine(num_pos_feats=dim / 2, temperature=10000,
normalize=True, scale=2 pi)`` (detr/models/position_encoding.py), which ACT adds to its camera
feature tokens; ``sine_1d`` is the Transformer sinusoid table ACT uses for its CVAE encoder. The
references below follow the papers' definitions element by element in numpy (no code shared
with ``tactile_zoo.layers.pos_embed``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import tactile_zoo as tz
from tactile_zoo.layers.pos_embed import sine_1d, sine_2d


def detr_sine(mask: np.ndarray, num_pos_feats: int) -> np.ndarray:
    """DETR's PositionEmbeddingSine for a padding ``mask (H, W)`` (True = padded): ``(H, W, 2F)``.

    The running count of valid pixels down each column (y) and along each row (x), divided by
    the last count plus 1e-6 and scaled to 2 pi; channel ``k`` of each half divides it by
    ``10000 ** (2 floor(k / 2) / F)`` and takes ``sin`` for even ``k``, ``cos`` for odd ``k``;
    the y half comes first.
    """
    valid = (~mask).astype(np.float64)
    y_embed = np.cumsum(valid, axis=0)
    x_embed = np.cumsum(valid, axis=1)
    eps, scale = 1e-6, 2 * math.pi
    y_embed = y_embed / (y_embed[-1:, :] + eps) * scale
    x_embed = x_embed / (x_embed[:, -1:] + eps) * scale
    h, w = mask.shape
    out = np.empty((h, w, 2 * num_pos_feats))
    for k in range(num_pos_feats):
        period = 10000.0 ** (2 * (k // 2) / num_pos_feats)
        trig = np.sin if k % 2 == 0 else np.cos
        out[:, :, k] = trig(y_embed / period)
        out[:, :, num_pos_feats + k] = trig(x_embed / period)
    return out


@pytest.mark.parametrize(
    "h, w, dim", [(1, 1, 8), (2, 3, 64), (5, 7, 32), (7, 5, 128), (15, 20, 512)]
)
def test_sine_2d_is_detr_position_embedding_sine(h: int, w: int, dim: int) -> None:
    reference = detr_sine(np.zeros((h, w), dtype=bool), dim // 2).reshape(h * w, dim)
    ours = sine_2d(h, w, dim).double().numpy()
    assert ours.shape == (h * w, dim)
    np.testing.assert_allclose(ours, reference, atol=2e-6, rtol=0)


def test_sine_2d_channel_layout_spelled_out() -> None:
    # One entry checked by hand: token (row 1, col 2) of a 2 x 3 grid, dim 8 (F = 4).
    pos = sine_2d(2, 3, 8).double()
    y, x = 2 / (2 + 1e-6) * 2 * math.pi, 3 / (3 + 1e-6) * 2 * math.pi
    expected = [
        math.sin(y), math.cos(y), math.sin(y / 100), math.cos(y / 100),
        math.sin(x), math.cos(x), math.sin(x / 100), math.cos(x / 100),
    ]  # fmt: skip
    assert pos[1 * 3 + 2].tolist() == pytest.approx(expected, abs=1e-6)


def test_camera_token_positions_follow_detr() -> None:
    # The observation encoder's camera tokens carry DETR's embedding of their feature grid.
    model = tz.build(
        "resnet18", "concat", dim=64, encoder_kwargs={"img_size": (64, 64)}, vision_pretrained=False
    ).eval()
    obs = {
        "observation.images.wrist": torch.rand(1, 3, 64, 96),
        "observation.images.side": torch.rand(1, 3, 96, 64),
        "observation.tactile.left": torch.rand(1, 3, 64, 64),
        "observation.tactile.right": torch.rand(1, 3, 64, 64),
        "observation.state": torch.rand(1, 8),
        "observation.gripper_closed": torch.tensor([True]),
    }
    with torch.no_grad():
        _, pos = model(obs)
    wrist = detr_sine(np.zeros((2, 3), dtype=bool), 32).reshape(6, 64)
    side = detr_sine(np.zeros((3, 2), dtype=bool), 32).reshape(6, 64)
    np.testing.assert_allclose(pos[0, :6].double().numpy(), wrist, atol=2e-6, rtol=0)
    np.testing.assert_allclose(pos[0, 6:12].double().numpy(), side, atol=2e-6, rtol=0)


@pytest.mark.parametrize("n, dim", [(1, 4), (7, 16), (122, 512)])
def test_sine_1d_is_the_transformer_sinusoid_table(n: int, dim: int) -> None:
    # Vaswani et al.: PE(p, 2i) = sin(p / 10000^(2i/d)), PE(p, 2i + 1) = cos(p / 10000^(2i/d)).
    reference = np.empty((n, dim))
    for p in range(n):
        for i in range(0, dim, 2):
            angle = p / 10000.0 ** (i / dim)
            reference[p, i] = math.sin(angle)
            if i + 1 < dim:
                reference[p, i + 1] = math.cos(angle)
    np.testing.assert_allclose(sine_1d(n, dim).double().numpy(), reference, atol=1e-6, rtol=0)
