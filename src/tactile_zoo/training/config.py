"""Run settings shared by every task, config files with ``--set`` overrides, and the resume check.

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
(values parsed as YAML scalars). Unknown keys raise an error that names the closest known one.

Relative paths in a config file (the keys in :data:`PATH_FIELDS`: ``dataset``, ``data``,
``output_dir``, ``tactile_checkpoint``, ...) are relative to the file's folder, so a config
works from any working directory (:func:`resolve_config_paths`); ``--set`` values, typed on
the command line, stay relative to the working directory.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

# Re-exported: the did-you-mean error lives in core so the registry can raise it too.
from ..validation import unknown_field_error

AmpMode = Literal["auto", "off", "bf16", "fp16"]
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
    """

    output_dir: str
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

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "grad_accum", "log_every", "keep_checkpoints"):
            value = getattr(self, name)
            if name == "batch_size" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"RunConfig.{name} must be a positive int, got {value!r}")
        for name in ("checkpoint_every", "val_every", "num_workers"):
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
        if self.grad_clip is not None and self.grad_clip < 0:
            raise ValueError(f"RunConfig.grad_clip must be >= 0 or None, got {self.grad_clip}")
        unknown = sorted(set(self.loggers) - {"tensorboard", "wandb"})
        if unknown:
            raise ValueError(f"RunConfig.loggers: unknown {unknown}; known: tensorboard, wandb")


# --------------------------------------------------------------------------- files and overrides


def read_mapping_file(path: str | Path, what: str = "training config") -> dict[str, Any]:
    """Parse ``path`` (``.yaml``, ``.yml`` or ``.json``) and return its top-level mapping."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        import yaml

        values = yaml.safe_load(text)
    elif path.suffix == ".json":
        values = json.loads(text)
    else:
        raise ValueError(f"{what} must be a .yaml, .yml or .json file, got {path.name}")
    if not isinstance(values, Mapping):
        raise ValueError(f"{path}: expected a mapping of {what} keys, got {type(values).__name__}")
    return dict(values)


#: Config keys that hold local paths (dotted: inside a mapping), resolved by
#: :func:`resolve_config_paths`; ``resume`` only when it is a path rather than true/false.
PATH_FIELDS = (
    "dataset",
    "data",
    "output_dir",
    "tactile_checkpoint",
    "vision_checkpoint",
    "init",
    "cache_dir",
    "resume",
    "fusion_kwargs.checkpoint",
)


def _against(value: Any, base: Path) -> Any:
    if isinstance(value, list | tuple):
        return [_against(v, base) for v in value]
    if not isinstance(value, str) or not value:  # None, true/false (resume), numbers
        return value
    path = Path(value).expanduser()
    return str(path if path.is_absolute() else base / path)


def resolve_config_paths(values: Mapping[str, Any], config_file: str | Path) -> dict[str, Any]:
    """``values`` read from ``config_file`` with its relative :data:`PATH_FIELDS` joined onto
    the file's folder (``~`` expanded; absolute paths unchanged).

    The folder is taken as written (``run.yaml`` -> ``.``, so ``data/x`` stays ``data/x``):
    a config in the working directory reads exactly as before.
    """
    base = Path(config_file).parent
    out = json.loads(json.dumps(values))  # a deep copy of plain data
    for key in PATH_FIELDS:
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and leaf in node:
            node[leaf] = _against(node[leaf], base)
    return out


def apply_overrides(values: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """``values`` with each ``"dotted.key=value"`` of ``overrides`` set (value parsed as YAML)."""
    import yaml

    out = json.loads(json.dumps(values))  # a deep copy of plain data
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects key=value, got {item!r}")
        parts = key.strip().split(".")
        node = out
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ValueError(f"--set {key}: {part!r} is not a mapping (it is {child!r})")
            node = child
        node[parts[-1]] = yaml.safe_load(text)
    return out


def field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def build_config(cls: type[ConfigT], values: Mapping[str, Any]) -> ConfigT:
    """``cls(**values)`` after refusing unknown keys with a did-you-mean message."""
    unknown = set(values) - set(field_names(cls))
    if unknown:
        raise unknown_field_error(cls.__name__, unknown, field_names(cls))
    return cls(**dict(values))


def split_config(
    values: Mapping[str, Any], task_config_cls: type[ConfigT]
) -> tuple[RunConfig, ConfigT]:
    """A flat config mapping (without ``task``) -> ``(RunConfig, task config)``."""
    run_fields, task_fields = set(field_names(RunConfig)), set(field_names(task_config_cls))
    clash = run_fields & task_fields
    if clash:  # a programming error in a task config, caught by the tests
        raise TypeError(f"{task_config_cls.__name__} redefines runtime fields {sorted(clash)}")
    unknown = set(values) - run_fields - task_fields
    if unknown:
        raise unknown_field_error(
            f"training config ({task_config_cls.__name__} + RunConfig)",
            unknown,
            run_fields | task_fields,
        )
    run = RunConfig(**{k: v for k, v in values.items() if k in run_fields})
    task = task_config_cls(**{k: v for k, v in values.items() if k in task_fields})
    return run, task


# --------------------------------------------------------------------------- resume check


def to_plain(value: Any) -> Any:
    """Dataclasses, tuples and paths as JSON data, so saved and current settings compare."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    return json.loads(json.dumps(value, default=str))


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
