"""The study config: encoders x fusions x tasks x seeds and the settings every job shares.

A study file (``.yaml``/``.yml``/``.json``) is one mapping, checked field by field by
:func:`~tactile_zoo.config_files.parse_config` (unknown keys named with the closest known one)::

    output_dir: runs/tactic            # the study folder every job writes into
    seeds: [0]
    vision_only: true                  # the vision-only baseline per task and seed
    encoders:
      - {name: resnet18, pretrained: true}             # ImageNet, trained with the policy
      - {name: sarl, pretrain: sarl}                   # pretrained on the task's episodes
    fusions: [concat, film, gca, clip_r, clip_t]
    tasks:
      - {name: board, episodes: data/board}            # a folder of recorded episodes
      - {name: PressHold, sim: PressHold, record: {episodes: 20}}   # simulated, recorded
    run: {device: auto}                # RunConfig fields of every job
    act: {steps: 20000, policy: {chunk_size: 120, action_mode: delta}}
    clip: {steps: 5000}
    evaluation: {episodes: 20}

``act``, ``clip`` and an encoder's ``pretrain_config`` are the keys of a training config of
that task (its :class:`~tactile_zoo.training.RunConfig` fields and its task fields, without
``task``, ``output_dir``, ``seed`` and the data, which the study sets); a task's ``act`` is
merged over the study's (``policy: {temporal_ensemble_coeff: 0.1}`` for insertion). They are
checked when the job graph is built (:func:`~.graph.build_graph`), so a misspelt key stops the
study before any job runs. Relative paths are relative to the study file's folder.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config_files import (
    PATH_FIELDS,
    ConfigError,
    apply_overrides,
    output_path,
    parse_config,
    read_mapping_file,
    resolve_config_paths,
)

#: Training tasks that pretrain or adapt a tactile encoder (an encoder's ``pretrain``).
PRETRAIN_TASKS = ("sarl", "unit", "sparsh")
#: Fusions whose tactile tokens come from a CLIP pretraining (a job of their own).
CLIP_FUSIONS = ("clip_r", "clip_t")
#: The condition name of the vision-only baseline.
VISION_ONLY = "vision_only"
#: Keys of the job configs the study sets itself (refused in ``act``, ``clip``, ...).
STUDY_OWNED = ("task", "output_dir", "seed", "dataset", "data")

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.]*$")


def _check_name(value: str, where: str) -> None:
    # Names become folder names and condition names ("sarl-concat"): no "/" and no "-".
    if not _NAME.fullmatch(value):
        raise ConfigError(
            f"{where}: expected letters, digits, '_' or '.', got {value!r}", field=where
        )


def _refuse_owned(values: Mapping[str, Any], where: str) -> None:
    owned = sorted(set(values) & set(STUDY_OWNED))
    if owned:
        raise ConfigError(
            f"{where}.{owned[0]}: set by the study for every job; leave it out "
            f"(the study sets {', '.join(STUDY_OWNED)})",
            field=f"{where}.{owned[0]}",
        )


def merged(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in, mappings key by key (a deep copy of plain data)."""
    out = copy.deepcopy(dict(base))
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merged(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


@dataclass
class EncoderSpec:
    """One tactile encoder of the grid.

    Attributes:
        name: Encoder registry name (``resnet18``, ``sarl``, ``unit``, ``sparsh``, ``t3_medium``).
        label: Its name in conditions and folders (default ``name``).
        kwargs: ``encoder_kwargs`` of every job that builds it.
        pretrain: Training task that pretrains / adapts it on each task's episodes once, shared
            by every fusion (``sarl``, ``unit``, ``sparsh``); ``None``: no such job.
        pretrain_config: Keys of that training config (steps, ``init``, ``objective``, ...).
        pretrained: Without ``pretrain``: start from its released weights (T3, the ImageNet
            ResNet-18).
    """

    name: str
    label: str | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)
    pretrain: str | None = None
    pretrain_config: dict[str, Any] = field(default_factory=dict)
    pretrained: bool = False

    def __post_init__(self) -> None:
        _check_name(self.key, "label" if self.label else "name")
        if self.pretrain is not None and self.pretrain not in PRETRAIN_TASKS:
            raise ConfigError(
                f"pretrain: expected one of {', '.join(PRETRAIN_TASKS)} or null, got "
                f"{self.pretrain!r}",
                field="pretrain",
            )
        if self.pretrain is not None and self.pretrained:
            raise ConfigError(
                "pretrained: the encoder is pretrained by its pretrain task; set one of the two "
                "(the pretrain task's own init: pretrain_config.init / encoder_kwargs)",
                field="pretrained",
            )
        _refuse_owned(self.pretrain_config, "pretrain_config")

    @property
    def key(self) -> str:
        return self.label or self.name


