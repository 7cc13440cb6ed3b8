from __future__ import annotations

import importlib
import pkgutil
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from torch import nn

import tactile_zoo as tz
from tactile_zoo.registry import ENCODERS, FUSIONS, KINDS, Registry

# A registry whose one built-in name lives in a module written by the test below.
WIDGETS = Registry("widget", {"lazy_widget": "tz_widget_plugin"})


def test_lists_are_sorted_and_filter_with_wildcards() -> None:
    names = tz.list_encoders()
    assert names == sorted(names)
    assert "resnet18" in names
    assert tz.list_encoders("res*") == [n for n in names if n.startswith("res")]
    assert tz.list_encoders("nothing-matches-*") == []
    assert "concat" in tz.list_fusions()
    assert tz.list_fusions("con?at") == ["concat"]


def test_unknown_name_raises_key_error_with_close_matches() -> None:
    with pytest.raises(KeyError, match="resnet18"):
        tz.create_encoder("resnet81")
    with pytest.raises(KeyError, match="Did you mean: concat"):
        tz.create_fusion("concta")


def test_registering_a_name_twice_raises() -> None:
    registry = Registry("widget")

    @registry.register("a")
    def build_a() -> nn.Module:
        return nn.Identity()

    with pytest.raises(ValueError, match="already registered"):
        registry.register("a")(build_a)
    with pytest.raises(ValueError, match="already registered"):
        tz.register_encoder("resnet18")(build_a)


def test_registry_records_summary_and_licence() -> None:
    registry = Registry("widget")

    @registry.register("b", licence="MIT")
    def build_b() -> nn.Module:
        """First line.

        More text."""
        return nn.Identity()

    entry = registry.get("b")
    assert entry.summary == "First line."
    assert entry.licence == "MIT"
    assert registry.names("?") == ["b"]


def test_create_encoder_applies_overrides_and_checks_protocol() -> None:
    enc = tz.create_encoder("resnet18", img_size=(64, 96))
    assert isinstance(enc, tz.TactileEncoder)
    assert enc.input_spec.size == (64, 96)
    with pytest.raises(ValueError, match="unknown field 'no_such_argument'"):
        tz.create_encoder("resnet18", no_such_argument=1)


def test_pretrained_and_checkpoint_are_exclusive(tmp_path) -> None:
    with pytest.raises(ValueError, match="not both"):
        tz.create_encoder("resnet18", pretrained=True, checkpoint=tmp_path)


def test_protocol_check_names_missing_members() -> None:
    with pytest.raises(TypeError, match="missing"):
        tz.check_encoder(nn.Linear(2, 2))
    with pytest.raises(TypeError, match="nn.Module"):
        tz.check_fusion(object())


def test_builtin_tables_match_the_registrations() -> None:
    # Import every module a table names and every encoder and fusion module (so a new one that
    # registers a name missing from the tables is caught), then compare.
    modules = {m for r in (ENCODERS, FUSIONS, KINDS) for m in r.builtin.values()}
    for package in (tz.encoders, tz.fusion):
        modules |= {m.name for m in pkgutil.iter_modules(package.__path__, package.__name__ + ".")}
    for module in sorted(modules):
        importlib.import_module(module)
    for registry in (ENCODERS, FUSIONS, KINDS):
        registered = {n: registry.get(n).builder.__module__ for n in registry.names()}
        ours = {n: m for n, m in registered.items() if m.startswith("tactile_zoo.")}
        assert ours == registry.builtin, registry.kind


def test_builtin_names_import_their_module_on_first_use(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "tz_widget_plugin.py").write_text(
        "from torch import nn\n"
        "from tests.test_registry import WIDGETS\n\n"
        "@WIDGETS.register('lazy_widget', licence='MIT')\n"
        "def lazy_widget() -> nn.Module:\n"
        "    return nn.Identity()\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "tz_widget_plugin", raising=False)
    assert WIDGETS.names() == ["lazy_widget"] and "lazy_widget" in WIDGETS
    assert "tz_widget_plugin" not in sys.modules
    assert WIDGETS.get("lazy_widget").licence == "MIT"
    assert "tz_widget_plugin" in sys.modules
    with pytest.raises(ValueError, match="already registered"):
        WIDGETS.register("lazy_widget")(lambda: nn.Identity())


def test_a_table_entry_whose_module_does_not_register_it_fails_loudly() -> None:
    registry = Registry("widget", {"ghost": "json"})
    with pytest.raises(RuntimeError, match="json does not register widget 'ghost'"):
        registry.get("ghost")


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: tz.create_encoder("resnet18", img_szie=64), "encoder 'resnet18'"),
        (lambda: tz.create_encoder("sparsh", embed_dimm=384), "did you mean 'embed_dim'"),
        (lambda: tz.create_fusion("gca", dim=8, tactile_dim=8, num_haeds=2), "'num_heads'"),
        (
            lambda: tz.build("resnet18", vision_pretrained=False, encoder_kwargs={"img_szie": 64}),
            "unknown field 'img_szie' \\(did you mean 'img_size'\\?\\)",
        ),
        (
            lambda: tz.build(
                "resnet18", "film", vision_pretrained=False, fusion_kwargs={"hidden_dimm": 8}
            ),
            "fusion 'film': unknown field 'hidden_dimm' \\(did you mean 'hidden_dim'\\?\\)",
        ),
    ],
)
def test_unknown_builder_arguments_name_the_closest_field(make, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        make()


def test_builder_arguments_come_from_the_config_or_the_signature() -> None:
    registry = Registry("widget")

    @registry.register("plain")
    def plain(width: int = 2, *, depth: int = 1) -> nn.Module:
        return nn.Identity()

    @dataclass
    class WidgetConfig:
        size: int = 3

    @registry.register("declared", config=WidgetConfig)
    def declared(**kwargs: int) -> nn.Module:
        return nn.Identity()

    @registry.register("opaque")
    def opaque(**kwargs: int) -> nn.Module:
        return nn.Identity()

    assert registry.get("plain").arguments() == ["width", "depth"]
    assert registry.get("declared").arguments() == ["size"]
    assert registry.get("opaque").arguments() is None  # nothing to tell: no check
    assert "img_size" in ENCODERS.get("sarl").arguments()  # SARLEncoder -> TimmCNNConfig
