"""SARL tactile encoder: a ResNet-18 pretrained from scratch with spatially aware self-supervision.

SARL (Khurana et al., 2025) trains a torchvision ResNet-18 with BYOL plus three spatial losses
(saliency alignment, patch-prototype distribution alignment, region affinity matching); the
objective is the ``sarl`` training task (:mod:`tactile_zoo.training.sarl`). Here is the encoder
those losses train and the policy consumes: timm ``resnet18`` (same key names as torchvision without ``fc``) with real,
trainable BatchNorm, inputs at 224 x 224 normalised with mean = std = 0.5 (values in
``[-1, 1]``), tokens = the layer4 map flattened, ``(B, 7 * 7, 512)`` at 224.

There are no released weights: pretrain it (``tactile-zoo train`` with ``task: sarl``) and pass the
result as ``checkpoint=``. Upstream's Lightning checkpoint layout is accepted too: ``online_encoder.*`` is
the encoder; the target network, BYOL heads and PPDA prototypes are dropped by name.
"""

from __future__ import annotations

from dataclasses import replace

from ..hub import StateDict
from ..registry import register_encoder
from .resnet import TimmCNNConfig, TimmCNNEncoder

SARL_MEAN = (0.5, 0.5, 0.5)
SARL_STD = (0.5, 0.5, 0.5)

#: Prefix of the encoder being trained in upstream SARL checkpoints.
ONLINE_PREFIX = "online_encoder."
#: Training-only modules of an upstream SARL checkpoint, dropped by name: the EMA target
#: network and projector, the online BYOL projector/predictor, and the PPDA prototypes.
DROPPED_PREFIXES = ("target_encoder.", "target_projector.", "online_head.", "ppda.")

SARL_DEFAULTS = TimmCNNConfig(
    arch="resnet18",
    img_size=(224, 224),
    in_chans=3,
    mean=SARL_MEAN,
    std=SARL_STD,
    freeze_bn=False,
    frozen_in_policy=True,
    needs_background=True,
)


class SARLEncoder(TimmCNNEncoder):
    """ResNet-18 trained by SARL; ``forward(x: (B, 3, H, W)) -> (B, ceil(H/32) * ceil(W/32), 512)``.

    Same module and tokens as :class:`~tactile_zoo.encoders.resnet.TimmCNNEncoder`; only the
    defaults (trainable BatchNorm, 0.5/0.5 normalisation, frozen in the policy) and the checkpoint
    mapping differ.
    """

    def checkpoint_filter(self, state_dict: StateDict) -> StateDict:
        """Map an upstream SARL state dict onto ``backbone.*``.

        With ``online_encoder.*`` keys present (upstream's Lightning checkpoint), those are the
        encoder: the prefix is replaced by ``backbone.``, and the training-only prefixes in
        :data:`DROPPED_PREFIXES` are dropped by name; any other key stays and fails strict loading.
        Without them, the state dict is read as a plain timm/torchvision ResNet (bare keys).
        """
        if not any(k.startswith(ONLINE_PREFIX) for k in state_dict):
            return super().checkpoint_filter(state_dict)
        out: StateDict = {}
        for key, value in state_dict.items():
            if key.startswith(DROPPED_PREFIXES):
                continue
            if key.startswith(ONLINE_PREFIX):
                key = "backbone." + key.removeprefix(ONLINE_PREFIX)
            out[key] = value
        return out


SARL_WEIGHTS_HINT = (
    "SARL publishes no weights; pretrain it on your tactile frames ('tactile-zoo train CONFIG' "
    "with 'task: sarl') and pass checkpoint=<run>/export (or an upstream SARL .ckpt)."
)


@register_encoder(
    "sarl",
    licence="none published (upstream code has no licence file)",
    no_weights_hint=SARL_WEIGHTS_HINT,
)
def sarl(**overrides: object) -> SARLEncoder:
    """SARL ResNet-18 (BYOL + SAL/PPDA/RAM, pretrain it yourself); 512-d layer4 tokens."""
    return SARLEncoder(replace(SARL_DEFAULTS, **overrides))  # type: ignore[arg-type]
