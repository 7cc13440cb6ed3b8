"""Sparsh-DINO tactile encoder: a ViT over two stacked, background-subtracted DIGIT frames.

Architecture (facebookresearch/sparsh ``VisionTransformer`` as released in
``facebook/sparsh-dino-{small,base}``), built on timm's ``VisionTransformer``:

- 6-channel input ``[frame t (RGB), frame t - stride (RGB)]``, 16x16 patches (computed as
  reshape + matmul, :mod:`tactile_zoo.layers.patchify`);
- no CLS token, one register token, LayerScale (``ls1``/``ls2``), LayerNorm eps 1e-6;
- a *fixed* 2-D sinusoidal position embedding added to the patch tokens only; the register
  token is prepended afterwards and carries no position. The table is computed for the input's
  own patch grid (it is a closed-form function of the grid, so no interpolation is needed).

Tokens: ``(B, 1 + (H/16) * (W/16), D)`` = ``[register token, patch tokens row-major]``, after the
final LayerNorm (upstream's ``x_norm_regtokens`` and ``x_norm_patchtokens``).
"""

from __future__ import annotations

import logging
import math
import pickle
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from timm.models.vision_transformer import VisionTransformer
from torch import nn

from ..hub import CheckpointFormatError, PretrainedMixin, StateDict, WeightSource, unwrap_state_dict
from ..layers.patchify import use_matmul_patchify
from ..protocols import InputSpec
from ..registry import register_encoder
from ..validation import check_image_size, check_images, check_positive_int

logger = logging.getLogger(__name__)

PATCH_SIZE = 16
# Base of the geometric frequency ladder of upstream's SinusoidalEmbed ("resolution").
PE_TEMPERATURE = 10000.0
SPARSH_LICENCE = "CC-BY-NC-4.0"

# Keys of the DINO Lightning/Fabric module other than the teacher backbone. Dropped by name so that
# anything unforeseen still fails the strict load instead of vanishing silently.
_DINO_CKPT_BACKBONE = "teacher_encoder.backbone."
_DINO_CKPT_DROPPED_PREFIXES = (
    "student_encoder.",
    "teacher_encoder.dino_head.",
    "dino_loss.",
    "online_probes.",
)
_RELEASED_REGISTER_KEY = "register_tokens"
_RELEASED_FREQUENCY_KEY = "pos_embed.frequency_bands"


