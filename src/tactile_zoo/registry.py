"""Name -> builder registries for tactile encoders, fusion layers and saved component kinds.

A component module registers a builder with a decorator::

    @register_encoder("resnet18", weights=WeightSource(...), licence="BSD-3-Clause")
    def resnet18(**overrides) -> TimmCNNEncoder: ...

and users build it by name with :func:`create_encoder` / :func:`create_fusion`. The built-in
names are listed below with the module that registers each, so listing them imports nothing and
building one imports only its module (timm, for instance, loads with the first ViT).

The kinds of ``config.json`` (``encoder``, ``fusion``, ``observation_encoder``,
``act_policy``, ``class``) are a registry too: :func:`from_pretrained` builds a saved folder's
module through the factory of its kind and loads the weights.
"""

from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import importlib
import inspect
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, cast

from torch import nn

from .config_files import dataclass_hint
from .hub import (
    CheckpointFormatError,
    PretrainedMixin,
    WeightSource,
    init_kwargs,
    load_pretrained,
    record_construction,
    saved_component_config,
    set_config_builder,
)
from .hub.config_check import check_kwargs
from .protocols import Fusion, TactileEncoder, check_encoder, check_fusion
from .validation import unknown_field_error

BuilderT = TypeVar("BuilderT", bound=Callable[..., nn.Module])

# Built-in name -> the module whose import registers it. tests/test_registry.py checks these
# tables against the real registrations, so they cannot drift.
BUILTIN_ENCODERS = {
    "resnet18": "tactile_zoo.encoders.resnet",
    "sarl": "tactile_zoo.encoders.sarl",
    "sparsh": "tactile_zoo.encoders.sparsh",
    "sparsh_base": "tactile_zoo.encoders.sparsh",
    "sparsh_small": "tactile_zoo.encoders.sparsh",
    "t3": "tactile_zoo.encoders.t3",
    "t3_medium": "tactile_zoo.encoders.t3",
    "unit": "tactile_zoo.encoders.unit",
}
BUILTIN_FUSIONS = {
    "concat": "tactile_zoo.fusion.concat",
    "film": "tactile_zoo.fusion.film",
    "gca": "tactile_zoo.fusion.gca",
    "clip_r": "tactile_zoo.fusion.clip",
    "clip_t": "tactile_zoo.fusion.clip",
}
BUILTIN_KINDS = {
    "encoder": __name__,
    "fusion": __name__,
    "class": __name__,
    "observation_encoder": "tactile_zoo.observation",
    "act_policy": "tactile_zoo.act.policy",
}


@dataclass(frozen=True)
class Entry:
    """One registered component.

    Attributes:
        name: Registry name.
        builder: Callable taking keyword overrides and returning the module.
        weights: Default released weights for ``pretrained=True``, or ``None``.
        licence: Licence of the released weights (or of the architecture when none exist).
        summary: One line shown by ``tactile-zoo list``.
        no_weights_hint: For components without hub weights, what ``pretrained=True`` should tell
            the user instead (e.g. where the upstream checkpoint lives and how to pass it).
        config: The dataclass whose fields are the builder's keyword arguments, or ``None`` to
            infer it (see :meth:`arguments`).
    """

    name: str
    builder: Callable[..., nn.Module]
    weights: WeightSource | None
    licence: str
    summary: str
    no_weights_hint: str | None = None
    config: type | None = None

    def arguments(self) -> list[str] | None:
        """The keyword arguments the builder accepts, or ``None`` when that cannot be told.

        They are ``config``'s fields; or the builder's own parameters when it takes no
        ``**kwargs``; or else the fields of the dataclass that the built class's ``__init__``
        annotates its ``config`` argument with (``def resnet18(**overrides) -> TimmCNNEncoder``
        and ``TimmCNNEncoder.__init__(config: TimmCNNConfig | None)`` give ``TimmCNNConfig``).
        """
        if self.config is None:
            params = list(inspect.signature(self.builder).parameters.values())
            if not any(p.kind is p.VAR_KEYWORD for p in params):
                return [
                    p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
                ]
        config = self.config_class()
        return [f.name for f in dataclasses.fields(config)] if config is not None else None

    def config_class(self) -> type | None:
        """The dataclass whose fields are the builder's keyword arguments (see
        :meth:`arguments`), or ``None``."""
        if self.config is not None:
            return self.config
        try:
            built = typing.get_type_hints(self.builder).get("return")
        except (NameError, TypeError):  # an annotation that cannot be resolved at runtime
            return None
        return dataclass_hint(built, "config") if isinstance(built, type) else None


