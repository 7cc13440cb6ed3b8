"""ResNet-18 tactile encoder: the study's end-to-end trained baseline.

timm ``resnet18`` (the ``tv_in1k`` weights equal torchvision's ``IMAGENET1K_V1``) without its
classifier; the tokens are the layer4 feature map flattened row-major, ``(B, h * w, 512)`` with
``(h, w) = (ceil(H / 32), ceil(W / 32))``. The same module encodes the cameras in
:func:`tactile_zoo.build`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import timm
import torch
from timm.layers import freeze_batch_norm_2d
from torch import nn

from ..constants import IMAGENET_MEAN, IMAGENET_STD
from ..hub import PretrainedMixin, StateDict, WeightSource
from ..layers.patchify import use_matmul_patchify
from ..protocols import InputSpec
from ..registry import register_encoder
from ..validation import check_image_size, check_images

# Output stride of every torchvision-style ResNet: conv1 (2) * maxpool (2) * layers 2-4 (2 each).
RESNET_STRIDE = 32


@dataclass
class TimmCNNConfig:
    """Architecture and preprocessing of a timm CNN tactile encoder (a ResNet by default).

    Attributes:
        arch: timm architecture name (``resnet18``; ``resnet34`` etc. also build).
        img_size: Input ``(H, W)`` the preprocessing resizes to, in pixels (an int: square).
        in_chans: Input channels.
        mean: Per-channel normalisation mean applied by the transform pipeline, or ``None``.
        std: Per-channel normalisation std, or ``None``.
        freeze_bn: Replace BatchNorm by frozen (inference-statistics) BatchNorm, as LeRobot's
            ACT backbone does; small policy batches make batch statistics unreliable.
        frozen_in_policy: Whether ACT training keeps this encoder frozen.
        needs_background: Whether the tactile stream is background-subtracted first.
    """

    arch: str = "resnet18"
    img_size: tuple[int, int] = (224, 224)
    in_chans: int = 3
    mean: tuple[float, ...] | None = IMAGENET_MEAN
    std: tuple[float, ...] | None = IMAGENET_STD
    freeze_bn: bool = True
    frozen_in_policy: bool = False
    needs_background: bool = True

    def __post_init__(self) -> None:
        self.img_size = check_image_size(self.img_size, "TimmCNNConfig.img_size")
        if self.mean is not None:
            self.mean = tuple(float(v) for v in self.mean)
        if self.std is not None:
            self.std = tuple(float(v) for v in self.std)


class TimmCNNEncoder(PretrainedMixin, nn.Module):
    """Any timm CNN (``config.arch``; ResNet-18 by default) as a tactile encoder returning its
    last feature map as tokens.

    ``forward(x: (B, C, H, W)) -> (B, ceil(H/32) * ceil(W/32), embed_dim)``;
    ``forward_map(x) -> (B, embed_dim, ceil(H/32), ceil(W/32))``.
    """

    num_prefix_tokens = 0

    def __init__(self, config: TimmCNNConfig | None = None) -> None:
        super().__init__()
        self.config = config or TimmCNNConfig()
        # Any timm CNN: num_features, forward_features, feature_info and pretrained_cfg are
        # timm's conventions, not members of a common typed base class.
        backbone: Any = timm.create_model(
            self.config.arch,
            pretrained=False,
            num_classes=0,
            global_pool="",
            in_chans=self.config.in_chans,
        )
        # A timm model with a ViT-style patch embedding (any arch name is accepted) gets the
        # reshape + matmul patchify; ResNets have none and are unchanged.
        use_matmul_patchify(backbone)
        self.backbone = freeze_batch_norm_2d(backbone) if self.config.freeze_bn else backbone
        self.embed_dim: int = int(self.backbone.num_features)
        self.frozen_in_policy: bool = self.config.frozen_in_policy
        self.input_spec = InputSpec(
            channels=self.config.in_chans,
            size=self.config.img_size,
            mean=self.config.mean,
            std=self.config.std,
            needs_background=self.config.needs_background,
            color_order="RGB",
        )

    def token_grid(self, hw: tuple[int, int]) -> tuple[int, int]:
        """``(ceil(H / 32), ceil(W / 32))`` for an input of ``hw = (H, W)`` pixels."""
        return (math.ceil(hw[0] / RESNET_STRIDE), math.ceil(hw[1] / RESNET_STRIDE))

    def forward_map(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W) -> (B, embed_dim, ceil(H/32), ceil(W/32))`` layer4 feature map."""
        check_images(x, f"{type(self).__name__} input", channels=self.config.in_chans)
        return self.backbone.forward_features(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W) -> (B, h * w, embed_dim)`` tokens, row-major over the layer4 grid."""
        return self.forward_map(x).flatten(2).transpose(1, 2)

    def checkpoint_filter(self, state_dict: StateDict) -> StateDict:
        """Map a timm/torchvision ResNet state dict (bare keys) onto ``backbone.*``.

        The classifier (``fc.*``) is dropped by name; ``num_batches_tracked`` counters are dropped
        only when the model has frozen BatchNorm (which keeps no counter).
        """
        own = self.state_dict()
        out: StateDict = {}
        for key, value in state_dict.items():
            if key.startswith("fc."):
                continue
            new_key = key if key.startswith("backbone.") else f"backbone.{key}"
            if new_key.endswith("num_batches_tracked") and new_key not in own:
                continue
            out[new_key] = value
        return out


RESNET18_WEIGHTS = WeightSource(
    repo_id="timm/resnet18.tv_in1k",
    files=("model.safetensors",),
    revision="590dfdd48494d2316a8385e1ca7fbec3b9359b35",
    licence="BSD-3-Clause",
)


@register_encoder("resnet18", weights=RESNET18_WEIGHTS)
def resnet18(**overrides: object) -> TimmCNNEncoder:
    """ResNet-18 (ImageNet init), trained end to end with the policy; 512-d layer4 tokens."""
    return TimmCNNEncoder(TimmCNNConfig(**overrides))  # type: ignore[arg-type]
