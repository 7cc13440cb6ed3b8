"""The training runtime and its tasks.

One loop (:func:`fit`) drives every training job; a job is a :class:`TrainingTask`:

========  =============================================  ==================================
task      module                                         trains
========  =============================================  ==================================
act       :mod:`tactile_zoo.training.act`                an ACT policy
clip_r    :mod:`tactile_zoo.training.clip`               CLIP-R tactile projection
clip_t    :mod:`tactile_zoo.training.clip`               CLIP-T tactile projection
sarl      :mod:`tactile_zoo.training.sarl`               SARL encoder from scratch
unit      :mod:`tactile_zoo.training.unit`               UniT VQGAN adaptation
sparsh    :mod:`tactile_zoo.training.dino`               Sparsh DINO adaptation
========  =============================================  ==================================

From the command line, ``tactile-zoo train CONFIG [--set key=value ...]``; from Python::

    from tactile_zoo.training import RunConfig, fit
    from tactile_zoo.training.act import ACTTask, ACTTaskConfig
    fit(ACTTask(ACTTaskConfig(dataset="episodes")), RunConfig(output_dir="runs/act"))
"""

from .checkpoint import latest_checkpoint
from .config import RunConfig
from .runtime import FitResult, fit
from .task import TrainingTask

__all__ = ["FitResult", "RunConfig", "TrainingTask", "fit", "latest_checkpoint"]
