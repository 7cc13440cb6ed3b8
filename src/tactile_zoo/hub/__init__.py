"""Saving and loading weights: our own folders, upstream checkpoints and the Hugging Face hub.

This package does file I/O only, in these modules:

- :mod:`.pretrained`: the saved-folder format (``config.json`` + ``model.safetensors``),
  :class:`PretrainedMixin` (``save_pretrained`` / ``from_pretrained``, released weights) and the
  strict comparison of a built module with the folder's config on load.
- :mod:`.config_check`: reading a saved ``config.json`` and checking its layout, the component
  it names and its fields' types.
- :mod:`.construction`: the capture of the call that made a module (:class:`Construction`),
  which ``config.json`` records.
- :mod:`.state_dict`: reading upstream checkpoints (safetensors, or ``.pth``/``.ckpt`` pickles
  read only with ``torch.load(weights_only=True)``) and strict loading that lists every mismatch.
- :mod:`.download`: released weight sources, hub ids, downloads that fail at once offline.

The public names of all of them are importable from here.
"""

from .config_check import (
    CheckpointConfigError,
    check_saved_identity,
    read_config,
    saved_component_config,
    saved_config,
)
from .construction import Construction, construction, record_construction, to_jsonable
from .download import (
    HUB_PREFIX,
    WeightSource,
    hub_download,
    hub_repo_id,
    resolve_weight_source,
)
from .pretrained import (
    COMPONENT_ARG,
    FORMAT_VERSION,
    ConfigBuilder,
    PretrainedMixin,
    config_differences,
    init_kwargs,
    load_pretrained,
    module_from_saved,
    resolve_pretrained,
    set_config_builder,
)
from .state_dict import (
    CheckpointFormatError,
    CheckpointMismatchError,
    StateDict,
    check_finite_weights,
    load_state_dict_strict,
    read_safetensors,
    read_state_dict,
    torch_load_weights_only,
    unwrap_state_dict,
)

__all__ = [
    "COMPONENT_ARG",
    "FORMAT_VERSION",
    "HUB_PREFIX",
    "CheckpointConfigError",
    "CheckpointFormatError",
    "CheckpointMismatchError",
    "ConfigBuilder",
    "Construction",
    "PretrainedMixin",
    "StateDict",
    "WeightSource",
    "check_finite_weights",
    "check_saved_identity",
    "config_differences",
    "construction",
    "hub_download",
    "hub_repo_id",
    "init_kwargs",
    "load_pretrained",
    "load_state_dict_strict",
    "module_from_saved",
    "read_config",
    "read_safetensors",
    "read_state_dict",
    "record_construction",
    "resolve_pretrained",
    "resolve_weight_source",
    "saved_component_config",
    "saved_config",
    "set_config_builder",
    "to_jsonable",
    "torch_load_weights_only",
    "unwrap_state_dict",
]