class Registry:
    """A set of uniquely named builders of one kind (``"encoder"``, ``"fusion"``, ...).

    Args:
        kind: What the builders build, for messages.
        builtin: Name -> module that registers it when imported; :meth:`get` imports it on
            first use and :meth:`names` lists it without importing anything.
        check: The protocol check ``(module, name) -> module`` every built module must pass
            (:func:`~tactile_zoo.protocols.check_encoder` for the encoders), or ``None``.
    """

    def __init__(
        self,
        kind: str,
        builtin: Mapping[str, str] | None = None,
        *,
        check: Callable[[object, str], object] | None = None,
    ) -> None:
        self.kind = kind
        self.builtin = dict(builtin or {})
        self.check = check
        self._entries: dict[str, Entry] = {}

    def register(
        self,
        name: str,
        *,
        weights: WeightSource | None = None,
        licence: str | None = None,
        summary: str | None = None,
        no_weights_hint: str | None = None,
        config: type | None = None,
    ) -> Callable[[BuilderT], BuilderT]:
        """Decorator registering a builder under ``name``; a name can be registered once.

        ``config`` (a dataclass) declares the builder's keyword arguments when they cannot be
        inferred (see :meth:`Entry.arguments`); unknown ones are then refused by name.
        """

        def decorator(builder: BuilderT) -> BuilderT:
            owner = self._entries[name].builder.__module__ if name in self._entries else None
            if owner is None and self.builtin.get(name, builder.__module__) != builder.__module__:
                owner = self.builtin[name]
            if owner is not None:
                raise ValueError(f"{self.kind} {name!r} is already registered (by {owner})")
            doc = (builder.__doc__ or "").strip().splitlines()
            self._entries[name] = Entry(
                name=name,
                builder=builder,
                weights=weights,
                licence=licence or (weights.licence if weights else "unknown"),
                summary=summary or (doc[0] if doc else ""),
                no_weights_hint=no_weights_hint,
                config=config,
            )
            return builder

        return decorator

    def names(self, pattern: str = "*") -> list[str]:
        """Sorted names (built-in and registered) matching the fnmatch ``pattern`` (``"sp*"``)."""
        return sorted(
            n for n in {**self.builtin, **self._entries} if fnmatch.fnmatchcase(n, pattern)
        )

    def get(self, name: str) -> Entry:
        """The entry for ``name``, importing its built-in module on first use; an unknown name
        raises ``KeyError`` listing close matches."""
        if name not in self._entries and name in self.builtin:
            importlib.import_module(self.builtin[name])
            if name not in self._entries:
                raise RuntimeError(f"{self.builtin[name]} does not register {self.kind} {name!r}")
        try:
            return self._entries[name]
        except KeyError:
            close = difflib.get_close_matches(name, self.names(), n=5, cutoff=0.4)
            close += [n for n in self.names(f"{name}*") if n not in close]
            hint = f" Did you mean: {', '.join(close)}?" if close else ""
            raise KeyError(
                f"unknown {self.kind} {name!r}.{hint} Registered: {', '.join(self.names())}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self._entries or name in self.builtin


ENCODERS = Registry("encoder", BUILTIN_ENCODERS, check=check_encoder)
FUSIONS = Registry("fusion", BUILTIN_FUSIONS, check=check_fusion)
#: The component kinds :func:`build_component` builds, by their ``config.json`` kind.
COMPONENTS = {registry.kind: registry for registry in (ENCODERS, FUSIONS)}
#: config.json kind -> factory ``(name, kwargs) -> module``.
KINDS = Registry("component kind", BUILTIN_KINDS)

register_encoder = ENCODERS.register
register_fusion = FUSIONS.register


def list_encoders(pattern: str = "*") -> list[str]:
    """Tactile encoder names (built-in and registered) matching the fnmatch ``pattern``, sorted."""
    return ENCODERS.names(pattern)


def list_fusions(pattern: str = "*") -> list[str]:
    """Fusion names (built-in and registered) matching the fnmatch ``pattern``, sorted."""
    return FUSIONS.names(pattern)


def create_encoder(
    name: str,
    *,
    pretrained: bool = False,
    checkpoint: str | Path | None = None,
    strict: bool = True,
    cache_dir: str | Path | None = None,
    **overrides: Any,
) -> TactileEncoder:
    """Build a registered tactile encoder.

    Args:
        name: Registry name (see :func:`list_encoders`).
        pretrained: Load the released weights of this variant through the Hugging Face hub
            (works offline from the cache).
        checkpoint: Load weights from a local path instead: a folder from ``save_pretrained``
            (the encoder is then built from the folder's own ``config.json``), or an upstream
            checkpoint in the layout the encoder documents.
        strict: Refuse missing, unexpected or mis-shaped keys (default).
        cache_dir: Hugging Face cache folder for ``pretrained=True``.
        **overrides: Architecture arguments of the encoder's config. With a saved folder they
            may only repeat what its config says.

    Raises:
        KeyError: unknown ``name``.
        ValueError: both ``pretrained`` and ``checkpoint`` given, no released weights, or an
            unknown override (``unknown field 'img_szie' (did you mean 'img_size'?)``).
        CheckpointConfigError: ``checkpoint`` is a saved folder of another component, or an
            override contradicts its config (naming the field).
    """
    model, _ = build_component(
        "encoder",
        name,
        overrides,
        pretrained=pretrained,
        checkpoint=checkpoint,
        strict=strict,
        cache_dir=cache_dir,
    )
    return cast(TactileEncoder, model)  # ENCODERS.check made sure


def create_fusion(name: str, **kwargs: Any) -> Fusion:
    """Build a registered fusion layer; ``kwargs`` go to its builder (``dim``, ``tactile_dim``, ...).

    ``checkpoint=`` loads a fusion folder from ``save_pretrained`` (e.g. a CLIP pretraining's
    ``export/fusion``); the fusion is then built from the folder's own ``config.json``, and
    ``kwargs`` may only repeat what it says.

    Raises:
        KeyError: unknown ``name``.
        ValueError: an unknown argument, naming the closest known one.
        CheckpointConfigError: ``checkpoint`` holds another fusion (``clip_t`` as ``clip_r``),
            or an argument contradicts its config (naming the field).
    """
    checkpoint = kwargs.pop("checkpoint", None)
    model, _ = build_component("fusion", name, kwargs, checkpoint=checkpoint)
    return cast(Fusion, model)  # FUSIONS.check made sure


def build_component(
    kind: str,
    name: str,
    overrides: Mapping[str, Any],
    *,
    pretrained: bool = False,
    checkpoint: str | Path | None = None,
    strict: bool = True,
    cache_dir: str | Path | None = None,
) -> tuple[nn.Module, dict[str, Any]]:
    """The registered component ``kind`` (``"encoder"``, ``"fusion"``) ``name``, built from
    ``overrides`` over a saved ``checkpoint`` folder's config, checked against its protocol,
    its construction recorded and its weights loaded (see :func:`create_encoder`); and the
    arguments its builder was called with, the folder's config included, which its
    ``config.json`` stores.

    Raises:
        KeyError: unknown ``kind`` or ``name``.
        ValueError, CheckpointConfigError: as :func:`create_encoder`.
    """
    registry = COMPONENTS[kind]
    entry = registry.get(name)
    if pretrained and checkpoint is not None:
        raise ValueError("pass either pretrained=True or checkpoint=..., not both")
    kwargs = _builder_arguments(registry, entry, overrides, checkpoint)
    model = entry.builder(**kwargs)
    if registry.check is not None:
        registry.check(model, name)
    record_construction(model, kind, name, kwargs)
    _load_weights(model, entry, pretrained, checkpoint, strict, cache_dir)
    return model, kwargs


def _builder_arguments(
    registry: Registry,
    entry: Entry,
    overrides: Mapping[str, Any],
    checkpoint: str | Path | None,
) -> dict[str, Any]:
    """The builder's arguments: unknown ones refused, a saved folder's config underneath.

    The overrides win here; where they contradict the folder, loading the weights raises
    (:meth:`~tactile_zoo.hub.PretrainedMixin.load_checkpoint` compares the built module with
    the folder's config, defaults included).
    """
    known = entry.arguments()
    unknown = set(overrides) - set(known or overrides)
    if unknown:
        raise unknown_field_error(f"{registry.kind} {entry.name!r}", unknown, known or ())
    saved = (
        saved_component_config(
            checkpoint,
            registry.kind,
            entry.name,
            arguments=known,
            config_class=entry.config_class(),
        )
        if checkpoint is not None
        else None
    )
    return dict(overrides) if saved is None else {**saved["kwargs"], **overrides}


def _load_weights(
    model: nn.Module,
    entry: Entry,
    pretrained: bool,
    checkpoint: str | Path | None,
    strict: bool,
    cache_dir: str | Path | None,
) -> None:
    if not pretrained and checkpoint is None:
        return
    if not isinstance(model, PretrainedMixin):
        raise TypeError(f"{entry.name} ({type(model).__name__}) cannot load checkpoints")
    if pretrained:
        if entry.weights is None:
            raise ValueError(
                f"{entry.name} has no released weights on the hub: "
                + (entry.no_weights_hint or "train or pretrain it and pass checkpoint=<folder>")
            )
        model.load_released(entry.weights, strict=strict, cache_dir=cache_dir)
        return
    assert checkpoint is not None
    model.load_checkpoint(checkpoint, strict=strict)


Factory = Callable[[str, dict[str, Any]], nn.Module]


def register_factory(kind: str, factory: Factory) -> None:
    """Register how ``config.json`` files of ``kind`` are turned back into modules."""
    KINDS.register(kind)(factory)


def get_build_config(module: nn.Module) -> dict[str, Any]:
    """The config ``module.save_pretrained`` would write (see ``PretrainedMixin``).

    Raises:
        ValueError: ``module`` cannot be saved (not a ``PretrainedMixin``, or its class is not
            one of tactile_zoo's).
    """
    if not isinstance(module, PretrainedMixin):
        raise ValueError(f"{type(module).__name__} is no PretrainedMixin: it has no config to save")
    return module.pretrained_config()


def module_from_config(config: Mapping[str, Any]) -> nn.Module:
    """The module a ``config.json`` mapping ``{kind, name, kwargs}`` describes, weights unloaded.

    Raises:
        CheckpointFormatError: unknown kind, or a class path tactile_zoo does not load.
    """
    if config["kind"] not in KINDS:
        raise CheckpointFormatError(
            f"unknown component kind {config['kind']!r} in config.json; known: {KINDS.names()}"
        )
    return KINDS.get(config["kind"]).builder(config["name"], dict(config["kwargs"]))


def _class_from_path(path: str, kwargs: dict[str, Any]) -> nn.Module:
    # The path is data from a file: only an existing tactile_zoo module is imported, and only a
    # public PretrainedMixin class defined there is called, never an arbitrary callable.
    module_name, _, attr = path.rpartition(".")
    parts = path.split(".")
    if (
        len(parts) < 2
        or parts[0] != "tactile_zoo"
        or not all(p.isidentifier() and p[0] != "_" for p in parts)
    ):
        raise CheckpointFormatError(
            f"config.json names the class {path!r}; only tactile_zoo classes are loaded by path"
        )
    try:
        cls = getattr(importlib.import_module(module_name), attr, None)
    except ImportError as err:
        raise CheckpointFormatError(f"config.json names the class {path!r}: {err}") from err
    if not (
        isinstance(cls, type)
        and issubclass(cls, PretrainedMixin)
        and issubclass(cls, nn.Module)
        and cls.__module__ == module_name
    ):
        raise CheckpointFormatError(
            f"config.json names {path!r}, which is not a tactile_zoo component class "
            "(a PretrainedMixin subclass)"
        )
    return cls(**init_kwargs(cls, kwargs, module_from_config))


def from_pretrained(
    path_or_id: str | Path,
    *,
    revision: str | None = None,
    strict: bool = True,
    cache_dir: str | Path | None = None,
    allow_non_finite: bool = False,
) -> nn.Module:
    """Build the component described by a saved ``config.json`` and load its weights.

    Args:
        path_or_id: A folder written by ``save_pretrained``, its ``model.safetensors`` file, or
            a hub repository id ``"org/name"``.
        revision: Hub revision (branch, tag or commit sha) to pin; ignored for local paths.
        strict: Refuse missing, unexpected or mis-shaped keys (default).
        cache_dir: Hugging Face cache folder (default: the standard one).
        allow_non_finite: Load weights that hold NaN/inf (refused by default).

    Raises:
        FileNotFoundError: no such folder, file or hub file.
        CheckpointFormatError: malformed config (a field named with its expected type), unknown
            kind, a refused class path, a damaged ``model.safetensors`` or NaN/inf weights.
        CheckpointMismatchError: ``strict`` and the weights do not match.
    """
    return load_pretrained(
        path_or_id,
        module_from_config,
        revision=revision,
        strict=strict,
        cache_dir=cache_dir,
        allow_non_finite=allow_non_finite,
    )


def _checked_kwargs(registry: Registry, name: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """A config.json's ``kwargs`` for ``name``, checked (:func:`.hub.config_check.check_kwargs`)."""
    entry = registry.get(name)
    check_kwargs(kwargs, entry.arguments(), entry.config_class())
    return kwargs


# The protocols do not name nn.Module; check_encoder / check_fusion guarantee it.
register_factory(
    "encoder",
    lambda name, kwargs: cast(
        nn.Module, create_encoder(name, **_checked_kwargs(ENCODERS, name, kwargs))
    ),
)
register_factory(
    "fusion",
    lambda name, kwargs: cast(
        nn.Module, create_fusion(name, **_checked_kwargs(FUSIONS, name, kwargs))
    ),
)
register_factory("class", _class_from_path)
set_config_builder(module_from_config)