@dataclass
class RecordSpec:
    """Expert demonstrations of a simulated task (``tactile-zoo sim record``).

    Attributes:
        episodes: Episodes recorded.
        seed: Seeds the episode sequence.
        camera_hw: Camera frame size ``(H, W)`` (evaluation uses the same).
        max_steps: Cut episodes short (``None``: the task's horizon).
        fidelity: ``fast`` or ``full`` rendering.
    """

    episodes: int = 20
    seed: int = 0
    camera_hw: tuple[int, int] = (240, 320)
    max_steps: int | None = None
    fidelity: str = "fast"

    def __post_init__(self) -> None:
        if self.episodes <= 0 or (self.max_steps is not None and self.max_steps <= 0):
            raise ValueError("RecordSpec.episodes and max_steps must be positive")
        if self.fidelity not in ("fast", "full"):
            raise ValueError(f"RecordSpec.fidelity must be fast or full, got {self.fidelity!r}")


@dataclass
class EvalSpec:
    """Closed-loop evaluation of every trained policy on a simulated task.

    Attributes:
        episodes: Rollouts per condition (the paper: 20).
        seed: Seeds the evaluation episodes (other than the recorded ones).
        max_steps: Cut rollouts short (``None``: the task's horizon).
    """

    episodes: int = 20
    seed: int = 1000
    max_steps: int | None = None

    def __post_init__(self) -> None:
        if self.episodes <= 0 or (self.max_steps is not None and self.max_steps <= 0):
            raise ValueError("EvalSpec.episodes and max_steps must be positive")


@dataclass
class TaskSpec:
    """One task of the grid: a folder of recorded episodes or a simulated task.

    Attributes:
        name: The task's name in conditions and folders.
        episodes: Folder of ``*.hdf5`` episodes (a real-robot task; the user records them).
        sim: A simulated task (:data:`tactile_zoo.sim.catalog.SIM_TASKS`), recorded by the study
            with its scripted expert into ``data/<name>`` and evaluated closed-loop.
        record: How the simulated task is recorded.
        evaluation: How its policies are evaluated (default: the study's ``evaluation``).
        act: ACT config keys merged over the study's ``act`` for this task.
    """

    name: str
    episodes: str | None = None
    sim: str | None = None
    record: RecordSpec = field(default_factory=RecordSpec)
    evaluation: EvalSpec | None = None
    act: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_name(self.name, "name")
        if (self.episodes is None) == (self.sim is None):
            raise ConfigError(
                f"task {self.name!r}: set exactly one of episodes (a folder of recorded "
                "episodes) and sim (a simulated task)",
                field="episodes",
            )
        if self.sim is not None:
            from ..sim.catalog import SIM_TASKS

            if self.sim not in SIM_TASKS:
                raise ConfigError(
                    f"sim: expected one of {', '.join(sorted(SIM_TASKS))}, got {self.sim!r}",
                    field="sim",
                )
        _refuse_owned(self.act, "act")


