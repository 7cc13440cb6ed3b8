"""Smoke test of an installed (non-editable) tactile_zoo, run from outside the source tree."""

from __future__ import annotations

import sys
from pathlib import Path

import torch

import tactile_zoo as tz

here = Path(tz.__file__).resolve()
assert "site-packages" in here.parts, f"tactile_zoo imported from {here}, not an installed wheel"
assert tz.list_encoders() and tz.list_fusions()
from tactile_zoo.assets import load_digit_frame  # noqa: E402

frame = load_digit_frame()
assert frame.shape == (320, 240, 3), frame.shape
obs = tz.build(
    "resnet18",
    "concat",
    cameras=("wrist",),
    tactile_sensors=("left",),
    dim=32,
    vision_pretrained=False,
    encoder_kwargs={"img_size": [64, 48]},
).eval()
batch = {
    "observation.images.wrist": torch.rand(1, 3, 64, 64),
    "observation.tactile.left": torch.rand(1, 3, 64, 48),
    "observation.gripper_closed": torch.zeros(1, dtype=torch.bool),
}
with torch.no_grad():
    tokens, pos = obs(batch)
assert tokens.shape[0] == 1 and tokens.shape[-1] == 32 and bool(torch.isfinite(tokens).all())
sys.stdout.write(f"wheel smoke test passed: {here.parent}, tokens {tuple(tokens.shape)}\n")
