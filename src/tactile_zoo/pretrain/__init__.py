"""Tactile-encoder pretraining and adaptation on one's own demonstrations.

- SARL from scratch (:mod:`.sarl`: BYOL + SAL + PPDA + RAM on two views with recorded geometry),
- UniT: VQGAN fine-tuning (:mod:`.vqgan`: reconstruction + codebook + commitment),
- Sparsh: DINO continuation (:mod:`.dino`: register token as CLS, token-block multi-crop),

all driven by one loop (:mod:`.runner`: gripper-gated sampling, mixed precision, DDP,
checkpoints and exact resume) behind :func:`pretrain`.

The package itself is callable, ``tactile_zoo.pretrain(encoder_name, dataset, out_dir, ...)``
being :func:`pretrain`, so the entry point and the namespace share one name.
"""

import sys
import types
from typing import Any

from .api import OBJECTIVES, build_objective, pretrain
from .dino import DINOHead, DINOObjective, DINOObjectiveConfig
from .frames import TactileFrames
from .runner import PretrainConfig, PretrainObjective, PretrainResult, run_pretraining
from .sarl import SARLObjective, SARLObjectiveConfig
from .sarl_losses import (
    PrototypeDistributionLoss,
    RegionAffinityLoss,
    SaliencyAlignmentLoss,
    byol_loss,
)
from .views import (
    TwoViewAugment,
    ViewAugmentConfig,
    ViewMeta,
    correspondence_grid,
    region_correspondence,
)
from .vqgan import UniTObjective, UniTObjectiveConfig, VQGANDecoder

__all__ = [
    "OBJECTIVES",
    "DINOHead",
    "DINOObjective",
    "DINOObjectiveConfig",
    "PretrainConfig",
    "PretrainObjective",
    "PretrainResult",
    "PrototypeDistributionLoss",
    "RegionAffinityLoss",
    "SARLObjective",
    "SARLObjectiveConfig",
    "SaliencyAlignmentLoss",
    "TactileFrames",
    "TwoViewAugment",
    "UniTObjective",
    "UniTObjectiveConfig",
    "VQGANDecoder",
    "ViewAugmentConfig",
    "ViewMeta",
    "build_objective",
    "byol_loss",
    "correspondence_grid",
    "pretrain",
    "region_correspondence",
    "run_pretraining",
]


class _CallablePackage(types.ModuleType):
    """Module type of this package: calling it calls :func:`pretrain`."""

    def __call__(self, *args: Any, **kwargs: Any) -> PretrainResult:
        return pretrain(*args, **kwargs)


sys.modules[__name__].__class__ = _CallablePackage
