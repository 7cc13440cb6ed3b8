"""The visuo-tactile observation encoder that :func:`tactile_zoo.build` returns.

Data flow for one control step (LeRobot-style keys)::

    observation.images.<camera>  (B, 3, H, W) in [0, 1] --ImageNet norm--> shared ResNet-18
        --> layer4 map --1x1 conv--> (B, h*w, dim) per camera, DETR 2-D sine positions
    observation.tactile.<sensor> (B, C, H', W') model-ready (see tactile_zoo.transforms)
        --> one tactile encoder shared by all sensors --> (B, Nt, Dt) per sensor
    fusion(visual (B, Nv, dim), tactile (B, S*Nt, Dt), observation.gripper_closed (B,))
        --> tokens (B, N, dim), positions (1, N, dim)

Cameras with the same image size go through the backbone in one call, and so do all tactile
sensors, which is what makes a policy step cheap.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import nn

from .constants import (
    CAMERA_PREFIX,
    GRIPPER_CLOSED_KEY,
    IMAGENET_MEAN,
    IMAGENET_STD,
    OBSERVATION_PREFIX,
    TACTILE_PREFIX,
)
from .hub import PretrainedMixin, resolve_weight_source
from .pos_embed import sine_1d, sine_2d
from .protocols import Fusion, TactileEncoder
from .registry import create_encoder, create_fusion, register_factory, set_build_config
from .validation import check_flags, check_images


class ObservationEncoder(PretrainedMixin, nn.Module):
    """Cameras + tactile sensors -> the token sequence and positions a policy attends over.

    Args:
        cameras: Camera names; images are read from ``observation.images.<name>``.
        tactile_sensors: Tactile sensor names (``observation.tactile.<name>``); empty for the
            vision-only baseline.
        dim: Token width ``D`` of the output (ACT's ``dim_model``).
        tactile_encoder: Encoder shared by all tactile sensors, or ``None`` (vision only).
        fusion: Fusion layer joining visual and tactile tokens, or ``None`` (vision only).

    ``forward(obs) -> (tokens (B, N, D), pos (1, N, D))``. After a forward,
    :attr:`token_groups` maps ``"camera.<name>"`` / ``"tactile.<name>"`` to the slice of the
    ``N`` tokens each input contributed.
    """

    def __init__(
        self,
        *,
        cameras: Sequence[str],
        tactile_sensors: Sequence[str],
        dim: int,
        tactile_encoder: TactileEncoder | None,
        fusion: Fusion | None,
    ) -> None:
        super().__init__()
        from .encoders.resnet import ResNetConfig, ResNetEncoder

        if not cameras:
            raise ValueError("ObservationEncoder needs at least one camera")
        if len(set(cameras)) != len(cameras) or len(set(tactile_sensors)) != len(tactile_sensors):
            raise ValueError(f"duplicate camera or sensor names: {cameras}, {tactile_sensors}")
        vision_only = tactile_encoder is None
        if (fusion is None) != vision_only or bool(tactile_sensors) == vision_only:
            raise ValueError(
                "a tactile encoder, a fusion and at least one tactile sensor go together "
                f"(got encoder={type(tactile_encoder).__name__}, fusion={type(fusion).__name__}, "
                f"sensors={list(tactile_sensors)})"
            )
        self.cameras = tuple(cameras)
        self.tactile_sensors = tuple(tactile_sensors)
        self.dim = dim
        self.camera_encoder = ResNetEncoder(ResNetConfig())
        self.camera_proj = nn.Conv2d(self.camera_encoder.embed_dim, dim, kernel_size=1)
        self.tactile_encoder = tactile_encoder
        self.fusion = fusion
        for name, values in (("image_mean", IMAGENET_MEAN), ("image_std", IMAGENET_STD)):
            self.register_buffer(name, torch.tensor(values).view(1, 3, 1, 1), persistent=False)
        self._layout_cache: dict[tuple[Any, ...], tuple[torch.Tensor, dict[str, slice]]] = {}
        self.token_groups: dict[str, slice] = {}
        if self.tactile_frozen:
            self.tactile_encoder.requires_grad_(False)
            self.tactile_encoder.eval()

    @property
    def tactile_frozen(self) -> bool:
        """Whether the tactile encoder is kept frozen (no gradients, eval mode) in the policy.

        True when the encoder says so (``frozen_in_policy``) or the fusion requires it
        (``freezes_tactile_encoder``: the CLIP fusions, whose projection was fitted to it).
        """
        if self.tactile_encoder is None:
            return False
        return bool(self.tactile_encoder.frozen_in_policy) or bool(
            getattr(self.fusion, "freezes_tactile_encoder", False)
        )

    @property
    def uses_gripper_state(self) -> bool:
        return self.fusion is not None and bool(self.fusion.uses_gripper_state)

    def train(self, mode: bool = True) -> ObservationEncoder:
        super().train(mode)
        if self.tactile_frozen:
            self.tactile_encoder.eval()
        return self

    @property
    def input_keys(self) -> tuple[str, ...]:
        """Observation keys ``forward`` reads."""
        keys = [CAMERA_PREFIX + c for c in self.cameras] + [
            TACTILE_PREFIX + s for s in self.tactile_sensors
        ]
        if self.uses_gripper_state:
            keys.append(GRIPPER_CLOSED_KEY)
        return tuple(keys)

    def _require(self, obs: Mapping[str, torch.Tensor], key: str) -> torch.Tensor:
        if key not in obs:
            present = sorted(k for k in obs if k.startswith(OBSERVATION_PREFIX))
            raise KeyError(
                f"observation is missing {key!r}; expected keys {list(self.input_keys)}, got {present}"
            )
        return obs[key]

    def forward(self, obs: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Encode one batch of observations.

        Args:
            obs: ``observation.images.<camera>`` float ``(B, 3, H, W)`` in ``[0, 1]`` (RGB),
                ``observation.tactile.<sensor>`` model-ready float ``(B, C, H', W')`` (all
                sensors the same size), and ``observation.gripper_closed`` ``(B,)`` bool when
                the fusion uses it.

        Returns:
            ``tokens (B, N, dim)`` and their positional embeddings ``pos (1, N, dim)``.
        """
        if not isinstance(obs, Mapping):
            raise TypeError(f"observation must be a mapping of tensors, got {type(obs).__name__}")
        images: list[torch.Tensor] = []
        for key in (CAMERA_PREFIX + c for c in self.cameras):
            b = images[0].shape[0] if images else None  # the first camera sets the batch size
            images.append(check_images(self._require(obs, key), key, channels=3, batch=b))
        batch = images[0].shape[0]
        visual, camera_grids = self._encode_cameras(images)
        if self.tactile_encoder is None:
            tokens, tactile_layout = visual, None
        else:
            tactile, tactile_layout = self._encode_tactile(obs, batch)
            if self.uses_gripper_state:
                gripper = check_flags(
                    self._require(obs, GRIPPER_CLOSED_KEY), GRIPPER_CLOSED_KEY, batch=batch
                )
            else:
                gripper = torch.zeros(batch, dtype=torch.bool, device=tactile.device)
            tokens = self.fusion(visual, tactile, gripper)
        pos, groups = self._layout(camera_grids, tactile_layout, tokens.device)
        if tokens.shape[1] != pos.shape[1]:
            raise RuntimeError(
                f"fusion {type(self.fusion).__name__} returned {tokens.shape[1]} tokens, "
                f"its output_tokens() promised {pos.shape[1]}"
            )
        self.token_groups = groups
        return tokens, pos

    def _encode_cameras(
        self, images: list[torch.Tensor]
    ) -> tuple[torch.Tensor, list[tuple[int, int]]]:
        by_size: dict[tuple[int, int], list[int]] = {}
        for i, img in enumerate(images):
            by_size.setdefault(tuple(img.shape[-2:]), []).append(i)
        per_camera: list[torch.Tensor | None] = [None] * len(images)
        grids: list[tuple[int, int]] = [(0, 0)] * len(images)
        for idxs in by_size.values():
            x = images[idxs[0]] if len(idxs) == 1 else torch.cat([images[i] for i in idxs])
            x = (x - self.image_mean) / self.image_std
            fmap = self.camera_proj(self.camera_encoder.backbone.forward_features(x))
            grid = (fmap.shape[-2], fmap.shape[-1])
            chunks = fmap.flatten(2).transpose(1, 2).chunk(len(idxs))
            for i, chunk in zip(idxs, chunks, strict=True):
                per_camera[i], grids[i] = chunk, grid
        return torch.cat(per_camera, dim=1), grids  # type: ignore[arg-type]

    def _encode_tactile(
        self, obs: Mapping[str, torch.Tensor], batch: int
    ) -> tuple[torch.Tensor, tuple[int, int, tuple[int, int] | None]]:
        assert self.tactile_encoder is not None
        spec = self.tactile_encoder.input_spec
        frames = [
            check_images(self._require(obs, key), key, channels=spec.channels, batch=batch)
            for key in (TACTILE_PREFIX + s for s in self.tactile_sensors)
        ]
        hw = tuple(frames[0].shape[-2:])
        for s, f in zip(self.tactile_sensors, frames, strict=True):
            if tuple(f.shape[-2:]) != hw:
                raise ValueError(
                    f"{TACTILE_PREFIX}{s}: all tactile sensors share one encoder and must have the "
                    f"same size; expected {hw}, got {tuple(f.shape[-2:])}"
                )
        x = frames[0] if len(frames) == 1 else torch.cat(frames)
        with torch.no_grad() if self.tactile_frozen else contextlib.nullcontext():
            out = self.tactile_encoder(x)
        n_sensors, (_, n_tok, d) = len(frames), out.shape
        tactile = (
            out.reshape(n_sensors, batch, n_tok, d)
            .transpose(0, 1)
            .reshape(batch, n_sensors * n_tok, d)
        )
        grid = self.tactile_encoder.token_grid(hw)  # type: ignore[arg-type]
        return tactile, (n_tok, self.tactile_encoder.num_prefix_tokens, grid)

    def _layout(
        self,
        camera_grids: list[tuple[int, int]],
        tactile: tuple[int, int, tuple[int, int] | None] | None,
        device: torch.device,
    ) -> tuple[torch.Tensor, dict[str, slice]]:
        key = (tuple(camera_grids), tactile, device)
        cached = self._layout_cache.get(key)
        if cached is not None:
            return cached
        pieces, groups, start = [], {}, 0
        for cam, (h, w) in zip(self.cameras, camera_grids, strict=True):
            pieces.append(sine_2d(h, w, self.dim, device=device))
            groups[f"camera.{cam}"] = slice(start, start + h * w)
            start += h * w
        num_visual = start
        if tactile is not None:
            n_tok, n_prefix, grid = tactile
            if grid is not None and grid[0] * grid[1] + n_prefix == n_tok:
                # Prefix tokens (CLS, registers) carry no position.
                prefix = torch.zeros(n_prefix, self.dim, device=device)
                sensor_pos = torch.cat((prefix, sine_2d(*grid, self.dim, device=device)))
            else:
                sensor_pos = sine_1d(n_tok, self.dim, device=device)
            for s in self.tactile_sensors:
                pieces.append(sensor_pos)
                groups[f"tactile.{s}"] = slice(start, start + n_tok)
                start += n_tok
            assert self.fusion is not None
            expected = self.fusion.output_tokens(num_visual, start - num_visual)
            if expected != start:
                raise RuntimeError(
                    f"fusion {type(self.fusion).__name__} changes the token count "
                    f"({start} -> {expected}); ObservationEncoder needs [visual, tactile] order"
                )
        layout = (torch.cat(pieces)[None], groups)
        self._layout_cache[key] = layout
        return layout


def build(
    encoder: str | None,
    fusion: str = "concat",
    *,
    cameras: Sequence[str] = ("wrist", "side"),
    tactile_sensors: Sequence[str] = ("left", "right"),
    dim: int = 512,
    vision_pretrained: bool = False,
    tactile_pretrained: bool = False,
    tactile_checkpoint: str | None = None,
    encoder_kwargs: Mapping[str, Any] | None = None,
    fusion_kwargs: Mapping[str, Any] | None = None,
    cache_dir: str | None = None,
) -> ObservationEncoder:
    """Build the visuo-tactile observation encoder of the study.

    Args:
        encoder: Tactile encoder name (see :func:`tactile_zoo.list_encoders`), or ``None`` for
            the vision-only baseline.
        fusion: Fusion name (see :func:`tactile_zoo.list_fusions`); ignored without an encoder.
        cameras: Camera names, read from ``observation.images.<name>``.
        tactile_sensors: Tactile sensor names, read from ``observation.tactile.<name>``.
        dim: Output token width (ACT's ``dim_model``).
        vision_pretrained: Initialise the camera ResNet-18 from ImageNet (hub or cache).
        tactile_pretrained: Load the tactile encoder's released weights.
        tactile_checkpoint: Or load the tactile encoder from this local checkpoint.
        encoder_kwargs: Architecture overrides for the tactile encoder.
        fusion_kwargs: Extra arguments for the fusion (``dim``, ``tactile_dim`` and
            ``num_tactile_sensors`` are filled in).
        cache_dir: Hugging Face cache folder for the pretrained weights.

    Returns:
        An :class:`ObservationEncoder`; ``save_pretrained`` / ``from_pretrained`` round-trip it.
    """
    encoder_kwargs = dict(encoder_kwargs or {})
    fusion_kwargs = dict(fusion_kwargs or {})
    tactile_encoder: TactileEncoder | None = None
    fusion_module: Fusion | None = None
    sensors: tuple[str, ...] = ()
    if encoder is not None:
        tactile_encoder = create_encoder(
            encoder,
            pretrained=tactile_pretrained,
            checkpoint=tactile_checkpoint,
            cache_dir=cache_dir,
            **encoder_kwargs,
        )
        sensors = tuple(tactile_sensors)
        dims = dict(
            dim=dim, tactile_dim=tactile_encoder.embed_dim, num_tactile_sensors=len(sensors)
        )
        fusion_module = create_fusion(fusion, **{**dims, **fusion_kwargs})
    module = ObservationEncoder(
        cameras=cameras,
        tactile_sensors=sensors,
        dim=dim,
        tactile_encoder=tactile_encoder,
        fusion=fusion_module,
    )
    if vision_pretrained:
        from .encoders.resnet import RESNET18_WEIGHTS

        module.camera_encoder.load_checkpoint(
            resolve_weight_source(RESNET18_WEIGHTS, cache_dir=cache_dir)
        )
    set_build_config(
        module,
        "observation_encoder",
        encoder or "vision_only",
        {
            "encoder": encoder,
            "fusion": fusion if encoder is not None else None,
            "cameras": list(cameras),
            "tactile_sensors": list(sensors),
            "dim": dim,
            "encoder_kwargs": encoder_kwargs,
            "fusion_kwargs": fusion_kwargs,
        },
    )
    return module


def _from_config(name: str, kwargs: dict[str, Any]) -> ObservationEncoder:
    encoder = kwargs.pop("encoder")
    fusion = kwargs.pop("fusion") or "concat"
    return build(encoder, fusion, **kwargs)


register_factory("observation_encoder", _from_config)
