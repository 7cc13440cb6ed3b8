"""The one checkpoint layout of every training run, and the RNG state it carries.

A run folder holds::

    train_config.json                  the run's settings (task + runtime), rewritten only fresh
    metrics.jsonl                      one JSON row per step (truncated to the step on resume)
    checkpoints/step_00000100/
        model/                         the task's export at that step (loadable on its own)
        training_state.pt              step, task state, optimizer, grad scaler, every rank's
                                       torch / numpy / python / CUDA RNG, the settings
    checkpoints/latest                 name of the newest complete checkpoint
    export/                            the final artefact (the task's ``export``)

A checkpoint is written to ``step_N.tmp`` and renamed, then ``latest`` is replaced atomically,
so a crash never leaves a half-written checkpoint that ``latest`` points to; the oldest ones
beyond ``keep`` are deleted. ``training_state.pt`` holds only tensors, numbers and strings and is
read with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
import logging
import os
import random
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from ..constants import (
    CHECKPOINT_MODEL_DIR,
    CHECKPOINTS_DIR,
    LATEST_POINTER,
    METRICS_FILE,
    TRAINING_STATE_FILE,
)

logger = logging.getLogger(__name__)

_STATE_KEYS = ("step", "task", "optimizer", "scaler", "rng", "world_size", "settings")


def checkpoint_dir(output_dir: str | Path, step: int) -> Path:
    return Path(output_dir) / CHECKPOINTS_DIR / f"step_{step:08d}"


def latest_checkpoint(output_dir: str | Path) -> Path | None:
    """The newest complete checkpoint folder of a run, or ``None``."""
    pointer = Path(output_dir) / CHECKPOINTS_DIR / LATEST_POINTER
    if not pointer.is_file():
        return None
    path = pointer.parent / pointer.read_text().strip()
    return path if (path / TRAINING_STATE_FILE).is_file() else None


def rng_state(device: torch.device) -> dict[str, Any]:
    """This process's torch, numpy, python (and CUDA) RNG states as weights-only-loadable data."""
    # The default legacy=True form; numpy's stub types a call without arguments as the dict form.
    np_state = cast(tuple[str, np.ndarray, int, int, float], np.random.get_state())
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy_keys": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
        "numpy_meta": [int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "python": random.getstate(),
    }
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_rng_state(state: Mapping[str, Any], device: torch.device) -> None:
    """Restore what :func:`rng_state` captured."""
    torch.set_rng_state(state["torch"])
    pos, has_gauss, cached = state["numpy_meta"]
    keys = state["numpy_keys"].numpy().astype(np.uint32)
    np.random.set_state(("MT19937", keys, pos, has_gauss, cached))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def save_checkpoint(
    output_dir: str | Path,
    step: int,
    state: Mapping[str, Any],
    export: Callable[[Path], None],
    *,
    keep: int,
) -> Path:
    """Write ``checkpoints/step_N`` (``export(model_dir)`` + ``training_state.pt``) atomically.

    Args:
        output_dir: The run folder.
        step: Completed optimiser steps.
        state: The training state (the keys :func:`load_checkpoint` checks).
        export: Writes the task's model into the folder it is given.
        keep: Newest checkpoints kept; older ones are deleted.
    """
    final = checkpoint_dir(output_dir, step)
    tmp = final.with_name(final.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / CHECKPOINT_MODEL_DIR).mkdir(parents=True)
    export(tmp / CHECKPOINT_MODEL_DIR)
    torch.save(dict(state), tmp / TRAINING_STATE_FILE)
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    pointer = final.parent / LATEST_POINTER
    pointer_tmp = pointer.with_name(LATEST_POINTER + ".tmp")
    pointer_tmp.write_text(final.name + "\n")
    os.replace(pointer_tmp, pointer)
    kept = sorted(p for p in final.parent.glob("step_*") if p.is_dir() and p.suffix != ".tmp")
    for old in kept[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    logger.info("step %d: checkpoint %s", step, final)
    return final


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The training state of checkpoint folder ``path`` (weights-only unpickling)."""
    file = Path(path) / TRAINING_STATE_FILE
    if not file.is_file():
        raise FileNotFoundError(f"no {TRAINING_STATE_FILE} in checkpoint folder {path}")
    state = torch.load(file, map_location="cpu", weights_only=True)
    missing = [k for k in _STATE_KEYS if k not in state]
    if missing:
        raise ValueError(f"{file} is not a tactile_zoo training state: no {missing}")
    return state


def truncate_metrics(output_dir: str | Path, step: int) -> None:
    """Drop ``metrics.jsonl`` rows after ``step``: a run that died past its last checkpoint
    logged steps that the resumed run repeats."""
    path = Path(output_dir) / METRICS_FILE
    if not path.is_file():
        return
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    kept = [ln for ln in lines if json.loads(ln).get("step", 0) <= step]
    if len(kept) != len(lines):
        path.write_text("".join(ln + "\n" for ln in kept))
