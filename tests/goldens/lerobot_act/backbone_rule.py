"""The seeded rule that stands in for the ResNet-18 weights of the LeRobot ACT fixtures.

LeRobot's ResNet-18 alone is 11 M weights (45 MB), over the repository's file limit, so the
fixture folders hold every weight but the backbone's, and both sides regenerate the backbone
from this rule: ``make_fixture.py`` writes it into LeRobot's model before LeRobot computes the
reference chunks, and the test writes it into the folder copy it loads. Only torch is needed.

Rule: one ``torch.Generator`` seeded with :data:`SEED`; the keys of ``backbone_shapes.json``
(LeRobot's names, ``model.backbone.*``) in sorted order; each tensor is ``torch.randn`` of its
shape drawn from that generator, then scaled so the activations stay of order one through the
18 layers: convolutions by ``sqrt(2 / fan_in)`` (He), BatchNorm ``weight`` to ``1 + 0.1 x``,
``bias`` and ``running_mean`` to ``0.1 x``, ``running_var`` to ``exp(0.2 x)`` (positive).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

SEED = 20240514
SHAPES_FILE = Path(__file__).with_name("backbone_shapes.json")


def backbone_state(shapes: dict[str, list[int]] | None = None) -> dict[str, torch.Tensor]:
    """The backbone tensors by LeRobot key (``model.backbone.*``), float32, from the rule."""
    if shapes is None:
        shapes = json.loads(SHAPES_FILE.read_text())
    generator = torch.Generator().manual_seed(SEED)
    out: dict[str, torch.Tensor] = {}
    for key in sorted(shapes):
        shape = tuple(shapes[key])
        x = torch.randn(shape, generator=generator, dtype=torch.float32)
        if len(shape) == 4:
            out[key] = x * math.sqrt(2.0 / (shape[1] * shape[2] * shape[3]))
        elif key.endswith("running_var"):
            out[key] = torch.exp(0.2 * x)
        elif key.endswith(".weight"):
            out[key] = 1.0 + 0.1 * x
        else:  # BatchNorm bias and running_mean
            out[key] = 0.1 * x
    return out