@dataclass
class StudyConfig:
    """A study: the conditions (encoders x fusions, plus vision-only) of every task and seed.

    Attributes:
        output_dir: The study folder: every job's run folder, the recorded episodes, the
            evaluations, ``results.json`` and ``results.csv``.
        encoders: The tactile encoders.
        fusions: Fusion registry names (``concat``, ``film``, ``gca``, ``clip_r``, ``clip_t``).
        tasks: The tasks.
        seeds: ACT seeds per condition (pretraining and CLIP run once, with the first).
        vision_only: Add the vision-only baseline per task and seed.
        run: :class:`~tactile_zoo.training.RunConfig` fields of every training job (``device``,
            ``amp``, ``num_workers``, ...), under each job's own keys.
        act: Keys of the ACT training config of every condition.
        clip: Keys of the CLIP-R / CLIP-T training config (both variants).
        evaluation: How simulated tasks are evaluated.
    """

    output_dir: str = field(metadata=output_path("dir"))
    encoders: list[EncoderSpec] = field(default_factory=list)
    fusions: list[str] = field(default_factory=list)
    tasks: list[TaskSpec] = field(default_factory=list)
    seeds: list[int] = field(default_factory=lambda: [0])
    vision_only: bool = True
    run: dict[str, Any] = field(default_factory=dict)
    act: dict[str, Any] = field(default_factory=dict)
    clip: dict[str, Any] = field(default_factory=dict)
    evaluation: EvalSpec = field(default_factory=EvalSpec)

    def __post_init__(self) -> None:
        from ..registry import FUSIONS

        if not self.tasks:
            raise ConfigError("tasks: required, at least one task", field="tasks")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"seeds: expected distinct seeds, got {self.seeds}", field="seeds")
        if not (self.encoders and self.fusions) and not self.vision_only:
            raise ConfigError(
                "encoders / fusions: the study has no condition (no encoder x fusion and "
                "vision_only false)",
                field="encoders",
            )
        for i, name in enumerate(self.fusions):
            if name not in FUSIONS:
                raise ConfigError(
                    f"fusions[{i}]: expected one of {', '.join(FUSIONS.names())}, got {name!r}",
                    field=f"fusions[{i}]",
                )
        for what, names in (
            ("encoders", [e.key for e in self.encoders]),
            ("fusions", self.fusions),
            ("tasks", [t.name for t in self.tasks]),
        ):
            dup = sorted({n for n in names if names.count(n) > 1})
            if dup:
                raise ConfigError(f"{what}: {dup[0]!r} appears twice", field=what)
        for what in ("run", "act", "clip"):
            _refuse_owned(getattr(self, what), what)

    def task_evaluation(self, task: TaskSpec) -> EvalSpec:
        return task.evaluation or self.evaluation


#: Path keys of a study file besides the training configs' (:data:`PATH_FIELDS`).
STUDY_PATH_FIELDS = ("output_dir",)


def _resolve_paths(values: dict[str, Any], config_file: str | Path) -> dict[str, Any]:
    """Every relative path of a study file joined onto its folder: the study's own, the
    tasks' episode folders and the path keys of the nested training configs."""
    out = resolve_config_paths(values, config_file, STUDY_PATH_FIELDS)
    for key in ("run", "act", "clip"):
        if isinstance(out.get(key), dict):
            out[key] = resolve_config_paths(out[key], config_file, PATH_FIELDS)
    for i, task in enumerate(out.get("tasks") or []):
        if isinstance(task, dict):
            task = resolve_config_paths(task, config_file, ("episodes",))
            if isinstance(task.get("act"), dict):
                task["act"] = resolve_config_paths(task["act"], config_file, PATH_FIELDS)
            out["tasks"][i] = task
    for enc in out.get("encoders") or []:
        if isinstance(enc, dict) and isinstance(enc.get("pretrain_config"), dict):
            enc["pretrain_config"] = resolve_config_paths(
                enc["pretrain_config"], config_file, PATH_FIELDS
            )
    return out


def study_from_mapping(values: Mapping[str, Any]) -> StudyConfig:
    """A :class:`StudyConfig` from plain data (paths as they are)."""
    return parse_config(StudyConfig, values, owner="study config")


def load_study(path: str | Path, overrides: Sequence[str] = ()) -> StudyConfig:
    """Read, resolve (paths relative to the file) and check a study file; ``overrides`` are
    ``dotted.key=value`` (``--set``), applied after the paths are resolved."""
    values = _resolve_paths(read_mapping_file(path, "study config"), path)
    return study_from_mapping(apply_overrides(values, overrides))


__all__ = [
    "CLIP_FUSIONS",
    "PRETRAIN_TASKS",
    "VISION_ONLY",
    "EncoderSpec",
    "EvalSpec",
    "RecordSpec",
    "StudyConfig",
    "TaskSpec",
    "load_study",
    "merged",
    "study_from_mapping",
]
