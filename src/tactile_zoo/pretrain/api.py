"""``tactile_zoo.pretrain(encoder_name, dataset, out_dir, ...)``: one entry point for all encoders."""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..registry import create_encoder
from .frames import EpisodeLike, TactileFrames
from .runner import AmpMode, PretrainConfig, PretrainObjective, PretrainResult, run_pretraining

logger = logging.getLogger(__name__)


def _build_sarl(
    name: str,
    encoder_kwargs: dict[str, Any],
    init: str | Path | None,
    objective_kwargs: dict[str, Any],
) -> PretrainObjective:
    from .sarl import SARLObjective, SARLObjectiveConfig

    encoder = create_encoder(name, checkpoint=init, **encoder_kwargs)
    return SARLObjective(encoder, SARLObjectiveConfig(**objective_kwargs))


def _build_unit(
    name: str,
    encoder_kwargs: dict[str, Any],
    init: str | Path | None,
    objective_kwargs: dict[str, Any],
) -> PretrainObjective:
    from .vqgan import UniTObjective, UniTObjectiveConfig

    encoder = create_encoder(name, **encoder_kwargs)
    objective = UniTObjective(encoder, UniTObjectiveConfig(**objective_kwargs))
    if init is not None:
        objective.load_vqgan_checkpoint(init)
    else:
        logger.warning(
            "UniT adaptation without init=<released VQGAN .ckpt>: the autoencoder starts from "
            "random weights (training from scratch, not fine-tuning)"
        )
    return objective


def _build_sparsh(
    name: str,
    encoder_kwargs: dict[str, Any],
    init: str | Path | None,
    objective_kwargs: dict[str, Any],
) -> PretrainObjective:
    from .dino import DINOObjective, DINOObjectiveConfig

    pretrained = bool(encoder_kwargs.pop("pretrained", init is None))
    encoder = create_encoder(
        name, pretrained=pretrained and init is None, checkpoint=init, **encoder_kwargs
    )
    return DINOObjective(encoder, DINOObjectiveConfig(**objective_kwargs))


Builder = Callable[[str, dict[str, Any], "str | Path | None", dict[str, Any]], PretrainObjective]

#: Encoder registry name -> builder of its pretraining objective.
OBJECTIVES: dict[str, Builder] = {
    "sarl": _build_sarl,
    "unit": _build_unit,
    "sparsh": _build_sparsh,
    "sparsh_small": _build_sparsh,
    "sparsh_base": _build_sparsh,
}


def build_objective(
    encoder_name: str,
    *,
    encoder_kwargs: Mapping[str, Any] | None = None,
    init: str | Path | None = None,
    objective_kwargs: Mapping[str, Any] | None = None,
) -> PretrainObjective:
    """The pretraining objective of ``encoder_name`` around a freshly built (or loaded) encoder.

    Args:
        encoder_name: ``"sarl"`` (from scratch), ``"unit"`` (VQGAN fine-tuning) or ``"sparsh"``
            / ``"sparsh_small"`` / ``"sparsh_base"`` (DINO continuation).
        encoder_kwargs: Architecture overrides passed to ``create_encoder``; for Sparsh,
            ``pretrained=False`` starts from random weights instead of the released ones.
        init: Weights to start from: UniT's released VQGAN ``.ckpt`` (encoder + decoder +
            codebook); a Sparsh checkpoint (instead of the hub weights); a SARL checkpoint to
            continue from.
        objective_kwargs: Fields of the objective's config dataclass.
    """
    if encoder_name not in OBJECTIVES:
        raise KeyError(
            f"no pretraining objective for encoder {encoder_name!r}; available: {sorted(OBJECTIVES)}"
        )
    return OBJECTIVES[encoder_name](
        encoder_name, dict(encoder_kwargs or {}), init, dict(objective_kwargs or {})
    )


def pretrain(
    encoder_name: str,
    dataset: EpisodeLike | Sequence[EpisodeLike] | TactileFrames,
    out_dir: str | Path,
    *,
    steps: int = 1000,
    batch_size: int = 64,
    lr: float | None = None,
    closed_fraction: float = 0.95,
    encoder_kwargs: Mapping[str, Any] | None = None,
    objective_kwargs: Mapping[str, Any] | None = None,
    init: str | Path | None = None,
    sensors: Sequence[str] | None = None,
    amp: AmpMode = "auto",
    seed: int = 0,
    resume: bool = True,
    **loop_kwargs: Any,
) -> PretrainResult:
    """Pretrain or adapt a tactile encoder on the tactile frames of one's demonstrations.

    Frames are drawn by a :class:`~tactile_zoo.data.GripperGatedSampler` (``closed_fraction``
    of them from closed-gripper periods), every tactile sensor of an episode is used (the two
    DIGITs are pooled), and each is preprocessed as the encoder's ``input_spec`` requires
    (background = mean of the stream's first 50 frames). The trained encoder is written to
    ``out_dir`` with ``save_pretrained``, so ``create_encoder(encoder_name,
    checkpoint=out_dir, **encoder_kwargs)`` (or ``tactile_zoo.from_pretrained(out_dir)``)
    loads it; an interrupted run resumes from ``out_dir/train_state/last.pt``.

    Args:
        encoder_name: See :func:`build_objective`.
        dataset: A folder of HDF5 episodes, episode files / :class:`~tactile_zoo.data.Episode`
            objects, or a ready :class:`TactileFrames`.
        out_dir: Output folder.
        steps: Optimiser steps.
        batch_size: ``(episode, frame)`` pairs per step over all processes.
        lr: Learning rate (default: the objective's recipe).
        closed_fraction: Fraction of samples from closed-gripper frames.
        encoder_kwargs: Architecture overrides of the encoder.
        objective_kwargs: Objective hyper-parameters (its config dataclass fields).
        init: Starting weights (see :func:`build_objective`).
        sensors: Tactile sensor names to use (default: all).
        amp: Mixed precision mode (see :class:`PretrainConfig`).
        seed: Seed of sampling, augmentation and initialisation.
        resume: Continue from ``out_dir/train_state/last.pt`` when present.
        **loop_kwargs: Further :class:`PretrainConfig` fields (``grad_accum``, ``checkpoint_every``,
            ``log_every``, ``grad_clip``, ``weight_decay``, ``samples_per_epoch``, ``device``...).
    """
    import torch

    config = PretrainConfig(
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        closed_fraction=closed_fraction,
        amp=amp,
        seed=seed,
        **loop_kwargs,
    )
    torch.manual_seed(seed)
    objective = build_objective(
        encoder_name, encoder_kwargs=encoder_kwargs, init=init, objective_kwargs=objective_kwargs
    )
    frames = (
        dataset if isinstance(dataset, TactileFrames) else TactileFrames(dataset, sensors=sensors)
    )
    try:
        return run_pretraining(objective, frames, out_dir, config, resume=resume)
    finally:
        if frames is not dataset:
            frames.close()


__all__ = ["OBJECTIVES", "build_objective", "pretrain"]
