"""T3 (Transferable Tactile Transformer) tactile encoder: DIGIT encoder + shared trunk as one ViT.

Upstream (alanzjl/t3) splits a ViT-B/16 into a per-sensor encoder (patch embedding, CLS token,
learned position embedding, blocks ``0..e-1``) and a trunk shared by all sensors (blocks
``e..e+t-1`` and the final LayerNorm). Run back to back they are exactly one timm
``VisionTransformer`` with ``depth = e + t``, except for one detail: the encoder's LayerNorms use
eps 1e-6 (timm's ViT default) and the trunk's use PyTorch's default 1e-5. This module is that one
ViT with the eps set per block.

Tokens: ``(B, 197, D)`` for the fixed 224x224 input, CLS first (``num_prefix_tokens = 1``) and
then the 14x14 patch grid row-major, after the trunk's final norm.

Known weakness (t3 issue #8): on DIGIT the CLS token barely separates contact from no contact;
the patch tokens carry the contact information.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import torch
from timm.models.vision_transformer import VisionTransformer
from torch import nn

from ..hub import CheckpointFormatError, PretrainedMixin, StateDict, WeightSource, read_state_dict
from ..layers.patchify import use_matmul_patchify
from ..protocols import InputSpec
from ..registry import register_encoder
from ..validation import check_image_size, check_images

logger = logging.getLogger(__name__)

PATCH_SIZE = 16
TRUNK_LN_EPS = 1e-5

# FoTa normalisation statistics of the DIGIT sensor (t3 dataset configs).
DIGIT_MEAN = (0.42094, 0.44041, 0.44151)
DIGIT_STD = (0.14661, 0.08972, 0.09041)

# Released layout of one model folder, e.g. models/t3_medium/ in alanz-mit/FoundationTactile.
TRUNK_FILE = "trunk.pth"
ENCODERS_DIR = "encoders"
SENSOR = "digit"

_BLOCK_KEY = re.compile(r"^blocks\.(\d+)\.(.+)$")
_ENCODER_STEM_KEYS = {"cls_token", "pos_embed", "patch_embed.proj.weight", "patch_embed.proj.bias"}


@dataclass
class T3Config:
    """Architecture and preprocessing of a T3 encoder + trunk.

    Attributes:
        img_size: Input size ``(H, W)`` in pixels; fixed, because the position embedding is
            learned for this grid (224 -> 14x14 patches).
        embed_dim: Token width ``D``.
        num_heads: Attention heads.
        encoder_depth: Blocks in the sensor-specific encoder (eps 1e-6 LayerNorms).
        trunk_depth: Blocks in the shared trunk (eps 1e-5 LayerNorms, plus the final norm).
        mlp_ratio: MLP hidden width / ``embed_dim``.
        resize_shorter: Preprocessing resizes the shorter side to this before the centre crop.
        mean: Per-channel normalisation mean (DIGIT statistics of FoTa).
        std: Per-channel normalisation std.
        frozen_in_policy: Whether ACT training keeps the encoder frozen (pretrained: yes).
    """

    img_size: tuple[int, int] = (224, 224)
    embed_dim: int = 768
    num_heads: int = 12
    encoder_depth: int = 3
    trunk_depth: int = 9
    mlp_ratio: float = 4.0
    resize_shorter: int = 256
    mean: tuple[float, float, float] = DIGIT_MEAN
    std: tuple[float, float, float] = DIGIT_STD
    frozen_in_policy: bool = True

    def __post_init__(self) -> None:
        self.img_size = check_image_size(self.img_size, "T3Config.img_size", PATCH_SIZE)
        if self.embed_dim <= 0 or self.num_heads <= 0 or self.embed_dim % self.num_heads:
            raise ValueError(
                f"T3Config.embed_dim ({self.embed_dim}) must be a positive multiple of num_heads "
                f"({self.num_heads})"
            )
        if (
            self.encoder_depth < 0
            or self.trunk_depth < 0
            or self.encoder_depth + self.trunk_depth < 1
        ):
            raise ValueError(
                "T3Config.encoder_depth and trunk_depth must be >= 0 with at least one block, got "
                f"{self.encoder_depth} and {self.trunk_depth}"
            )
        self.mean = tuple(float(v) for v in self.mean)  # type: ignore[assignment]
        self.std = tuple(float(v) for v in self.std)  # type: ignore[assignment]

    @property
    def depth(self) -> int:
        """Total blocks of the joined ViT."""
        return self.encoder_depth + self.trunk_depth


class T3Encoder(PretrainedMixin, nn.Module):
    """T3 DIGIT encoder + trunk as one ViT, returning all tokens after the final norm.

    ``forward(x: (B, 3, 224, 224)) -> (B, 197, D)`` for ``x`` normalised with the DIGIT mean/std
    (raw frames, no background subtraction); token 0 is CLS.
    """

    num_prefix_tokens = 1

    def __init__(self, config: T3Config | None = None) -> None:
        super().__init__()
        self.config = config or T3Config()
        cfg = self.config
        self.backbone = VisionTransformer(
            img_size=cfg.img_size,
            patch_size=PATCH_SIZE,
            in_chans=3,
            embed_dim=cfg.embed_dim,
            depth=cfg.depth,
            num_heads=cfg.num_heads,
            mlp_ratio=cfg.mlp_ratio,
            qkv_bias=True,
            class_token=True,
            global_pool="",
            num_classes=0,
        )
        # Patchify as reshape + matmul: immune to oneDNN's bf16 patch-conv bug, same weights.
        use_matmul_patchify(self.backbone)
        # timm builds every LayerNorm with eps 1e-6; the trunk's are PyTorch's default 1e-5.
        for block in self.backbone.blocks[cfg.encoder_depth :]:
            cast(nn.LayerNorm, block.norm1).eps = TRUNK_LN_EPS
            cast(nn.LayerNorm, block.norm2).eps = TRUNK_LN_EPS
        self.backbone.norm.eps = TRUNK_LN_EPS
        self.embed_dim: int = cfg.embed_dim
        self.frozen_in_policy: bool = cfg.frozen_in_policy
        self.input_spec = InputSpec(
            channels=3,
            size=cfg.img_size,
            mean=cfg.mean,
            std=cfg.std,
            needs_background=False,
            color_order="RGB",
            resize_shorter=cfg.resize_shorter,
        )

    def token_grid(self, hw: tuple[int, int]) -> tuple[int, int]:
        """``(14, 14)`` for the configured 224x224 input; other sizes raise ``ValueError``."""
        if tuple(int(v) for v in hw) != self.config.img_size:
            raise ValueError(
                f"T3 takes only its configured input size {self.config.img_size} (learned "
                f"position embedding), got {tuple(hw)}"
            )
        return (self.config.img_size[0] // PATCH_SIZE, self.config.img_size[1] // PATCH_SIZE)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3, 224, 224) -> (B, 1 + 196, D)``: CLS then patch tokens, after the final norm."""
        check_images(x, f"{type(self).__name__} input", channels=3, size=self.config.img_size)
        return self.backbone.forward_features(x)

    def read_checkpoint(self, path: Path) -> StateDict:
        """Read a released T3 model folder: ``encoders/digit.pth`` + ``trunk.pth``.

        Both files are plain ``torch.save(state_dict)`` pickles, read with
        ``weights_only=True``. The DIGIT encoder file is required: unlike upstream, no other
        sensor's encoder is ever substituted for a missing one.

        Raises:
            CheckpointFormatError: ``path`` is not a folder in that layout.
            FileNotFoundError: one of the two files is missing.
        """
        if not path.is_dir():
            raise CheckpointFormatError(
                f"T3 takes a model folder in the released layout ({ENCODERS_DIR}/{SENSOR}.pth + "
                f"{TRUNK_FILE}, e.g. models/t3_medium/ of alanz-mit/FoundationTactile) or a "
                f"tactile_zoo folder from save_pretrained; got the file {path}"
            )
        encoder_file = path / ENCODERS_DIR / f"{SENSOR}.pth"
        trunk_file = path / TRUNK_FILE
        if not encoder_file.is_file():
            others = sorted(p.name for p in (path / ENCODERS_DIR).glob("*.pth"))
            raise FileNotFoundError(
                f"{encoder_file} not found: T3 needs the DIGIT encoder. Other sensors' encoders "
                f"are never used in its place (found: {others or 'none'})"
            )
        if not trunk_file.is_file():
            raise FileNotFoundError(f"{trunk_file} not found: T3 needs the shared trunk")
        return self.merge_released(read_state_dict(encoder_file), read_state_dict(trunk_file))

    def merge_released(self, encoder: StateDict, trunk: StateDict) -> StateDict:
        """Join upstream encoder and trunk state dicts into ``backbone.*`` keys.

        Encoder ``blocks.i`` -> ``blocks.i``; trunk ``blocks.j`` -> ``blocks.{j + encoder_depth}``;
        trunk ``norm`` -> ``norm``; the encoder's stem keys keep their names. Block counts that
        disagree with the config raise, because a shifted block index would otherwise land on a
        valid key of the wrong block.
        """
        e, t = self.config.encoder_depth, self.config.trunk_depth
        out: StateDict = {}
        for part, state, offset, count in (("encoder", encoder, 0, e), ("trunk", trunk, e, t)):
            indices = set()
            for key, value in state.items():
                match = _BLOCK_KEY.match(key)
                if match:
                    idx = int(match.group(1))
                    indices.add(idx)
                    new_key = f"blocks.{idx + offset}.{match.group(2)}"
                else:
                    # Other keys are left in, prefixed: the strict load names them as unexpected.
                    stem = _ENCODER_STEM_KEYS if part == "encoder" else {"norm.weight", "norm.bias"}
                    new_key = key if key in stem else f"{part}.{key}"
                out[f"backbone.{new_key}"] = value
            if indices and max(indices) >= count:
                raise CheckpointFormatError(
                    f"the T3 {part} checkpoint has {max(indices) + 1} blocks but the config has "
                    f"{'encoder_depth' if part == 'encoder' else 'trunk_depth'}={count}; pass "
                    "matching encoder_depth/trunk_depth overrides"
                )
        return out


T3_MEDIUM_WEIGHTS = WeightSource(
    repo_id="alanz-mit/FoundationTactile",
    files=(f"models/t3_medium/{ENCODERS_DIR}/{SENSOR}.pth", f"models/t3_medium/{TRUNK_FILE}"),
    # Head of main, the commit after the one that added models/t3_medium/encoders/digit.pth.
    revision="e1a16123575eb26e789cf0129ced6f3ba081f2ed",
    repo_type="dataset",
    entry="models/t3_medium",
    licence="MIT",
)


@register_encoder("t3_medium", weights=T3_MEDIUM_WEIGHTS)
def t3_medium(**overrides: object) -> T3Encoder:
    """T3-medium (frozen): ViT-B/16 DIGIT encoder (3 blocks) + trunk (9), 197 x 768 tokens."""
    return T3Encoder(T3Config(**overrides))  # type: ignore[arg-type]


@register_encoder("t3", weights=T3_MEDIUM_WEIGHTS)
def t3(**overrides: object) -> T3Encoder:
    """T3 (= t3_medium): raw DIGIT frames, 224 crop, DIGIT mean/std; 197 x 768 tokens, CLS first."""
    return T3Encoder(T3Config(**overrides))  # type: ignore[arg-type]