def sparsh_sincos_table(
    grid: tuple[int, int],
    dim: int,
    *,
    temperature: float = PE_TEMPERATURE,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Sparsh's fixed 2-D sinusoidal position table for a patch grid, ``(h * w, dim)`` float32.

    Positions are the integer patch indices ``(i, j)``, row-major over ``grid = (h, w)``. With
    ``nb = ceil(dim / 4)`` frequencies ``f_k = temperature ** (-k / nb)``, each position is encoded
    as ``[sin(i f), cos(i f), sin(j f), cos(j f)]`` (``4 * nb`` channels, truncated to ``dim``).
    This block order differs from timm's ``get_2d_sincos`` (which puts the column first and
    interleaves differently), so timm's helper cannot be used.
    """
    h, w = int(grid[0]), int(grid[1])
    if h <= 0 or w <= 0:
        raise ValueError(f"sparsh_sincos_table: grid must be positive (h, w), got {grid}")
    if dim <= 0 or dim % 2:
        raise ValueError(f"sparsh_sincos_table: dim must be a positive even number, got {dim}")
    num_bands = math.ceil(dim / 4)
    freqs = temperature ** -(
        torch.arange(num_bands, device=device, dtype=torch.float32) / num_bands
    )
    rows = torch.arange(h, device=device, dtype=torch.float32)
    cols = torch.arange(w, device=device, dtype=torch.float32)
    ii, jj = torch.meshgrid(rows, cols, indexing="ij")
    coords = torch.stack((ii.reshape(-1), jj.reshape(-1)), dim=-1)  # (h*w, 2)
    angles = coords[:, :, None] * freqs  # (h*w, 2, nb)
    table = torch.cat((angles.sin(), angles.cos()), dim=-1).flatten(1)  # (h*w, 4 nb)
    return table[:, :dim].contiguous()


@dataclass
class SparshConfig:
    """Architecture and preprocessing of a Sparsh ViT.

    Attributes:
        img_size: Input ``(H, W)`` in pixels the released weights were trained at (portrait
            ``(320, 240)`` for DIGIT); any multiple of 16 is accepted at run time.
        embed_dim: Token width ``D`` (384 ViT-S, 768 ViT-B).
        depth: Number of transformer blocks.
        num_heads: Attention heads; ``None`` means ``embed_dim // 64``.
        mlp_ratio: MLP hidden width / ``embed_dim``.
        in_chans: Input channels: two stacked RGB frames.
        num_register_tokens: Register tokens prepended to the patch tokens (released: 1).
        init_values: LayerScale initial value (released models have LayerScale; value only
            matters when training from scratch).
        frame_stride: Distance in frames between the two stacked frames ``[t, t - stride]``. The
            study uses 4 at 30 Hz (Sparsh's own DIGIT configs: 5 at 60 fps).
        crop_aspect: ``H / W`` of the centre crop taken from the portrait frame before resizing.
        frozen_in_policy: Whether ACT training keeps the encoder frozen (pretrained: yes).
    """

    img_size: tuple[int, int] = (320, 240)
    embed_dim: int = 768
    depth: int = 12
    num_heads: int | None = None
    mlp_ratio: float = 4.0
    in_chans: int = 6
    num_register_tokens: int = 1
    init_values: float = 1.0
    frame_stride: int = 4
    crop_aspect: float = 4.0 / 3.0
    frozen_in_policy: bool = True

    def __post_init__(self) -> None:
        self.img_size = check_image_size(self.img_size, "SparshConfig.img_size", PATCH_SIZE)
        if self.num_heads is None:
            self.num_heads = max(1, self.embed_dim // 64)
        if self.embed_dim <= 0 or self.embed_dim % 2:
            raise ValueError(
                f"SparshConfig.embed_dim must be a positive even number, got {self.embed_dim}"
            )
        if self.embed_dim % self.num_heads:
            raise ValueError(
                f"SparshConfig.embed_dim ({self.embed_dim}) must be divisible by num_heads "
                f"({self.num_heads})"
            )
        check_positive_int(self.depth, "SparshConfig.depth")
        if self.num_register_tokens < 0:
            raise ValueError(
                f"SparshConfig.num_register_tokens must be >= 0, got {self.num_register_tokens}"
            )
        if self.in_chans % 3:
            raise ValueError(
                f"SparshConfig.in_chans must stack whole RGB frames (a multiple of 3), "
                f"got {self.in_chans}"
            )
        check_positive_int(self.frame_stride, "SparshConfig.frame_stride")


class _SparshViT(VisionTransformer):
    """timm ViT whose position step is Sparsh's: fixed sine table on patches, then registers.

    Built with ``dynamic_img_size=True`` so the patch embedding returns ``(B, h, w, D)`` for any
    multiple of 16 and the grid is known when the table is chosen.
    """

    sincos_table: torch.Tensor  # (h * w, D) buffer for the config's grid

    def __init__(self, config: SparshConfig) -> None:
        assert config.num_heads is not None  # SparshConfig.__post_init__ resolves None
        super().__init__(
            img_size=config.img_size,
            patch_size=PATCH_SIZE,
            in_chans=config.in_chans,
            embed_dim=config.embed_dim,
            depth=config.depth,
            num_heads=config.num_heads,
            mlp_ratio=config.mlp_ratio,
            qkv_bias=True,
            init_values=config.init_values,
            class_token=False,
            reg_tokens=config.num_register_tokens,
            no_embed_class=True,
            # The position embedding is a fixed function of the grid, not a parameter.
            pos_embed="none",
            dynamic_img_size=True,
            global_pool="",
            num_classes=0,
        )
        # Reshape + matmul instead of the 6-channel 16x16 convolution, which oneDNN computes
        # wrongly in bf16 on some CPUs (see tactile_zoo.layers.patchify).
        use_matmul_patchify(self)
        self.grid_size = (config.img_size[0] // PATCH_SIZE, config.img_size[1] // PATCH_SIZE)
        # Non-persistent: checkpoints never carry it, and .to(device) moves it.
        self.register_buffer(
            "sincos_table", sparsh_sincos_table(self.grid_size, config.embed_dim), persistent=False
        )

    def _table(self, grid: tuple[int, int], ref: torch.Tensor) -> torch.Tensor:
        if grid == self.grid_size:
            table = self.sincos_table
        else:
            table = sparsh_sincos_table(grid, self.embed_dim, device=ref.device)
        return table.to(dtype=ref.dtype)

    def _pos_embed(self, x: torch.Tensor) -> torch.Tensor:
        b, h, w, d = x.shape
        x = x.reshape(b, h * w, d) + self._table((h, w), x)
        if self.reg_token is not None:
            x = torch.cat((self.reg_token.expand(b, -1, -1).to(x.dtype), x), dim=1)
        return self.pos_drop(x)


class SparshEncoder(PretrainedMixin, nn.Module):
    """Sparsh-DINO ViT returning ``[register token, patch tokens]``.

    ``forward(x: (B, 6, H, W)) -> (B, R + (H/16) * (W/16), D)`` for ``x`` in ``[0, 1]``
    (background-subtracted frames, no mean/std), ``H`` and ``W`` multiples of 16, ``R`` register
    tokens (1 for the released weights).
    """

    def __init__(self, config: SparshConfig | None = None) -> None:
        super().__init__()
        self.config = config or SparshConfig()
        self.backbone = _SparshViT(self.config)
        self.embed_dim: int = self.config.embed_dim
        self.num_prefix_tokens: int = self.config.num_register_tokens
        self.frozen_in_policy: bool = self.config.frozen_in_policy
        self.input_spec = InputSpec(
            channels=self.config.in_chans,
            size=self.config.img_size,
            needs_background=True,
            frame_stride=self.config.frame_stride,
            color_order="RGB",
            portrait=True,
            crop_aspect=self.config.crop_aspect,
        )

    def token_grid(self, hw: tuple[int, int]) -> tuple[int, int]:
        """``(H / 16, W / 16)`` for an input of ``hw = (H, W)`` pixels (multiples of 16)."""
        h, w = int(hw[0]), int(hw[1])
        if h % PATCH_SIZE or w % PATCH_SIZE or h <= 0 or w <= 0:
            raise ValueError(
                f"Sparsh takes H and W that are positive multiples of {PATCH_SIZE}, got ({h}, {w})"
            )
        return (h // PATCH_SIZE, w // PATCH_SIZE)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 6, H, W) -> (B, R + h * w, D)``: normalised register token(s), then patches."""
        check_images(
            x, f"{type(self).__name__} input", channels=self.config.in_chans, multiple_of=PATCH_SIZE
        )
        return self.backbone.forward_features(x)

    def split_tokens(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, R + N, D) -> (register (B, R, D), patches (B, N, D))``."""
        r = self.num_prefix_tokens
        return tokens[:, :r], tokens[:, r:]

    def read_checkpoint(self, path: Path) -> StateDict:
        """Read a released Sparsh file: bare-key ``.safetensors`` or the DINO ``.ckpt``.

        The released ``.ckpt`` files pickle the optimizer and schedulers; ``torch.load(
        weights_only=True)`` refuses them, and the error points at the safetensors file.
        A tensor-only re-save ``{"model": state_dict}`` / ``{"state_dict": ...}`` is accepted.
        """
        if path.is_dir() or path.suffix == ".safetensors":
            return super().read_checkpoint(path)
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint file not found: {path}")
        try:
            obj = torch.load(str(path), map_location="cpu", weights_only=True)
        except (pickle.UnpicklingError, RuntimeError, AttributeError, EOFError) as err:
            raise CheckpointFormatError(
                f"{path} cannot be read with torch.load(weights_only=True): Sparsh's released "
                ".ckpt files pickle the optimizer and learning-rate schedulers, and tactile_zoo "
                "never unpickles code. Use the released safetensors file instead "
                "(dino_vitbase.safetensors from facebook/sparsh-dino-base, "
                "dino_vitsmall.safetensors from facebook/sparsh-dino-small), i.e. "
                "create_encoder('sparsh_base', pretrained=True) or checkpoint=<that file>. "
                f"Underlying error: {str(err).splitlines()[0] if str(err) else type(err).__name__}"
            ) from err
        if isinstance(obj, Mapping) and isinstance(obj.get("model"), Mapping):
            obj = obj["model"]
        return self.checkpoint_filter(unwrap_state_dict(obj, str(path)))

    def checkpoint_filter(self, state_dict: StateDict) -> StateDict:
        """Map upstream Sparsh keys onto ``backbone.*`` (timm names).

        - DINO training checkpoints: keep ``teacher_encoder.backbone.*`` (the released encoder),
          drop the student, the DINO heads, the loss centre and online probes by name.
        - ``register_tokens`` -> ``reg_token``.
        - ``pos_embed.frequency_bands`` (upstream's buffer of the fixed sine frequencies) is
          dropped: the table is recomputed. Its shape is checked against ``ceil(D / 4)`` bands so
          a checkpoint of a different width fails here with a clear message.
        """
        if any(k.startswith(_DINO_CKPT_BACKBONE) for k in state_dict):
            state_dict = {
                k.removeprefix(_DINO_CKPT_BACKBONE) if k.startswith(_DINO_CKPT_BACKBONE) else k: v
                for k, v in state_dict.items()
                if not k.startswith(_DINO_CKPT_DROPPED_PREFIXES)
            }
        out: StateDict = {}
        for key, value in state_dict.items():
            key = key.removeprefix("backbone.")
            if key == _RELEASED_FREQUENCY_KEY:
                self._check_frequency_bands(value)
                continue
            if key == _RELEASED_REGISTER_KEY:
                key = "reg_token"
            out[f"backbone.{key}"] = value
        return out

    def _check_frequency_bands(self, bands: torch.Tensor) -> None:
        expected = (2, math.ceil(self.embed_dim / 4))
        if tuple(bands.shape) != expected:
            raise CheckpointFormatError(
                f"{_RELEASED_FREQUENCY_KEY} has shape {tuple(bands.shape)}, expected {expected} "
                f"for embed_dim={self.embed_dim}: the checkpoint is for a different width"
            )
        ours = PE_TEMPERATURE ** -(torch.arange(expected[1], dtype=torch.float32) / expected[1])
        comparable = bands.is_floating_point() and bands.device.type != "meta"
        if comparable and not torch.allclose(
            bands.float(), ours.expand(expected), rtol=1e-4, atol=1e-6
        ):
            logger.warning(
                "%s in the checkpoint differs from Sparsh's standard frequencies "
                "10000**(-k/%d); the fixed table uses the standard ones",
                _RELEASED_FREQUENCY_KEY,
                expected[1],
            )


SPARSH_BASE_WEIGHTS = WeightSource(
    repo_id="facebook/sparsh-dino-base",
    files=("dino_vitbase.safetensors",),
    revision="89e38eaade8eeedfa0f9c8857a76f57a2acd8206",
    licence=SPARSH_LICENCE,
)
# The full commit sha of facebook/sparsh-dino-small (main = 1aa732e...) could not be confirmed,
# so this source follows main.
SPARSH_SMALL_WEIGHTS = WeightSource(
    repo_id="facebook/sparsh-dino-small",
    files=("dino_vitsmall.safetensors",),
    revision=None,
    licence=SPARSH_LICENCE,
)

# num_heads is left to the config (embed_dim // 64: 6 for ViT-S, 12 for ViT-B), so overriding
# embed_dim alone gives a consistent head count.
_SMALL = {"embed_dim": 384, "depth": 12}
_BASE = {"embed_dim": 768, "depth": 12}


def _build(defaults: Mapping[str, object], overrides: Mapping[str, object]) -> SparshEncoder:
    return SparshEncoder(SparshConfig(**{**defaults, **overrides}))  # type: ignore[arg-type]


@register_encoder("sparsh_small", weights=SPARSH_SMALL_WEIGHTS)
def sparsh_small(**overrides: object) -> SparshEncoder:
    """Sparsh-DINO ViT-S/16 (frozen): 6-ch [t, t-4] background-subtracted DIGIT, 384-d tokens."""
    return _build(_SMALL, overrides)


@register_encoder("sparsh_base", weights=SPARSH_BASE_WEIGHTS)
def sparsh_base(**overrides: object) -> SparshEncoder:
    """Sparsh-DINO ViT-B/16 (frozen): 6-ch [t, t-4] background-subtracted DIGIT, 768-d tokens."""
    return _build(_BASE, overrides)


@register_encoder("sparsh", weights=SPARSH_BASE_WEIGHTS)
def sparsh(**overrides: object) -> SparshEncoder:
    """Sparsh-DINO (= sparsh_base, the study's choice): register + 300 patch tokens, 768-d."""
    return _build(_BASE, overrides)
