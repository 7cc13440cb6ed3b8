"""ResNet-18 tactile encoder: the study's end-to-end trained baseline.

timm ``resnet18`` (the ``tv_in1k`` weights equal torchvision's ``IMAGENET1K_V1``) without its
classifier; the tokens are the layer4 feature map flattened row-major, ``(B, h * w, 512)`` with
``(h, w) = (ceil(H / 32), ceil(W / 32))``. The same module, on any timm CNN, encodes the cameras
in :func:`tactile_zoo.build` (:func:`create_camera_encoder`).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import timm
import torch
from timm.layers import freeze_batch_norm_2d
from torch import nn

from ..constants import DEFAULT_VISION_BACKBONE, IMAGENET_MEAN, IMAGENET_STD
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
        """Map a timm/torchvision CNN state dict (bare keys) onto ``backbone.*``.

        The classifier (``fc.*``, and whatever timm's ``pretrained_cfg`` names it in other
        families) is dropped by name: it is not built (``num_classes=0``).
        ``num_batches_tracked`` counters are dropped only when the model has frozen BatchNorm
        (which keeps no counter).
        """
        classifier = self.backbone.pretrained_cfg.get("classifier") or ()
        heads = ("fc", classifier) if isinstance(classifier, str) else ("fc", *classifier)
        dropped = tuple(f"{h}." for h in heads)
        own = self.state_dict()
        out: StateDict = {}
        for key, value in state_dict.items():
            if key.startswith(dropped):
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


def camera_weights(backbone: str) -> WeightSource:
    """The ImageNet weights of a timm camera backbone: the study's pinned ResNet-18, else the
    hub repository of timm's default pretrained tag (unpinned)."""
    from timm.models import get_pretrained_cfg

    if backbone == DEFAULT_VISION_BACKBONE:
        return RESNET18_WEIGHTS
    cfg = get_pretrained_cfg(backbone)
    repo = getattr(cfg, "hf_hub_id", None) if cfg is not None else None
    if cfg is None or not repo:
        raise ValueError(
            f"vision_backbone {backbone!r}: timm names no hub repository with pretrained weights "
            "for it; use vision_pretrained=False or another backbone"
        )
    return WeightSource(
        repo_id=repo, files=("model.safetensors",), licence=str(cfg.license or "unknown")
    )


def create_camera_encoder(
    backbone: str = DEFAULT_VISION_BACKBONE,
    *,
    pretrained: bool = False,
    cache_dir: str | Path | None = None,
) -> TimmCNNEncoder:
    """The camera CNN: any timm CNN by name, classifier removed, BatchNorm frozen.

    Args:
        backbone: timm model name (``timm.list_models()``), LeRobot's ``vision_backbone``;
            its ``forward_features`` map is what the policy sees.
        pretrained: Load ImageNet weights (:func:`camera_weights`) from the hub or its cache.
        cache_dir: Hugging Face cache folder.

    Raises:
        ValueError: ``backbone`` is no timm model (the message lists close names).
        FileNotFoundError: ``pretrained`` and the weights are neither cached nor reachable (the
            message names ``vision_pretrained=False``).
    """
    if not isinstance(backbone, str) or not timm.is_model(backbone):
        close = difflib.get_close_matches(str(backbone), timm.list_models(), n=3, cutoff=0.7)
        hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
        raise ValueError(
            f"vision_backbone: {backbone!r} is not a timm model{hint}; expected a CNN name from "
            "timm.list_models(), e.g. 'resnet18'"
        )
    encoder = TimmCNNEncoder(TimmCNNConfig(arch=backbone))
    if pretrained:
        try:  # an upstream file, loaded as a tactile encoder's released weights are
            encoder.load_released(camera_weights(backbone), cache_dir=cache_dir)
        except FileNotFoundError as err:  # offline, no cache: say which switch needs no file
            raise FileNotFoundError(
                f"the camera CNN's ImageNet weights are missing: {err} Or keep the camera CNN "
                "random, which needs no download: tz.build(..., vision_pretrained=False), or "
                "vision_pretrained: false in a training config."
            ) from err
    return encoder
