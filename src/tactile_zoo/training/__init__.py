"""The training runtime and its tasks.

One loop (:func:`fit`) drives every training job; a job is a :class:`TrainingTask`.
The task names (``task:`` in a config file) are those of
:data:`~tactile_zoo.training.registry.TRAINING_TASKS`, the one table of them
(``tactile-zoo train --help`` lists it); a task module adds one with the
:func:`~tactile_zoo.training.registry.register_task` decorator.

From the command line, ``tactile-zoo train CONFIG [--set key=value ...]``; from Python::

    from tactile_zoo.training import RunConfig, fit
    from tactile_zoo.training.act import ACTTask, ACTTaskConfig
    fit(ACTTask(ACTTaskConfig(dataset="episodes")), RunConfig(output_dir="runs/act"))
"""

from .checkpoint import latest_checkpoint
from .config import RunConfig
from .registry import TRAINING_TASKS, register_task
from .runtime import FitResult, fit
from .task import TrainingTask

__all__ = [
    "TRAINING_TASKS",
    "FitResult",
    "RunConfig",
    "TrainingTask",
    "fit",
    "latest_checkpoint",
    "register_task",
]
