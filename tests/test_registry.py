from __future__ import annotations

import pytest
from torch import nn

import tactile_zoo as tz
from tactile_zoo.registry import Registry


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
    with pytest.raises(TypeError):
        tz.create_encoder("resnet18", no_such_argument=1)


def test_pretrained_and_checkpoint_are_exclusive(tmp_path) -> None:
    with pytest.raises(ValueError, match="not both"):
        tz.create_encoder("resnet18", pretrained=True, checkpoint=tmp_path)


def test_protocol_check_names_missing_members() -> None:
    with pytest.raises(TypeError, match="missing"):
        tz.check_encoder(nn.Linear(2, 2))
    with pytest.raises(TypeError, match="nn.Module"):
        tz.check_fusion(object())
