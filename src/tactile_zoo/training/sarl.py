"""Task ``sarl``: SARL pretraining from scratch, BYOL + SAL + PPDA + RAM on two views of a frame.

Online network: the SARL ResNet-18 (:class:`~tactile_zoo.encoders.sarl.SARLEncoder`), a projector
``512 -> 2048 (BN, ReLU) -> 256`` followed by ``BatchNorm1d(256, affine=False)``, and a
predictor ``256 -> 512 (BN, ReLU) -> 256``. Target network: an exponential moving average
(``mu = 0.996``, parameters only) of the encoder and projector, run in train mode (batch
statistics) without gradients. The loss, with each spatial term averaged over both view orders::

    L = [byol(p1, z2') + byol(p2, z1')] + 0.10 SAL + 0.05 PPDA + 0.02 RAM

SAL uses layers 2-4, PPDA and RAM layer 3 (see :mod:`.sarl_losses`). Views come from
:class:`~.views.TwoViewAugment` applied to background-subtracted frames at the sensor's native
resolution, so each view's crop box refers to the real frame. Optimiser (upstream recipe):
AdamW, lr 1e-3, weight decay 1e-4 on every parameter. :class:`SARLTask` runs it on the
runtime (:mod:`.encoder_task`); the export is the SARL encoder.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from typing import Any, cast

import torch
from torch import nn

from ..encoders.resnet import TimmCNNEncoder
from ..protocols import ColorOrder
from ..registry import create_encoder
from ..transforms import TactilePipeline, for_encoder
from ..validation import check_images
from .encoder_task import EncoderPretrainTask, PretrainObjective, ema_update
from .registry import register_task
from .sarl_losses import (
    PrototypeDistributionLoss,
    RegionAffinityLoss,
    SaliencyAlignmentLoss,
    byol_loss,
)
from .views import TwoViewAugment, ViewAugmentConfig, ViewMeta


@dataclass
class SARLObjectiveConfig:
    """Hyper-parameters of the SARL objective (defaults: the upstream recipe).

    Attributes:
        ema: Momentum ``mu`` of the target network.
        sal_weight: Weight of the saliency alignment loss.
        ppda_weight: Weight of the patch-prototype distribution alignment loss.
        ram_weight: Weight of the region affinity matching loss.
        ppda_prototypes: Number ``K`` of PPDA prototypes.
        ppda_grid: PPDA pooling grid (``grid x grid`` patches).
        ppda_tau: PPDA softmax temperature.
        ram_regions: RAM grid (``S x S`` regions).
        proj_hidden: Projector hidden width.
        proj_dim: Projection (and prediction) size.
        pred_hidden: Predictor hidden width.
        lr: Default AdamW learning rate.
        weight_decay: Default AdamW weight decay.
    """

    ema: float = 0.996
    sal_weight: float = 0.10
    ppda_weight: float = 0.05
    ram_weight: float = 0.02
    ppda_prototypes: int = 32
    ppda_grid: int = 7
    ppda_tau: float = 0.1
    ram_regions: int = 6
    proj_hidden: int = 2048
    proj_dim: int = 256
    pred_hidden: int = 512
    lr: float = 1e-3
    weight_decay: float = 1e-4


def mlp(in_dim: int, hidden: int, out_dim: int, *, bn_last: bool = False) -> nn.Sequential:
    """``Linear -> BatchNorm1d -> ReLU -> Linear`` (+ ``BatchNorm1d(out, affine=False)``)."""
    layers: list[nn.Module] = [
        nn.Linear(in_dim, hidden),
        nn.BatchNorm1d(hidden),
        nn.ReLU(inplace=True),
        nn.Linear(hidden, out_dim),
    ]
    if bn_last:
        layers.append(nn.BatchNorm1d(out_dim, affine=False))
    return nn.Sequential(*layers)


def resnet_pyramid(
    encoder: TimmCNNEncoder, x: torch.Tensor
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Pooled ``h (B, 512)`` and ``[layer2, layer3, layer4]`` maps of a ResNet tactile encoder.

    ``encoder`` is a :class:`~tactile_zoo.encoders.resnet.TimmCNNEncoder` (timm ResNet in
    ``encoder.backbone``); ``x`` is ``(B, 3, H, W)``.
    """
    bb = encoder.backbone
    y = bb.maxpool(bb.act1(bb.bn1(bb.conv1(x))))
    y = bb.layer1(y)
    f2 = bb.layer2(y)
    f3 = bb.layer3(f2)
    f4 = bb.layer4(f3)
    return f4.mean(dim=(2, 3)), [f2, f3, f4]


def _channels(encoder: TimmCNNEncoder, layer: str) -> int:
    for info in encoder.backbone.feature_info:
        if info["module"] == layer:
            return int(info["num_chs"])
    raise ValueError(f"{type(encoder).__name__} has no ResNet stage {layer!r}")


