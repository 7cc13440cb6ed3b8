"""The task contract: what a training job supplies to the one runtime (:func:`..runtime.fit`).

In the spirit of timm's ``TrainingTask``, a task is an ``nn.Module`` that owns the trained
model(s) and returns its loss; the runtime owns everything else (processes, devices, precision,
accumulation, clipping, logging, checkpoints, resume). The runtime calls, in order::

    task.setup(ctx)                          build models and data (seeded, on ctx.device)
    task.param_groups()                      optimiser groups (AdamW)
    task.load_training_state(state)          on resume
    for each step:
        task.begin_step(step)
        for each micro-batch:                indices from task.step_sampler() via the shard rule
            batch = task.preprocess(collated, generator)    seeded by (seed, step, shard)
            loss, logs = task(batch)         through DDP when distributed
        task.end_step(); optimiser step; task.after_step(step + 1)
        task.validate() every val_every steps, if the task validates
    task.export(dir)                         at every checkpoint (model/) and at the end
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import nn
from torch.utils.data import Dataset

from ..data.samplers import StepSampler
from .distributed import DistContext


def episode_sources(
    task: str, data: str | Sequence[str] | None, episodes: Sequence[Any] | None
) -> list[Any]:
    """What a task trains on: in-memory ``episodes`` if given, else the episode files of the
    ``data`` folder(s)."""
    from ..data.hdf5 import list_episodes

    if episodes is not None:
        return list(episodes)
    if data is None:
        raise ValueError(f"{task}: set data to episode folder(s) or pass episodes=...")
    roots = [data] if isinstance(data, str) else list(data)
    paths = [p for root in roots for p in list_episodes(root)]
    if not paths:
        raise ValueError(f"{task}: no episode files (*.hdf5) in {roots}")
    return paths


def weight_decay_groups(
    module: nn.Module, weight_decay: float, **extra: Any
) -> list[dict[str, Any]]:
    """AdamW groups of ``module``'s trainable parameters: ``weight_decay`` on matrices and
    kernels, none on biases, norms and scalars; ``extra`` (e.g. ``lr``) goes into both."""
    params = [p for p in module.parameters() if p.requires_grad]
    return [
        {"params": [p for p in params if p.dim() >= 2], "weight_decay": weight_decay, **extra},
        {"params": [p for p in params if p.dim() < 2], "weight_decay": 0.0, **extra},
    ]


class TrainingTask(nn.Module, ABC):
    """Base class of a training task; subclasses set :attr:`config_class` and are registered
    with :func:`~.registry.register_task`, which sets :attr:`name`.

    The hooks below are the only layer of them: a task implements what it needs itself, and the
    models it trains stay plain modules (tests/training/test_hooks.py).

    Attributes:
        name: The task's name in config files (``task: act``).
        config_class: The task's config dataclass.
        resumable_fields: Task config fields that may change on resume (besides the runtime's).
        default_batch_size: Global batch used when ``RunConfig.batch_size`` is ``None``.
        default_grad_clip: Gradient-norm clip used when ``RunConfig.grad_clip`` is ``None``.
        find_unused_parameters: Passed to ``DistributedDataParallel``.
    """

    name: ClassVar[str]
    config_class: ClassVar[type[Any]]
    #: An instance of ``config_class`` (subclasses annotate it with that class).
    config: Any
    resumable_fields: ClassVar[tuple[str, ...]] = ()
    default_batch_size: ClassVar[int] = 8
    find_unused_parameters: bool = False

    def __init__(self, config: Any) -> None:
        super().__init__()
        if not isinstance(config, self.config_class):
            raise TypeError(
                f"{type(self).__name__} expects a {self.config_class.__name__}, got "
                f"{type(config).__name__}"
            )
        self.config = config
        self.ctx: DistContext | None = None
        self.batch_size = 0
        self.seed = 0

    @property
    def default_grad_clip(self) -> float | None:
        return None

    # ------------------------------------------------------------------ to implement

    def setup(self, ctx: DistContext, *, batch_size: int, seed: int) -> None:
        """Build the models and the dataset; called once, after seeding, before ``.to(device)``."""
        self.ctx, self.batch_size, self.seed = ctx, batch_size, seed

    @abstractmethod
    def dataset(self) -> Dataset[Any]:
        """The dataset the step sampler's indices address (items are collated per micro-batch)."""

    @abstractmethod
    def step_sampler(self) -> StepSampler:
        """The global batch of every step (see :mod:`tactile_zoo.data.samplers`)."""

    @abstractmethod
    def forward(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``(scalar loss, {name: scalar tensor})`` of one micro-batch already on the device."""

    @abstractmethod
    def export(self, directory: Path) -> None:
        """Write the task's artefact (a policy, an encoder, ...) into ``directory``."""

    # ------------------------------------------------------------------ optional hooks

    def param_groups(self) -> list[dict[str, Any]]:
        """AdamW groups (:func:`weight_decay_groups` with AdamW's default decay)."""
        return weight_decay_groups(self, 0.01)

    def optimizer_defaults(self) -> dict[str, Any]:
        """Keyword arguments of ``torch.optim.AdamW`` (``lr``, ``weight_decay``, ``betas``)."""
        return {}

    def preprocess(self, batch: Any, generator: torch.Generator) -> Any:
        """Random augmentation of a collated micro-batch on the CPU (seeded per shard)."""
        return batch

    def begin_step(self, step: int) -> None:
        """Before the micro-batches of step ``step`` (0-based): schedules go here."""

    def end_step(self) -> None:
        """After the micro-batches' backward passes, before the optimiser update."""

    def after_step(self, step: int) -> None:
        """After the optimiser update; ``step`` is the number of completed steps (EMA, clamps)."""

    def validate(self) -> dict[str, float] | None:
        """Validation metrics (the same on every rank), or ``None`` for tasks that do not."""
        return None

    def training_state(self) -> dict[str, Any]:
        """What a resume needs beyond the optimiser: by default the task's whole state dict."""
        return {"state_dict": self.state_dict()}

    def load_training_state(self, state: Mapping[str, Any], model_dir: Path) -> None:
        """Restore :meth:`training_state`; ``model_dir`` is the checkpoint's ``model/`` folder."""
        from ..hub import load_state_dict_strict

        load_state_dict_strict(self, dict(state["state_dict"]), source=str(model_dir.parent))

    def describe(self) -> str:
        """One line for the run's start log."""
        return self.name

    def close(self) -> None:
        """Release file handles (called by the runtime when the run ends)."""
