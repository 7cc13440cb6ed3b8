"""CLIP-R and CLIP-T fusion: contrastive visuo-tactile pretraining of the tactile projection.

Two stages (paper Section III-D):

1. **Pretraining** (:class:`ContrastivePretrainer`, :func:`pretrain`). For a batch of ``N``
   synchronous (camera frames, tactile frames) pairs::

       tactile (B, C, H', W') per sensor --tactile encoder--> (B, Nt, Dt) --1x1 proj--> (B, Nt, D)
           --mean over each sensor's tokens, concatenated over sensors--> (B, S * D)
           --tactile projector (Linear-GELU-Linear)--> L2-normalised z_t (B, E)
       camera (B, 3, H, W) in [0, 1] --ImageNet norm--> frozen ResNet-18 layer4 (B, 512, h, w)
           --mean over the map, concatenated over cameras--> (B, K * 512)
           --vision projector (Linear-GELU-Linear)--> L2-normalised z_v (B, E)
       loss = (CE(s z_t z_v^T, I) + CE(s z_v z_t^T, I)) / 2,  s = exp(min(log_s, ln 100))

   ``log_s`` is learned, initialised to ``ln(1 / 0.07)``. The vision encoder is frozen. A frozen
   pretrained tactile backbone (``frozen_in_policy=True``) stays frozen, so only the 1x1
   projection (and the projectors) learn; the ResNet-18 baseline trains its tactile encoder too.
   Pooling after the projection is the mean of the very tokens the policy later sees, so the
   contrastive objective shapes exactly the policy's tactile tokens. Under ``torch.distributed``
   every rank all-gathers the embeddings (gradients flow back to the rank that produced them), so
   negatives span the global batch and ``w`` ranks compute the loss and gradients of one process
   on the concatenated batch.
2. **Policy** (:class:`CLIPFusion`, registered as ``clip_r`` and ``clip_t``). The projectors are
   discarded; the projection is frozen and the tokens join the sequence as in Concat. The fusion
   also asks :class:`~tactile_zoo.observation.ObservationEncoder` to keep the tactile encoder
   frozen (``freezes_tactile_encoder``), including a contrastively trained ResNet-18.

CLIP-R and CLIP-T differ only in their batch sampler (:mod:`tactile_zoo.sampling`).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import math
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader, Dataset

from ..config_files import read_mapping_file
from ..hub import load_state_dict_strict
from ..observation import CAMERA_PREFIX, TACTILE_PREFIX, ObservationEncoder
from ..protocols import TactileEncoder
from ..registry import create_encoder, create_fusion, register_fusion
from ..validation import check_images, check_tensor
from .base import FusionBase, TokenJoiner

logger = logging.getLogger(__name__)

Variant = Literal["clip_r", "clip_t"]
VARIANTS: tuple[str, ...] = ("clip_r", "clip_t")
INIT_LOGIT_SCALE = math.log(1.0 / 0.07)
MAX_LOGIT_SCALE = math.log(100.0)
_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)

# --------------------------------------------------------------------------- policy-time fusion


@dataclass
class CLIPFusionConfig:
    """Arguments of :class:`CLIPFusion` (all set by :func:`tactile_zoo.build`)."""

    dim: int = 512
    tactile_dim: int = 512
    num_tactile_sensors: int = 2


class CLIPFusion(FusionBase):
    """Frozen contrastively trained 1x1 projection of the tactile tokens, then Concat joining.

    ``forward(visual: (B, Nv, dim), tactile: (B, Nt, tactile_dim), gripper_closed: (B,))
    -> (B, Nv + Nt, dim)``; ``gripper_closed`` is accepted for the common contract and unused.
    The projection is a per-token linear map (a 1x1 convolution over the token grid), present even
    when ``tactile_dim == dim`` because pretraining learns it. Its parameters have
    ``requires_grad=False``; the modality embeddings of the joiner stay trainable.

    Load pretrained weights with ``create_fusion("clip_r", ..., checkpoint=out / "fusion")``;
    ``pretrained_steps`` (a buffer saved with the weights) records how many contrastive steps the
    projection saw, and a forward with an untrained projection logs a warning once.
    """

    uses_gripper_state = False
    # Read by ObservationEncoder: the paper freezes the tactile encoder + projection after CLIP.
    freezes_tactile_encoder = True

    def __init__(self, config: CLIPFusionConfig | None = None) -> None:
        config = config or CLIPFusionConfig()
        super().__init__(config.dim, config.tactile_dim, config.num_tactile_sensors)
        self.config = config
        self.proj = nn.Linear(config.tactile_dim, config.dim)
        self.proj.requires_grad_(False)
        self.joiner = TokenJoiner(config.dim, config.num_tactile_sensors)
        self.register_buffer("pretrained_steps", torch.zeros((), dtype=torch.int64))
        self._warned_untrained = False

    def forward(
        self, visual: torch.Tensor, tactile: torch.Tensor, gripper_closed: torch.Tensor
    ) -> torch.Tensor:
        self.check_inputs(visual, tactile, gripper_closed)
        if not self._warned_untrained:
            self._warned_untrained = True
            if int(self.pretrained_steps) == 0:
                logger.warning(
                    "%s: the tactile projection was never contrastively pretrained; load one with "
                    "create_fusion(..., checkpoint=<pretrain output>/fusion)",
                    type(self).__name__,
                )
        return self.joiner(visual, self.proj(tactile))


@register_fusion("clip_r", licence="MIT")
def clip_r(**kwargs: int) -> CLIPFusion:
    """CLIP-R: frozen contrastive 1x1 projection (random cross-trajectory batches), then Concat."""
    return CLIPFusion(CLIPFusionConfig(**kwargs))


@register_fusion("clip_t", licence="MIT")
def clip_t(**kwargs: int) -> CLIPFusion:
    """CLIP-T: frozen contrastive 1x1 projection (time-aware one-trajectory batches), then Concat."""
    return CLIPFusion(CLIPFusionConfig(**kwargs))


# --------------------------------------------------------------------------- loss


class _GatherWithGrad(torch.autograd.Function):
    """All-gather ``(B, E)`` shards into ``(world * B, E)``; backward returns this rank's share of
    the gradient summed over all ranks (every rank's loss depends on every shard)."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        ctx.rank, ctx.batch = dist.get_rank(), x.shape[0]
        parts = [torch.empty_like(x) for _ in range(dist.get_world_size())]
        dist.all_gather(parts, x.contiguous())
        return torch.cat(parts)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        grad = grad.contiguous().clone()
        dist.all_reduce(grad)
        return grad[ctx.rank * ctx.batch : (ctx.rank + 1) * ctx.batch]


def gather_with_grad(x: torch.Tensor) -> tuple[torch.Tensor, int]:
    """``(B, E)`` local features -> ``((world * B, E) global features, offset of the local rows)``.

    Without an initialised process group (or with one process) returns ``(x, 0)``.
    """
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return x, 0
    return _GatherWithGrad.apply(x), dist.get_rank() * x.shape[0]


def clip_loss(
    tactile: torch.Tensor,
    vision: torch.Tensor,
    log_logit_scale: torch.Tensor | float,
    *,
    max_log_logit_scale: float = MAX_LOGIT_SCALE,
    gather: bool = True,
) -> torch.Tensor:
    """Symmetric InfoNCE of paired embeddings: the mean of the two cross-entropies.

    ``s = exp(min(log_logit_scale, max_log_logit_scale))``, logits ``s * tactile @ vision.T``;
    sample ``i``'s positive is ``vision[i]`` and vice versa. With ``gather`` and an initialised
    process group, the other ranks' embeddings are all-gathered as extra negatives and the value
    returned is this rank's rows of the global loss; their mean over ranks equals the loss of one
    process on the concatenated batch, and so do the gradients after DDP's averaging.

    Args:
        tactile: ``(B, E)`` embeddings, normally L2-normalised (the loss does not normalise).
        vision: ``(B, E)`` embeddings paired row by row with ``tactile``.
        log_logit_scale: Scalar log of the inverse temperature.
        max_log_logit_scale: Clamp of the log scale (CLIP: ``ln 100``).
        gather: All-gather across ranks when running distributed.

    Returns:
        A scalar tensor.
    """
    check_tensor(tactile, "clip_loss tactile")
    check_tensor(vision, "clip_loss vision")
    if tactile.dim() != 2 or tactile.shape != vision.shape:
        raise ValueError(
            "clip_loss: expected tactile and vision embeddings of one shape (B, E), got "
            f"{tuple(tactile.shape)} and {tuple(vision.shape)}"
        )
    if tactile.shape[0] == 0:
        raise ValueError("clip_loss: expected a non-empty batch, got B = 0")
    scale_log = torch.as_tensor(log_logit_scale, dtype=tactile.dtype, device=tactile.device)
    scale = scale_log.clamp(max=max_log_logit_scale).exp()
    if gather:
        all_vision, offset = gather_with_grad(vision)
        all_tactile, _ = gather_with_grad(tactile)
    else:
        all_vision, all_tactile, offset = vision, tactile, 0
    labels = torch.arange(tactile.shape[0], device=tactile.device) + offset
    loss_t = F.cross_entropy(scale * tactile @ all_vision.T, labels)
    loss_v = F.cross_entropy(scale * vision @ all_tactile.T, labels)
    return (loss_t + loss_v) / 2


# --------------------------------------------------------------------------- pretrainer


class ProjectionHead(nn.Sequential):
    """Two-layer GELU MLP ``(B, in_dim) -> (B, out_dim)``, the modality-specific projector."""

    def __init__(self, in_dim: int, hidden_dim: int, out_dim: int) -> None:
        super().__init__(nn.Linear(in_dim, hidden_dim), nn.GELU(), nn.Linear(hidden_dim, out_dim))


class CameraFeatures(nn.Module):
    """Frozen camera ResNet: ``[(B, 3, H_k, W_k)] in [0, 1]`` -> ``(B, K * embed_dim)``.

    Each camera's frame is ImageNet-normalised, encoded to its layer4 map and mean-pooled; the
    cameras' vectors are concatenated in order.
    """

    def __init__(self, encoder: nn.Module, mean: Sequence[float], std: Sequence[float]) -> None:
        super().__init__()
        self.encoder = encoder
        self.embed_dim = int(encoder.embed_dim)
        self.register_buffer("mean", torch.tensor(mean).view(1, -1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, -1, 1, 1), persistent=False)

    def forward(self, images: Sequence[torch.Tensor]) -> torch.Tensor:
        pooled = []
        for img in images:
            fmap = self.encoder.backbone.forward_features((img - self.mean) / self.std)
            pooled.append(fmap.mean(dim=(2, 3)))
        return torch.cat(pooled, dim=1)


def _camera_features(vision: nn.Module) -> CameraFeatures:
    from ..encoders.resnet import ResNetEncoder

    # A private copy: freezing it must not freeze the caller's camera encoder for ACT training.
    if isinstance(vision, ObservationEncoder):
        return CameraFeatures(copy.deepcopy(vision.camera_encoder), _IMAGENET_MEAN, _IMAGENET_STD)
    if isinstance(vision, ResNetEncoder):
        spec = vision.input_spec
        return CameraFeatures(
            copy.deepcopy(vision), spec.mean or _IMAGENET_MEAN, spec.std or _IMAGENET_STD
        )
    raise TypeError(
        "vision_encoder: expected an ObservationEncoder (its camera ResNet-18 is used) or a "
        f"ResNetEncoder, got {type(vision).__name__}"
    )


class ContrastivePretrainer(nn.Module):
    """CLIP-style alignment of tactile tokens with camera features (see the module docstring).

    Args:
        tactile_encoder: The tactile encoder shared by all sensors.
        vision_encoder: An :class:`~tactile_zoo.observation.ObservationEncoder` (its camera
            ResNet-18 is used) or a :class:`~tactile_zoo.encoders.resnet.ResNetEncoder`; a frozen
            copy is kept, the caller's module is untouched.
        variant: ``"clip_r"`` or ``"clip_t"``: the registry name of the exported fusion.
        dim: Policy token width ``D`` the projection maps to.
        cameras: Camera names, read from ``observation.images.<name>``.
        tactile_sensors: Sensor names, read from ``observation.tactile.<name>``.
        hidden_dim: Hidden width of both projectors.
        embed_dim: Width ``E`` of the shared embedding space.
        train_tactile_encoder: Whether the tactile encoder learns; default
            ``not tactile_encoder.frozen_in_policy`` (the ResNet-18 baseline learns, pretrained
            backbones stay frozen). The encoder is used, and trained, in place; its
            ``requires_grad`` flags are set accordingly.
        init_log_logit_scale: Initial ``log s`` (CLIP: ``ln(1 / 0.07)``).
        max_log_logit_scale: Upper clamp of ``log s`` (CLIP: ``ln 100``).

    ``forward(batch) -> (loss, {"logit_scale": s})`` for a batch with
    ``observation.images.<camera>`` ``(B, 3, H, W)`` in ``[0, 1]`` and
    ``observation.tactile.<sensor>`` model-ready ``(B, C, H', W')``.
    """

    def __init__(
        self,
        tactile_encoder: TactileEncoder,
        vision_encoder: nn.Module,
        *,
        variant: Variant = "clip_r",
        dim: int = 512,
        cameras: Sequence[str] = ("wrist", "side"),
        tactile_sensors: Sequence[str] = ("left", "right"),
        hidden_dim: int = 512,
        embed_dim: int = 256,
        train_tactile_encoder: bool | None = None,
        init_log_logit_scale: float = INIT_LOGIT_SCALE,
        max_log_logit_scale: float = MAX_LOGIT_SCALE,
    ) -> None:
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
        if not cameras or not tactile_sensors:
            raise ValueError(
                "ContrastivePretrainer needs at least one camera and one tactile sensor, got "
                f"cameras={list(cameras)}, tactile_sensors={list(tactile_sensors)}"
            )
        for label, value in (("dim", dim), ("hidden_dim", hidden_dim), ("embed_dim", embed_dim)):
            if not isinstance(value, int) or value <= 0:
                raise ValueError(
                    f"ContrastivePretrainer: {label} must be a positive int, got {value!r}"
                )
        if init_log_logit_scale > max_log_logit_scale:
            raise ValueError(
                f"init_log_logit_scale ({init_log_logit_scale}) exceeds max_log_logit_scale "
                f"({max_log_logit_scale})"
            )
        self.variant = variant
        self.cameras = tuple(cameras)
        self.tactile_sensors = tuple(tactile_sensors)
        self.dim = dim
        self.max_log_logit_scale = float(max_log_logit_scale)
        self.vision = _camera_features(vision_encoder)
        self.vision.requires_grad_(False)
        self.tactile_encoder = tactile_encoder
        self.train_tactile_encoder = (
            not bool(tactile_encoder.frozen_in_policy)
            if train_tactile_encoder is None
            else bool(train_tactile_encoder)
        )
        self.tactile_encoder.requires_grad_(self.train_tactile_encoder)
        self.fusion: CLIPFusion = create_fusion(  # type: ignore[assignment]
            variant,
            dim=dim,
            tactile_dim=int(tactile_encoder.embed_dim),
            num_tactile_sensors=len(self.tactile_sensors),
        )
        self.fusion.proj.requires_grad_(True)
        self.fusion.joiner.requires_grad_(False)  # not part of the contrastive objective
        self.tactile_head = ProjectionHead(len(self.tactile_sensors) * dim, hidden_dim, embed_dim)
        self.vision_head = ProjectionHead(
            len(self.cameras) * self.vision.embed_dim, hidden_dim, embed_dim
        )
        self.log_logit_scale = nn.Parameter(torch.tensor(float(init_log_logit_scale)))
        self.register_buffer("num_steps", torch.zeros((), dtype=torch.int64))
        self.train()

    @classmethod
    def from_observation_encoder(
        cls, obs_encoder: ObservationEncoder, *, variant: Variant = "clip_r", **kwargs: Any
    ) -> ContrastivePretrainer:
        """Pretrain the tactile side of ``obs_encoder`` against its own camera ResNet-18."""
        if obs_encoder.tactile_encoder is None:
            raise ValueError("obs_encoder is vision-only: it has no tactile encoder to pretrain")
        return cls(
            obs_encoder.tactile_encoder,
            obs_encoder,
            variant=variant,
            dim=obs_encoder.dim,
            cameras=obs_encoder.cameras,
            tactile_sensors=obs_encoder.tactile_sensors,
            **kwargs,
        )

    # ------------------------------------------------------------------ modes and state

    def train(self, mode: bool = True) -> ContrastivePretrainer:
        super().train(mode)
        self.vision.eval()
        if not self.train_tactile_encoder:
            self.tactile_encoder.eval()
        return self

    @property
    def logit_scale(self) -> torch.Tensor:
        """The inverse temperature ``s = exp(min(log s, ln 100))`` in use (scalar tensor)."""
        return self.log_logit_scale.clamp(max=self.max_log_logit_scale).exp()

    def trainable_modules(self) -> dict[str, nn.Module]:
        """The parts whose weights pretraining changes (what a resume checkpoint stores)."""
        modules: dict[str, nn.Module] = {
            "fusion": self.fusion,
            "tactile_head": self.tactile_head,
            "vision_head": self.vision_head,
        }
        if self.train_tactile_encoder:
            modules["tactile_encoder"] = self.tactile_encoder  # type: ignore[assignment]
        return modules

    def training_state(self) -> dict[str, dict[str, torch.Tensor]]:
        state = {k: m.state_dict() for k, m in self.trainable_modules().items()}
        state["scalars"] = {
            "log_logit_scale": self.log_logit_scale.detach().clone(),
            "num_steps": self.num_steps.clone(),
        }
        return state

    def load_training_state(self, state: Mapping[str, Mapping[str, torch.Tensor]]) -> None:
        """Strictly restore :meth:`training_state` (every part, every key)."""
        expected = set(self.trainable_modules()) | {"scalars"}
        if set(state) != expected:
            raise ValueError(
                f"training state holds parts {sorted(state)}, this pretrainer has {sorted(expected)}"
            )
        for name, module in self.trainable_modules().items():
            load_state_dict_strict(module, state[name], source=f"training state [{name}]")
        scalars = state["scalars"]
        if set(scalars) != {"log_logit_scale", "num_steps"}:
            raise ValueError(f"training state scalars: unexpected keys {sorted(scalars)}")
        with torch.no_grad():
            self.log_logit_scale.copy_(scalars["log_logit_scale"])
            self.num_steps.copy_(scalars["num_steps"])

    def param_groups(self, weight_decay: float) -> list[dict[str, Any]]:
        """AdamW groups: decay on weight matrices, none on biases, norms and the logit scale."""
        decay, no_decay = [], []
        for name, p in self.named_parameters():
            if not p.requires_grad:
                continue
            (no_decay if p.dim() < 2 or name == "log_logit_scale" else decay).append(p)
        return [
            {"params": decay, "weight_decay": weight_decay},
            {"params": no_decay, "weight_decay": 0.0},
        ]

    @torch.no_grad()
    def after_step(self) -> None:
        """Call after each optimiser step: clamps ``log s`` to ``<= ln 100`` and counts the step."""
        self.log_logit_scale.clamp_(max=self.max_log_logit_scale)
        self.num_steps += 1

    # ------------------------------------------------------------------ forward

    def _inputs(
        self, batch: Mapping[str, torch.Tensor]
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        if not isinstance(batch, Mapping):
            raise TypeError(f"batch must be a mapping of tensors, got {type(batch).__name__}")
        keys = [CAMERA_PREFIX + c for c in self.cameras] + [
            TACTILE_PREFIX + s for s in self.tactile_sensors
        ]
        missing = [k for k in keys if k not in batch]
        if missing:
            raise KeyError(f"batch is missing {missing}; expected keys {keys}")
        first = check_images(batch[keys[0]], keys[0], channels=3)
        b = first.shape[0]
        images = [
            check_images(batch[CAMERA_PREFIX + c], CAMERA_PREFIX + c, channels=3, batch=b)
            for c in self.cameras
        ]
        channels = self.tactile_encoder.input_spec.channels
        tactile = [
            check_images(batch[TACTILE_PREFIX + s], TACTILE_PREFIX + s, channels=channels, batch=b)
            for s in self.tactile_sensors
        ]
        return images, tactile

    def encode_tactile(self, frames: Sequence[torch.Tensor]) -> torch.Tensor:
        """Per-sensor ``(B, C, H', W')`` frames -> L2-normalised ``(B, E)`` tactile embeddings."""
        b, s = frames[0].shape[0], len(frames)
        x = torch.cat(list(frames))
        if self.train_tactile_encoder:
            tokens = self.tactile_encoder(x)
        else:
            with torch.no_grad():
                tokens = self.tactile_encoder(x)
        pooled = self.fusion.proj(tokens).mean(dim=1)  # (S * B, D)
        pooled = pooled.reshape(s, b, self.dim).transpose(0, 1).reshape(b, s * self.dim)
        return F.normalize(self.tactile_head(pooled), dim=-1)

    def encode_vision(self, images: Sequence[torch.Tensor]) -> torch.Tensor:
        """Per-camera ``(B, 3, H, W)`` frames in ``[0, 1]`` -> L2-normalised ``(B, E)`` embeddings."""
        with torch.no_grad():
            features = self.vision(images)
        return F.normalize(self.vision_head(features), dim=-1)

    def forward(
        self, batch: Mapping[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        images, tactile = self._inputs(batch)
        z_t = self.encode_tactile(tactile)
        z_v = self.encode_vision(images)
        loss = clip_loss(
            z_t, z_v, self.log_logit_scale, max_log_logit_scale=self.max_log_logit_scale
        )
        return loss, {"logit_scale": self.logit_scale.detach()}

    # ------------------------------------------------------------------ export

    def export(self) -> tuple[CLIPFusion, nn.Module]:
        """The policy-time parts: ``(fusion, tactile_encoder)``, copies detached from training.

        The fusion's projection is frozen (``requires_grad=False``) and records the number of
        pretraining steps. The tactile encoder is the trained one for the baseline (marked
        ``frozen_in_policy=True``, as the paper freezes it in ACT) and the unchanged backbone
        otherwise; both are eval-mode copies that ``save_pretrained`` can write.
        """
        fusion = copy.deepcopy(self.fusion).eval()
        fusion.requires_grad_(True)
        fusion.proj.requires_grad_(False)
        fusion.pretrained_steps.copy_(self.num_steps)
        encoder = copy.deepcopy(self.tactile_encoder).eval()
        encoder.requires_grad_(True)
        if self.train_tactile_encoder:
            _mark_frozen_in_policy(encoder)
        return fusion, encoder  # type: ignore[return-value]


def _mark_frozen_in_policy(encoder: nn.Module) -> None:
    encoder.frozen_in_policy = True  # type: ignore[assignment]
    config = getattr(encoder, "config", None)
    if dataclasses.is_dataclass(config) and "frozen_in_policy" in {
        f.name for f in dataclasses.fields(config)
    }:
        config.frozen_in_policy = True  # type: ignore[union-attr]
        build = getattr(encoder, "_tz_build_config", None)
        if build is not None:
            build["kwargs"] = {**build["kwargs"], "frozen_in_policy": True}


# --------------------------------------------------------------------------- data


class EpisodeFrames(Dataset[dict[str, torch.Tensor]]):
    """In-memory episodes addressed by ``(episode_index, frame_index)``, for pretraining.

    An item holds ``observation.images.<camera>`` ``(3, H, W)`` float32 in ``[0, 1]`` and
    ``observation.tactile.<sensor>`` ``(C, H', W')`` float32 preprocessed by
    ``tactile_zoo.transforms.for_encoder(encoder)`` with the episode's background (the mean of its
    first ``num_background_frames`` tactile frames), the same keys and values as
    :class:`tactile_zoo.data.EpisodeDataset` serves from files.
    """

    def __init__(
        self,
        episodes: Sequence[Any],
        encoder: TactileEncoder,
        *,
        cameras: Sequence[str] | None = None,
        tactile_sensors: Sequence[str] | None = None,
        num_background_frames: int = 50,
    ) -> None:
        from ..data import Episode
        from ..transforms import for_encoder

        if not episodes:
            raise ValueError("EpisodeFrames: expected at least one episode, got none")
        bad = [i for i, e in enumerate(episodes) if not isinstance(e, Episode)]
        if bad:
            raise TypeError(
                f"EpisodeFrames: expected tactile_zoo.data.Episode items, got others at {bad[:5]}"
            )
        self.episodes = list(episodes)
        first = self.episodes[0]
        self.cameras = tuple(cameras) if cameras is not None else tuple(first.images)
        self.tactile_sensors = (
            tuple(tactile_sensors) if tactile_sensors is not None else tuple(first.tactile)
        )
        for i, ep in enumerate(self.episodes):
            missing = [c for c in self.cameras if c not in ep.images] + [
                s for s in self.tactile_sensors if s not in ep.tactile
            ]
            if missing:
                raise ValueError(f"EpisodeFrames: episode {i} lacks streams {missing}")
        self.pipelines = {
            order: for_encoder(
                encoder, color_order=order, num_background_frames=num_background_frames
            )
            for order in {ep.tactile_color_order for ep in self.episodes}
        }
        self._backgrounds: dict[tuple[int, str], Any] = {}

    def __len__(self) -> int:
        return sum(len(e) for e in self.episodes)

    def gripper_masks(self) -> list[np.ndarray]:
        return [np.asarray(e.gripper_closed, dtype=bool) for e in self.episodes]

    def tasks(self) -> list[str]:
        return [e.task for e in self.episodes]

    def _background(self, ep: int, sensor: str) -> Any:
        episode = self.episodes[ep]
        pipeline = self.pipelines[episode.tactile_color_order]
        if not pipeline.needs_background:
            return None
        key = (ep, sensor)
        if key not in self._backgrounds:
            frames = episode.tactile[sensor][: pipeline.num_background_frames]
            self._backgrounds[key] = pipeline.estimate_background(frames)
        return self._backgrounds[key]

    def __getitem__(self, index: tuple[int, int]) -> dict[str, torch.Tensor]:
        ep, t = (int(v) for v in index)
        if not 0 <= ep < len(self.episodes) or not 0 <= t < len(self.episodes[ep]):
            raise IndexError(f"(episode, frame) = {index} out of range")
        episode = self.episodes[ep]
        item: dict[str, torch.Tensor] = {}
        for cam in self.cameras:
            frame = torch.from_numpy(np.ascontiguousarray(episode.images[cam][t]))
            item[CAMERA_PREFIX + cam] = frame.permute(2, 0, 1).float().div_(255.0)
        pipeline = self.pipelines[episode.tactile_color_order]
        with torch.no_grad():
            for s in self.tactile_sensors:
                x = pipeline.process_at(episode.tactile[s], [t], self._background(ep, s))
                item[TACTILE_PREFIX + s] = x[0]
        return item


# --------------------------------------------------------------------------- training loop


@dataclass
class ClipPretrainConfig:
    """Everything :func:`pretrain` needs (the JSON/YAML file of ``tactile-zoo pretrain-clip``).

    Attributes:
        variant: ``"clip_r"`` or ``"clip_t"`` (selects the sampler and the exported fusion).
        encoder: Tactile encoder registry name.
        output_dir: Run folder (see :func:`pretrain` for its layout).
        data: Folder(s) of ``*.hdf5`` episodes (e.g. one per task); ignored when episodes are
            passed to :func:`pretrain` directly.
        encoder_kwargs: Architecture overrides of the tactile encoder.
        tactile_pretrained: Load the encoder's released weights.
        tactile_checkpoint: Or load the tactile encoder from this local checkpoint.
        vision_pretrained: Initialise the camera ResNet-18 from ImageNet (hub or cache).
        vision_checkpoint: Or load it from this checkpoint (a ``save_pretrained`` folder of an
            ObservationEncoder or ResNet encoder, or a timm/torchvision ResNet-18 file).
        cameras: Cameras to use (default: all of the first episode's).
        tactile_sensors: Tactile sensors to use (default: all of the first episode's).
        dim: Policy token width ``D`` of the projection (ACT's ``dim_model``).
        hidden_dim: Hidden width of the projectors.
        embed_dim: Width of the contrastive embedding.
        batch_size: Global batch size; default 256 (CLIP-R) or 32 (CLIP-T).
        min_stride: CLIP-T minimum frame distance within a task.
        closed_fraction: Share of closed-gripper draws per batch.
        skip_short_episodes: CLIP-T: leave out too-short episodes instead of failing.
        steps: Optimiser steps.
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay on weight matrices.
        seed: Seeds the initialisation and the sampler.
        log_every: Steps between metric logs (``metrics.jsonl`` and ``logging``).
        checkpoint_every: Steps between resume checkpoints.
        resume: Continue from ``output_dir/checkpoints/last.pt`` when it exists.
        num_workers: DataLoader worker processes.
        num_background_frames: Blank frames averaged into each tactile background.
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
    """

    variant: str = "clip_r"
    encoder: str = "resnet18"
    output_dir: str = "clip_pretrain"
    data: str | list[str] | None = None
    encoder_kwargs: dict[str, Any] = field(default_factory=dict)
    tactile_pretrained: bool = False
    tactile_checkpoint: str | None = None
    vision_pretrained: bool = True
    vision_checkpoint: str | None = None
    cameras: list[str] | None = None
    tactile_sensors: list[str] | None = None
    dim: int = 512
    hidden_dim: int = 512
    embed_dim: int = 256
    batch_size: int | None = None
    min_stride: int = 30
    closed_fraction: float = 0.5
    skip_short_episodes: bool = False
    steps: int = 2000
    lr: float = 3e-4
    weight_decay: float = 1e-4
    seed: int = 0
    log_every: int = 10
    checkpoint_every: int = 200
    resume: bool = True
    num_workers: int = 0
    num_background_frames: int = 50
    device: str = "auto"

    # Fields that may change between a run and its resumption.
    _RESUMABLE = (
        "output_dir",
        "steps",
        "log_every",
        "checkpoint_every",
        "resume",
        "num_workers",
        "device",
        "data",
    )

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.batch_size is None:
            self.batch_size = 256 if self.variant == "clip_r" else 32
        for name in (
            "steps",
            "log_every",
            "checkpoint_every",
            "dim",
            "hidden_dim",
            "embed_dim",
            "batch_size",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"ClipPretrainConfig.{name} must be a positive int, got {value!r}")
        if self.lr <= 0 or self.weight_decay < 0:
            raise ValueError(
                f"lr must be > 0 and weight_decay >= 0, got {self.lr}, {self.weight_decay}"
            )
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device must be 'auto', 'cpu' or 'cuda', got {self.device!r}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> ClipPretrainConfig:
        """Build from a mapping, naming unknown keys in the error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown pretrain-clip config keys {unknown}; known: {sorted(known)}")
        return cls(**dict(values))

    @classmethod
    def from_file(cls, path: str | Path) -> ClipPretrainConfig:
        """Read a ``.json`` or ``.yaml`` / ``.yml`` file."""
        values = read_mapping_file(path, "pretrain-clip config")
        return cls.from_dict(values)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def identity(self) -> dict[str, Any]:
        """The fields a resumed run must share with the run that wrote the checkpoint."""
        return {k: v for k, v in self.to_dict().items() if k not in self._RESUMABLE}


def _distributed_setup() -> tuple[int, int, bool]:
    """``(rank, world_size, we_initialised)``; joins a torchrun group when the env asks for one."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), False
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend)
        return dist.get_rank(), dist.get_world_size(), True
    return 0, 1, False


def _device(config: ClipPretrainConfig, world_size: int) -> torch.device:
    want_cuda = config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available())
    if not want_cuda:
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise ValueError("device='cuda' but CUDA is not available")
    return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")) if world_size > 1 else 0)


def _build_tactile_encoder(config: ClipPretrainConfig) -> TactileEncoder:
    torch.manual_seed(config.seed)
    return create_encoder(
        config.encoder,
        pretrained=config.tactile_pretrained,
        checkpoint=config.tactile_checkpoint,
        **config.encoder_kwargs,
    )


def _build_pretrainer(
    config: ClipPretrainConfig,
    tactile: TactileEncoder,
    cameras: Sequence[str],
    sensors: Sequence[str],
) -> ContrastivePretrainer:
    from ..encoders.resnet import RESNET18_WEIGHTS, ResNetConfig, ResNetEncoder
    from ..hub import resolve_weight_source

    vision = ResNetEncoder(ResNetConfig())
    if config.vision_checkpoint is not None:
        path = Path(config.vision_checkpoint)
        if path.is_dir() and (path / "config.json").is_file():
            from ..hub import from_pretrained

            saved = from_pretrained(path)
            if isinstance(saved, ObservationEncoder):
                vision = saved.camera_encoder
            elif isinstance(saved, ResNetEncoder):
                vision = saved
            else:
                raise TypeError(
                    f"vision_checkpoint {path} holds a {type(saved).__name__}; expected an "
                    "ObservationEncoder or a ResNet encoder"
                )
        else:
            vision.load_checkpoint(path)
    elif config.vision_pretrained:
        vision.load_checkpoint(resolve_weight_source(RESNET18_WEIGHTS))
    return ContrastivePretrainer(
        tactile,
        vision,
        variant=config.variant,  # type: ignore[arg-type]
        dim=config.dim,
        cameras=cameras,
        tactile_sensors=sensors,
        hidden_dim=config.hidden_dim,
        embed_dim=config.embed_dim,
    )


def _dataset(
    config: ClipPretrainConfig, episodes: Sequence[Any] | None, encoder: TactileEncoder
) -> tuple[Dataset, list[np.ndarray], list[str], tuple[str, ...], tuple[str, ...]]:
    if episodes is not None:
        ds = EpisodeFrames(
            episodes,
            encoder,
            cameras=config.cameras,
            tactile_sensors=config.tactile_sensors,
            num_background_frames=config.num_background_frames,
        )
        return ds, ds.gripper_masks(), ds.tasks(), ds.cameras, ds.tactile_sensors
    if config.data is None:
        raise ValueError("pretrain: pass episodes=... or set config.data to episode folder(s)")
    from ..data.dataset import EpisodeDataset
    from ..data.hdf5 import list_episodes

    roots = [config.data] if isinstance(config.data, str) else list(config.data)
    paths = [p for root in roots for p in list_episodes(root)]
    if not paths:
        raise ValueError(f"pretrain: no episode files (*.hdf5) in {roots}")
    ds = EpisodeDataset(
        paths,
        encoder=encoder,
        chunk_size=1,
        cameras=config.cameras,
        tactile_sensors=config.tactile_sensors,
        num_background_frames=config.num_background_frames,
    )
    tasks = [info.task for info in ds.infos]
    return ds, ds.gripper_masks(), tasks, ds.cameras, ds.tactile_sensors


def make_sampler(
    config: ClipPretrainConfig,
    gripper_masks: Sequence[np.ndarray],
    tasks: Sequence[str],
    *,
    rank: int = 0,
    world_size: int = 1,
    start_step: int = 0,
) -> Any:
    """The variant's batch sampler over the episodes, yielding this rank's shards from ``start_step``."""
    from ..sampling import ClipRSampler, ClipTSampler

    common = {
        "batch_size": config.batch_size,
        "closed_fraction": config.closed_fraction,
        "seed": config.seed,
        "rank": rank,
        "world_size": world_size,
        "num_batches": max(config.steps - start_step, 0),
        "start_step": start_step,
    }
    if config.variant == "clip_r":
        return ClipRSampler(gripper_masks, tasks, **common)
    return ClipTSampler(
        gripper_masks,
        tasks,
        min_stride=config.min_stride,
        skip_short_episodes=config.skip_short_episodes,
        **common,
    )


def _save_checkpoint(
    path: Path,
    step: int,
    model: ContrastivePretrainer,
    optimizer: torch.optim.Optimizer,
    config: ClipPretrainConfig,
) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(
        {
            "step": step,
            "config": json.dumps(config.identity(), sort_keys=True),
            "model": model.training_state(),
            "optimizer": optimizer.state_dict(),
            "torch_rng": torch.get_rng_state(),
        },
        tmp,
    )
    os.replace(tmp, path)  # a crash mid-write never leaves a truncated last.pt


def _load_checkpoint(
    path: Path,
    model: ContrastivePretrainer,
    optimizer: torch.optim.Optimizer,
    config: ClipPretrainConfig,
) -> int:
    state = torch.load(path, map_location="cpu", weights_only=True)
    saved = json.loads(state["config"])
    # Through JSON on both sides, so tuples and lists of the same values compare equal.
    current = json.loads(json.dumps(config.identity(), sort_keys=True))
    if saved != current:
        diff = sorted(k for k in set(saved) | set(current) if saved.get(k) != current.get(k))
        raise ValueError(
            f"{path} was written by a run with a different configuration (fields {diff}); use a "
            "new output_dir or set resume: false"
        )
    model.load_training_state(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"])
    return int(state["step"])


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop records after ``step``: a run that died past its last checkpoint logged steps that the
    resumed run repeats."""
    if not path.is_file():
        return
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    kept = [ln for ln in lines if json.loads(ln)["step"] <= step]
    if len(kept) != len(lines):
        path.write_text("".join(ln + "\n" for ln in kept))


def pretrain(
    config: ClipPretrainConfig | Mapping[str, Any],
    *,
    episodes: Sequence[Any] | None = None,
) -> Path:
    """Contrastive pretraining of a tactile encoder's projection (CLIP-R or CLIP-T).

    Runs ``config.steps`` AdamW steps of :class:`ContrastivePretrainer` on batches from
    :class:`~tactile_zoo.sampling.ClipRSampler` / :class:`~tactile_zoo.sampling.ClipTSampler`
    over ``episodes`` (in-memory :class:`tactile_zoo.data.Episode` objects) or the episode files in
    ``config.data``. Under ``torchrun`` (``WORLD_SIZE > 1``) it joins the process group (gloo on
    CPU, NCCL on CUDA), each rank draws its shard of the global batch and DDP averages gradients,
    which reproduces a single-process run on the full batch.

    Output folder (``config.output_dir``)::

        config.json            the run's configuration
        metrics.jsonl          {"step", "world_size", "loss", "logit_scale"} every log_every
                               steps; the loss is the global batch's (mean over ranks)
        checkpoints/last.pt    resume state (weights_only-loadable): step, trainable weights,
                               optimizer, RNG
        fusion/                the exported CLIPFusion (save_pretrained)
        tactile_encoder/       the tactile encoder to use with it (save_pretrained)

    Use the result with ``tz.build(encoder, variant, tactile_checkpoint=out / "tactile_encoder",
    fusion_kwargs={"checkpoint": str(out / "fusion")})``.

    Returns:
        The output folder.
    """
    from tqdm.auto import tqdm

    if not isinstance(config, ClipPretrainConfig):
        config = ClipPretrainConfig.from_dict(config)
    rank, world, we_initialised = _distributed_setup()
    try:
        device = _device(config, world)
        out = Path(config.output_dir)
        tactile = _build_tactile_encoder(config)
        dataset, masks, tasks, cameras, sensors = _dataset(config, episodes, tactile)
        # Building the sampler validates the episodes (CLIP-T lengths) before any training.
        make_sampler(config, masks, tasks, rank=rank, world_size=world)
        model = _build_pretrainer(config, tactile, cameras, sensors).to(device)
        optimizer = torch.optim.AdamW(model.param_groups(config.weight_decay), lr=config.lr)
        ckpt_path = out / "checkpoints" / "last.pt"
        start = 0
        if config.resume and ckpt_path.is_file():
            start = _load_checkpoint(ckpt_path, model, optimizer, config)
            logger.info("resuming %s from step %d (%s)", config.variant, start, ckpt_path)
        if rank == 0:
            out.mkdir(parents=True, exist_ok=True)
            (out / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
            _truncate_metrics(out / "metrics.jsonl", start)
        sampler = make_sampler(config, masks, tasks, rank=rank, world_size=world, start_step=start)
        loader = DataLoader(
            dataset,
            batch_sampler=sampler,
            num_workers=config.num_workers,
            pin_memory=device.type == "cuda",
        )
        ddp = (
            nn.parallel.DistributedDataParallel(
                model, device_ids=[device.index] if device.type == "cuda" else None
            )
            if world > 1
            else model
        )
        model.train()
        progress = tqdm(
            total=config.steps,
            initial=start,
            desc=f"pretrain {config.variant}",
            disable=rank != 0 or not sys.stderr.isatty(),
        )
        step = start
        for batch in loader:
            batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
            loss, logs = ddp(batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            model.after_step()
            step += 1
            progress.update(1)
            if step % config.log_every == 0 or step == config.steps:
                global_loss = loss.detach().clone()
                if world > 1:
                    dist.all_reduce(global_loss)
                    global_loss /= world
                record = {
                    "step": step,
                    "world_size": world,
                    "loss": float(global_loss),
                    "logit_scale": float(logs["logit_scale"]),
                }
                progress.set_postfix(
                    loss=f"{record['loss']:.4f}", scale=f"{record['logit_scale']:.2f}"
                )
                if rank == 0:
                    logger.info(
                        "%s step %d loss %.4f logit_scale %.3f",
                        config.variant,
                        step,
                        record["loss"],
                        record["logit_scale"],
                    )
                    with (out / "metrics.jsonl").open("a") as f:
                        f.write(json.dumps(record) + "\n")
            if rank == 0 and (step % config.checkpoint_every == 0 or step == config.steps):
                _save_checkpoint(ckpt_path, step, model, optimizer, config)
        progress.close()
        if rank == 0:
            fusion, encoder = model.export()
            fusion.cpu().save_pretrained(out / "fusion")
            encoder.cpu().save_pretrained(out / "tactile_encoder")
            logger.info("wrote %s/fusion and %s/tactile_encoder", out, out)
        if world > 1:
            dist.barrier()
        return out
    finally:
        if we_initialised:
            dist.destroy_process_group()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tactile_zoo.fusion.clip CONFIG`` (what ``tactile-zoo pretrain-clip`` runs)."""
    import argparse

    parser = argparse.ArgumentParser(description="CLIP-R / CLIP-T contrastive pretraining")
    parser.add_argument("config", help="JSON or YAML file of ClipPretrainConfig fields")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    pretrain(ClipPretrainConfig.from_file(args.config))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = [
    "CLIPFusion",
    "CLIPFusionConfig",
    "CameraFeatures",
    "ClipPretrainConfig",
    "ContrastivePretrainer",
    "EpisodeFrames",
    "ProjectionHead",
    "clip_loss",
    "gather_with_grad",
    "make_sampler",
    "pretrain",
]
