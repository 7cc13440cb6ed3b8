"""Every simulated task by name, and :func:`make_task`: the one table of them.

The tasks live in :mod:`~tactile_zoo.sim.tasks` (``TouchSqueeze``, ``PressHold``, ``Wipe``) and
in modules of their own (:mod:`~tactile_zoo.sim.insertion`, :mod:`~tactile_zoo.sim.vase`); this
module imports them all, so the table is whole wherever it is read.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from .insertion import Insertion
from .task_base import Task
from .tasks import PressHold, TouchSqueeze, Wipe
from .vase import VaseWipe

#: Task name -> class (the names are :data:`tactile_zoo.sim.options.SIM_TASK_NAMES`).
SIM_TASKS: dict[str, type[Task]] = {
    "TouchSqueeze": TouchSqueeze,
    "PressHold": PressHold,
    "Wipe": Wipe,
    "VaseWipe": VaseWipe,
    "Insertion": Insertion,
}


def make_task(name: str, /, **options: float | tuple[float, ...]) -> Task:
    """A fresh task by name (:data:`SIM_TASKS`), with ``options`` for its numeric settings.

    Args:
        name: A key of :data:`SIM_TASKS`.
        options: Settings of the task's dataclass, e.g. ``jitter=0.0`` (Insertion's port fixed,
            as on the paper's robot) or ``window=(5.0, 7.0)``; a number replaces a number, a
            tuple a tuple of the same length.

    Raises:
        KeyError: an unknown task.
        ValueError: an option the task does not have, or of another kind than its default.
    """
    if name not in SIM_TASKS:
        raise KeyError(f"unknown sim task {name!r}; known: {sorted(SIM_TASKS)}")
    cls = SIM_TASKS[name]
    if not options:
        return cls()
    default_task = cls()
    defaults = {f.name: getattr(default_task, f.name) for f in fields(cls) if f.init}
    settable = sorted(k for k, v in defaults.items() if _numeric(v))
    checked: dict[str, Any] = {}
    for key, value in options.items():
        if key not in settable:
            raise ValueError(f"{name} has no setting {key!r}; its numeric settings: {settable}")
        default = defaults[key]
        if isinstance(default, tuple) != isinstance(value, tuple) or (
            isinstance(value, tuple) and len(value) != len(default)
        ):
            raise ValueError(f"{name}.{key} is {default!r}; got {value!r}, not of that shape")
        if isinstance(default, int) and not float(value).is_integer():  # type: ignore[arg-type]
            raise ValueError(f"{name}.{key} is a whole number ({default!r}); got {value!r}")
        checked[key] = type(default)(value) if not isinstance(value, tuple) else tuple(value)
    return cls(**checked)


def _numeric(value: object) -> bool:
    """A number (not a bool), or a tuple of numbers: what a task option may replace."""
    if isinstance(value, tuple):
        return bool(value) and all(_numeric(v) for v in value)
    return isinstance(value, int | float) and not isinstance(value, bool)