class SARLObjective(PretrainObjective):
    """SARL around ``encoder`` (a ``sarl`` encoder from :func:`tactile_zoo.create_encoder`).

    ``forward(x1, x2, meta1, meta2) -> (loss, parts)`` for views ``(B, 3, S, S)`` normalised
    as the encoder expects and metadata dicts of ``(B,)`` tensors (:class:`ViewMeta` fields);
    ``parts`` holds ``byol``, ``sal``, ``ppda``, ``ram`` (detached scalars).
    """

    encoder: TimmCNNEncoder

    def __init__(
        self,
        encoder: TimmCNNEncoder,
        config: SARLObjectiveConfig | None = None,
        augment: ViewAugmentConfig | None = None,
    ) -> None:
        super().__init__()
        if not hasattr(encoder, "backbone") or not hasattr(encoder.backbone, "layer3"):
            raise TypeError(
                f"SARLObjective needs a ResNet tactile encoder (create_encoder('sarl')), got "
                f"{type(encoder).__name__}"
            )
        self.config = cfg = config or SARLObjectiveConfig()
        spec = encoder.input_spec
        if spec.size[0] != spec.size[1]:
            raise ValueError(f"SARL views are square; the encoder's input size is {spec.size}")
        if augment is None:
            augment = ViewAugmentConfig(
                size=spec.size[0],
                mean=spec.mean if spec.mean is not None else (0.0,) * 3,
                std=spec.std if spec.std is not None else (1.0,) * 3,
            )
        self.augment = TwoViewAugment(augment)
        self.encoder = encoder
        feat_dim = _channels(encoder, "layer4")
        self.projector = mlp(feat_dim, cfg.proj_hidden, cfg.proj_dim, bn_last=True)
        self.predictor = mlp(cfg.proj_dim, cfg.pred_hidden, cfg.proj_dim)
        self.target_encoder = copy.deepcopy(encoder)
        self.target_projector = copy.deepcopy(self.projector)
        for p in (*self.target_encoder.parameters(), *self.target_projector.parameters()):
            p.requires_grad_(False)
        self.sal = SaliencyAlignmentLoss()
        self.ppda = PrototypeDistributionLoss(
            _channels(encoder, "layer3"), cfg.ppda_prototypes, cfg.ppda_grid, cfg.ppda_tau
        )
        self.ram = RegionAffinityLoss(cfg.ram_regions)
        self.default_lr = cfg.lr
        self.default_weight_decay = cfg.weight_decay

    def input_pipeline(
        self, color_order: ColorOrder, frame_hw: tuple[int, int], num_background_frames: int = 50
    ) -> TactilePipeline:
        """Background-subtracted RGB frames in [0, 1] at native size; views are cut from these."""
        spec = replace(
            self.encoder.input_spec,
            size=(frame_hw[0], frame_hw[1]),
            mean=None,
            std=None,
            value_range=(0.0, 1.0),
        )
        return for_encoder(
            spec, color_order=color_order, num_background_frames=num_background_frames
        )

    def prepare(self, x: torch.Tensor, generator: torch.Generator) -> tuple[object, ...]:
        check_images(x, "SARL frames", channels=3)
        x1, x2, m1, m2 = self.augment(x, generator)
        return x1, x2, m1.to_dict(), m2.to_dict()

    def forward(
        self,
        x1: torch.Tensor,
        x2: torch.Tensor,
        meta1: dict[str, torch.Tensor],
        meta2: dict[str, torch.Tensor],
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        m1, m2 = ViewMeta.from_dict(meta1).to(x1.device), ViewMeta.from_dict(meta2).to(x1.device)
        h1, f1 = resnet_pyramid(self.encoder, x1)
        h2, f2 = resnet_pyramid(self.encoder, x2)
        p1 = self.predictor(self.projector(h1))
        p2 = self.predictor(self.projector(h2))
        with torch.no_grad():
            th1, t1 = resnet_pyramid(self.target_encoder, x1)
            th2, t2 = resnet_pyramid(self.target_encoder, x2)
            z1 = self.target_projector(th1)
            z2 = self.target_projector(th2)
        # The losses run in float32 even under autocast (normalisations, KL, small MSEs).
        f1, f2, t1, t2 = ([f.float() for f in fs] for fs in (f1, f2, t1, t2))
        global_loss = byol_loss(p1.float(), z2.float()) + byol_loss(p2.float(), z1.float())
        sal = 0.5 * (self.sal(f1, t2, m1, m2) + self.sal(f2, t1, m2, m1))
        ppda = 0.5 * (self.ppda(f1[1], t2[1]) + self.ppda(f2[1], t1[1]))
        ram = 0.5 * (self.ram(f1[1], t2[1], m1, m2) + self.ram(f2[1], t1[1], m2, m1))
        cfg = self.config
        loss = global_loss + cfg.sal_weight * sal + cfg.ppda_weight * ppda + cfg.ram_weight * ram
        parts = {"byol": global_loss, "sal": sal, "ppda": ppda, "ram": ram}
        return loss, {k: v.detach() for k, v in parts.items()}

    def update_target(self) -> None:
        """One EMA step of the target encoder and projector towards the online ones."""
        ema_update(
            [(self.encoder, self.target_encoder), (self.projector, self.target_projector)],
            self.config.ema,
        )


@register_task("sarl")
class SARLTask(EncoderPretrainTask):
    """Task ``sarl``: SARL from scratch (or continued from ``init``, a SARL checkpoint)."""

    encoders = ("sarl",)
    objective_config_class = SARLObjectiveConfig
    objective: SARLObjective

    def build_objective(self) -> SARLObjective:
        c = self.config
        encoder = create_encoder(self.encoder_name, checkpoint=c.init, **c.encoder_kwargs)
        # A ``sarl`` encoder is a TimmCNNEncoder; SARLObjective refuses anything else.
        return SARLObjective(cast(TimmCNNEncoder, encoder), self.objective_config())

    def param_groups(self) -> list[dict[str, Any]]:
        # Upstream decays every trainable tensor (encoder, heads, prototypes) alike.
        lr, weight_decay = self._lr_wd()
        params = [p for p in self.objective.parameters() if p.requires_grad]
        return [{"params": params, "lr": lr, "weight_decay": weight_decay}]

    def after_step(self, step: int) -> None:
        self.objective.update_target()


__all__ = ["SARLObjective", "SARLObjectiveConfig", "SARLTask", "mlp", "resnet_pyramid"]
