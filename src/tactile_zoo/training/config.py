"""Run settings shared by every task, the split of a training config, and the resume check.

A training config file (``.yaml``/``.yml``/``.json``) is one flat mapping: ``task`` names the
task, the :class:`RunConfig` fields set the runtime and the task's config fields set the task::

    task: act
    output_dir: runs/act_sparsh
    steps: 20000
    batch_size: 8
    dataset: data/episodes       # ACT task fields from here on
    encoder: sparsh
    policy: {chunk_size: 120}

``tactile-zoo train CONFIG --set steps=100 --set policy.chunk_size=60`` overrides dotted keys
(values parsed as YAML scalars). Every value is checked against its field before anything runs
(:mod:`tactile_zoo.config_files`): unknown keys name the closest known one, types are coerced
only where nothing is lost.

Relative paths in a config file (the keys in
:data:`~tactile_zoo.config_files.PATH_FIELDS`: ``dataset``, ``data``, ``output_dir``,
``tactile_checkpoint``, ...) are relative to the file's folder, so a config works from any
working directory (:func:`~tactile_zoo.config_files.resolve_config_paths`); ``--set`` values,
typed on the command line, stay relative to the working directory.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

from ..config_files import ConfigError, field_names, output_path, parse_config
from ..validation import unknown_field_error

AmpMode = Literal["auto", "off", "bf16", "fp16"]
LrSchedule = Literal["constant", "cosine"]
ConfigT = TypeVar("ConfigT")


@dataclass
class RunConfig:
    """Settings of the training runtime, the same for every task.

    Attributes:
        output_dir: The run folder: checkpoints, ``metrics.jsonl``, ``train_config.json`` and the
            final ``export/``. Running again into the same folder resumes.
        steps: Total optimiser steps (a resumed run continues up to this number).
        batch_size: Global batch over all processes and micro-batches; must be divisible by
            ``world_size * grad_accum``. ``None``: the task's default (ACT 8, CLIP-R 256, CLIP-T
            32, encoder pretraining 64).
        grad_accum: Micro-batches per process and step (gradients are averaged over them).
        seed: Seeds initialisation, batch order and every random augmentation.
        device: ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        amp: Mixed precision (the training precision): ``"auto"`` (bf16 autocast on CUDA devices
            and CPUs with native bf16, AVX512-BF16 or AMX; fp16 with a gradient scaler on older
            GPUs; fp32 elsewhere), ``"bf16"`` (refused on a device without native bf16),
            ``"fp16"`` (CUDA only) or ``"off"`` (fp32). Weights, gradients and the optimiser
            stay fp32 in every mode.
        channels_last: Store the task's 4-D weights channels-last, so convolutions run in
            oneDNN's / cuDNN's fast layout (the same arithmetic; about 10% of an fp32 ACT step on
            the CPU, more under bf16). Checkpoints hold the same values either way.
        fold_frozen_bn: Fold every frozen BatchNorm into the convolution before it for the
            duration of training (``W * s`` computed per step: two passes over each activation
            fewer forward, one backward; parameters, buffers and checkpoints unchanged; the
            same gradients up to float rounding). Each layer shape is probed on the machine
            first; a layer whose fold the probe finds wrong keeps its BatchNorm.
        compile: Run the task's forward through ``torch.compile`` (opt-in: the first steps pay
            the compilation, minutes on a small CPU; needs a C++ compiler on the CPU).
        grad_clip: Maximum global gradient norm; ``None`` uses the task's default (ACT: its
            ``grad_clip_norm``), ``0`` disables clipping.
        log_every: Steps between log lines (and ``metrics.jsonl`` flushes).
        checkpoint_every: Steps between checkpoints (always one at the end); 0 = only the final
            export is written and the run cannot be resumed.
        keep_checkpoints: Newest checkpoints kept on disk.
        val_every: Steps between validations of tasks that validate (always one at the end);
            0 = only at the end.
        num_workers: DataLoader worker processes per rank.
        resume: ``True`` continues from the run folder's latest checkpoint when there is one;
            ``False`` refuses a folder that has checkpoints; a path resumes from that checkpoint.
        loggers: Extra metric sinks besides ``metrics.jsonl`` and ``logging``: ``"tensorboard"``
            (extra ``tactile-zoo[tensorboard]``) and/or ``"wandb"`` (extra ``tactile-zoo[wandb]``).
        wandb_project: Weights & Biases project name (with ``"wandb"`` in ``loggers``).
        lr_schedule: ``"constant"`` (every group at its learning rate throughout) or
            ``"cosine"`` (each group's rate falls along a half cosine from its own value at the
            end of warm-up to ``min_lr_ratio`` times it at ``steps``). A function of the step
            alone, so a resumed run continues the same curve (one resumed with more ``steps``
            stretches the rest of it).
        warmup_steps: Steps of linear warm-up from 0 to each group's rate (any schedule).
        min_lr_ratio: Final rate of the cosine schedule, as a fraction of each group's rate.
    """

    output_dir: str = field(metadata=output_path("dir"))
    steps: int = 1000
    batch_size: int | None = None
    grad_accum: int = 1
    seed: int = 0
    device: str = "auto"
    amp: AmpMode = "auto"
    channels_last: bool = True
    fold_frozen_bn: bool = True
    compile: bool = False
    grad_clip: float | None = None
    log_every: int = 10
    checkpoint_every: int = 1000
    keep_checkpoints: int = 2
    val_every: int = 0
    num_workers: int = 0
    resume: bool | str = True
    loggers: list[str] = field(default_factory=list)
    wandb_project: str | None = None
    lr_schedule: LrSchedule = "constant"
    warmup_steps: int = 0
    min_lr_ratio: float = 0.0

    #: Fields that may differ between a run and its resumption (they do not change the result).
    RESUMABLE = (
        "output_dir",
        "steps",
        "log_every",
        "checkpoint_every",
        "keep_checkpoints",
        "val_every",
        "num_workers",
        "resume",
        "device",
        "channels_last",
        "fold_frozen_bn",
        "compile",
        "loggers",
        "wandb_project",
    )

    def lr_factor(self, step: int) -> float:
        """Each parameter group's rate at optimiser step ``step`` (0-based), as a fraction of
        its configured rate (:attr:`lr_schedule`, :attr:`warmup_steps`)."""
        if step < self.warmup_steps:
            return (step + 1) / self.warmup_steps
        if self.lr_schedule == "constant":
            return 1.0
        span = max(1, self.steps - self.warmup_steps)
        progress = min(1.0, (step - self.warmup_steps) / span)
        return self.min_lr_ratio + (1 - self.min_lr_ratio) * 0.5 * (
            1 + math.cos(math.pi * progress)
        )

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "grad_accum", "log_every", "keep_checkpoints"):
            value = getattr(self, name)
            if name == "batch_size" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"RunConfig.{name} must be a positive int, got {value!r}")
        for name in ("checkpoint_every", "val_every", "num_workers", "warmup_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"RunConfig.{name} must be an int >= 0, got {value!r}")
        if self.amp not in ("auto", "off", "bf16", "fp16"):
            raise ValueError(f"RunConfig.amp must be auto, off, bf16 or fp16, got {self.amp!r}")
        for name in ("channels_last", "fold_frozen_bn", "compile"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"RunConfig.{name} must be true or false, got {getattr(self, name)!r}"
                )
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(
                f"RunConfig.lr_schedule must be constant or cosine, got {self.lr_schedule!r}"
            )
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValueError(f"RunConfig.min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")
        if self.grad_clip is not None and self.grad_clip < 0:
            raise ValueError(f"RunConfig.grad_clip must be >= 0 or None, got {self.grad_clip}")
        unknown = sorted(set(self.loggers) - {"tensorboard", "wandb"})
        if unknown:
            raise ValueError(f"RunConfig.loggers: unknown {unknown}; known: tensorboard, wandb")


def split_config(
    values: Mapping[str, Any], task_config_cls: type[ConfigT]
) -> tuple[RunConfig, ConfigT]:
    """A flat config mapping (without ``task``) -> ``(RunConfig, task config)``, both built by
    :func:`~tactile_zoo.config_files.parse_config` (every value checked against its field).

    Raises:
        ConfigError: an unknown key (with the closest known one), a missing required one, a
            value of the wrong type or out of range, an ``output_dir`` that is a file.
    """
    run_fields, task_fields = set(field_names(RunConfig)), set(field_names(task_config_cls))
    clash = run_fields & task_fields
    if clash:  # a programming error in a task config, caught by the tests
        raise TypeError(f"{task_config_cls.__name__} redefines runtime fields {sorted(clash)}")
    unknown = set(values) - run_fields - task_fields
    moved: Mapping[str, str] = getattr(task_config_cls, "moved_fields", {})
    for key in sorted(unknown & set(moved)):
        new = moved[key]
        raise ConfigError(
            f"{key}: {task_config_cls.__name__} has no top-level {key!r} any more: it is "
            f"{new!r} now (write it under '{new.split('.')[0]}:')",
            field=key,
        )
    if unknown:
        err = unknown_field_error(
            f"training config ({task_config_cls.__name__} + RunConfig)",
            unknown,
            run_fields | task_fields,
        )
        raise ConfigError(str(err), field=sorted(unknown)[0])
    run = parse_config(RunConfig, {k: v for k, v in values.items() if k in run_fields})
    task = parse_config(task_config_cls, {k: v for k, v in values.items() if k in task_fields})
    return run, task


def check_component(
    kind: Literal["encoder", "fusion"], name: str, kwargs: Mapping[str, Any], where: str
) -> None:
    """Refuse an unknown component ``name`` (field ``where``) or a misspelt key of its
    ``kwargs`` (field ``<where>_kwargs``) when the config is built, not when the model is.

    Keys are checked against the builder's arguments (when the registry can tell them) and the
    options of ``create_encoder`` / ``create_fusion``; their values are the builder's to check.
    """
    import inspect

    from .. import registry

    table = registry.ENCODERS if kind == "encoder" else registry.FUSIONS
    try:
        entry = table.get(name)
    except KeyError as err:
        raise ConfigError(f"{where}: {err.args[0] if err.args else err}", field=where) from None
    known = entry.arguments()
    if known is None:
        return
    # create_encoder's own options; create_fusion takes only ``checkpoint`` beside the builder's.
    options = (
        [
            p.name
            for p in inspect.signature(registry.create_encoder).parameters.values()
            if p.kind is p.KEYWORD_ONLY
        ]
        if kind == "encoder"
        else ["checkpoint"]
    )
    allowed = set(known) | set(options)
    unknown = set(kwargs) - allowed
    if unknown:
        field_name = f"{where}_kwargs"
        message = unknown_field_error(
            f"{field_name} ({kind} {name!r})", unknown, allowed, prefix=f"{field_name}."
        )
        raise ConfigError(str(message), field=f"{field_name}.{sorted(unknown)[0]}")


# --------------------------------------------------------------------------- resume check


def check_same_settings(
    saved: Mapping[str, Any], current: Mapping[str, Any], allowed: Iterable[str], where: str
) -> None:
    """Refuse a resume whose settings differ from the checkpointed run's outside ``allowed``.

    Both mappings are ``{"task": name, "run": {...}, "config": {...}}`` of plain data.

    Raises:
        ValueError: naming every differing field with its checkpointed and current value.
    """
    allowed = set(allowed)
    changed = []
    if saved.get("task") != current.get("task"):
        changed.append(f"task: {saved.get('task')!r} -> {current.get('task')!r}")
    for section in ("run", "config"):
        old, new = saved.get(section, {}), current.get(section, {})
        for key in sorted(set(old) | set(new)):
            if key not in allowed and old.get(key) != new.get(key):
                changed.append(f"{key}: {old.get(key)!r} -> {new.get(key)!r}")
    if changed:
        raise ValueError(
            f"cannot resume from {where}: these settings differ from the checkpointed run and "
            f"would change the result: {'; '.join(changed)}. Settings that may change on "
            f"resume: {', '.join(sorted(allowed))}. Use a new output_dir to start a new run."
        )
