"""One hook layer: the runtime's hooks are the task's; the models a task trains are plain
modules whose methods say what they do (before, CLIPTask forwarded six hooks to its pretrainer
and the objectives' base class re-declared four)."""

from __future__ import annotations

import inspect

import pytest
from torch import nn

from tactile_zoo.training import TrainingTask
from tactile_zoo.training.clip import ContrastivePretrainer
from tactile_zoo.training.dino import DINOObjective
from tactile_zoo.training.encoder_task import PretrainObjective
from tactile_zoo.training.sarl import SARLObjective
from tactile_zoo.training.unit import UniTObjective

#: What the runtime calls on a task besides ``forward`` (the model's own entry point).
HOOKS = {
    name
    for name, member in vars(TrainingTask).items()
    if inspect.isfunction(member) and not name.startswith("_") and name != "forward"
}


def test_the_hook_list_is_the_runtime_contract() -> None:
    assert {"param_groups", "begin_step", "end_step", "after_step", "export"} <= HOOKS
    assert {"training_state", "load_training_state", "preprocess", "validate"} <= HOOKS


@pytest.mark.parametrize(
    "model", [ContrastivePretrainer, PretrainObjective, SARLObjective, DINOObjective, UniTObjective]
)
def test_trained_models_define_no_task_hook(model: type[nn.Module]) -> None:
    own = {n for cls in model.__mro__ if cls not in nn.Module.__mro__ for n in vars(cls)}
    assert not own & HOOKS, f"{model.__name__} defines task hooks {sorted(own & HOOKS)}"
