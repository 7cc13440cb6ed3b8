"""Every damaged or malformed checkpoint file is a ``CheckpointFormatError`` naming the file
(and the field, with its expected type); NaN/inf weights are refused unless asked for."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from safetensors.torch import load_file, save_file

import tactile_zoo as tz
from tactile_zoo.act import ACTPolicy
from tactile_zoo.encoders.resnet import TimmCNNEncoder
from tactile_zoo.hub import CheckpointFormatError, read_state_dict
from tests.act.tiny import tiny_policy

TINY = {"img_size": (32, 32)}


@pytest.fixture()
def folder(tmp_path: Path) -> Path:
    return tz.create_encoder("resnet18", **TINY).save_pretrained(tmp_path / "enc")


def _loaders(path: Path) -> list[Callable[[], Any]]:
    return [
        lambda: tz.from_pretrained(path),
        lambda: TimmCNNEncoder.from_pretrained(path),
        lambda: tz.create_encoder("resnet18", checkpoint=path, **TINY),
    ]


@pytest.mark.parametrize(
    "damage",
    [
        lambda b: b[: len(b) // 2],  # truncated
        lambda b: b"",  # empty
        lambda b: b"not a safetensors file at all" * 4,  # garbage
        lambda b: b[:7],  # cut inside the header length
    ],
    ids=["truncated", "empty", "garbage", "header"],
)
def test_a_damaged_model_safetensors_is_named(
    folder: Path, damage: Callable[[bytes], bytes]
) -> None:
    weights = folder / "model.safetensors"
    weights.write_bytes(damage(weights.read_bytes()))
    for load in _loaders(folder):
        with pytest.raises(CheckpointFormatError, match="not a readable safetensors file") as info:
            load()
        assert str(weights) in str(info.value)


def _edit_config(folder: Path, edit: Callable[[dict[str, Any]], Any]) -> Path:
    path = folder / "config.json"
    cfg = json.loads(path.read_text())
    cfg = edit(cfg) or cfg
    path.write_text(json.dumps(cfg))
    return path


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c: c.update(kwarg={}), r"unknown field 'kwarg' \(did you mean 'kwargs'\?\)"),
        (lambda c: c.update(kind=3), r"field 'kind': expected a string, got int 3"),
        (lambda c: c.update(kwargs=[1]), r"field 'kwargs': expected a mapping, got list \[1\]"),
        (lambda c: c.update(format_version="1"), r"'format_version': expected an int, got str"),
        (lambda c: [c], r"expected a JSON object with kind, name and kwargs, got list"),
        (
            lambda c: c["kwargs"].update(img_sizee=[32, 32]),
            r"unknown field 'img_sizee' \(did you mean 'img_size'\?\)",
        ),
        (
            lambda c: c["kwargs"].update(img_size="big"),
            r"kwargs.img_size: expected tuple\[int, int\], got 'big' \(a str\)",
        ),
        (lambda c: c.update(name="resnet99"), r"resnet99"),
    ],
    ids=["top-level", "kind", "kwargs", "version", "array", "kwarg-name", "kwarg-type", "name"],
)
def test_a_malformed_config_json_names_the_file_and_field(
    folder: Path, edit: Callable[[dict[str, Any]], Any], message: str
) -> None:
    config = _edit_config(folder, edit)
    with pytest.raises(CheckpointFormatError, match=message) as info:
        tz.from_pretrained(folder)
    assert str(config) in str(info.value)
    if "resnet99" not in message:  # create_encoder reads the folder's config too
        with pytest.raises(CheckpointFormatError, match=message) as info:
            tz.create_encoder("resnet18", checkpoint=folder)
        assert str(folder) in str(info.value)


def test_a_config_json_that_is_not_utf8_is_named(folder: Path) -> None:
    (folder / "config.json").write_bytes(b"\xff\xfe{garbage")
    with pytest.raises(CheckpointFormatError, match="is not valid JSON"):
        tz.from_pretrained(folder)


@pytest.fixture()
def policy_folder(tmp_path: Path) -> Path:
    return tiny_policy().save_pretrained(tmp_path / "policy")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda c: c["kwargs"].update(action_dim="eight"),
            r"kwargs.action_dim: expected int, got 'eight' \(a str\)",
        ),
        (
            lambda c: c["kwargs"]["config"].update(chunk_sizee=8),
            r"unknown field 'kwargs.config.chunk_sizee' \(did you mean 'kwargs.config.chunk_size'\?\)",
        ),
        (
            lambda c: c["kwargs"]["config"].update(dim_model=32.5),
            r"kwargs.config.dim_model: expected int, got 32.5 \(a float\)",
        ),
        (
            lambda c: c["kwargs"]["preprocessor"].update(num_background_frames="fifty"),
            r"kwargs.preprocessor.num_background_frames: expected int, got 'fifty' \(a str\)",
        ),
        (lambda c: c["kwargs"].pop("state_dim") and None, r"kwargs has no \['state_dim'\]"),
        (lambda c: c["kwargs"].update(obs_encoder=7), r"kwargs.obs_encoder: expected dict"),
    ],
    ids=["action_dim", "unknown-config-field", "config-type", "preprocessor", "missing", "obs"],
)
def test_a_malformed_policy_config_names_the_field_and_type(
    policy_folder: Path, edit: Callable[[dict[str, Any]], Any], message: str
) -> None:
    config = _edit_config(policy_folder, edit)
    with pytest.raises(CheckpointFormatError, match=message) as info:
        ACTPolicy.from_pretrained(policy_folder)
    assert str(config) in str(info.value)


def test_a_truncated_upstream_pt_is_diagnosed_as_truncated(tmp_path: Path) -> None:
    state = tz.create_encoder("resnet18", **TINY).state_dict()
    full = tmp_path / "full.pt"
    torch.save(state, full)
    for name, data in [
        ("half.pt", full.read_bytes()[: full.stat().st_size // 2]),
        ("tail.pt", full.read_bytes()[:-64]),
        ("empty.pt", b""),
    ]:
        (tmp_path / name).write_bytes(data)
        with pytest.raises(CheckpointFormatError, match="truncated or damaged") as info:
            read_state_dict(tmp_path / name)
        assert str(tmp_path / name) in str(info.value)
        assert "beyond tensors" not in str(info.value)


def test_a_pickle_of_python_objects_is_still_refused_as_such(tmp_path: Path) -> None:
    torch.save({"w": torch.zeros(1), "cls": TimmCNNEncoder}, tmp_path / "obj.pt")
    with pytest.raises(CheckpointFormatError, match="pickles Python objects beyond tensors"):
        read_state_dict(tmp_path / "obj.pt")


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused_unless_allowed(folder: Path, bad: float) -> None:
    weights = folder / "model.safetensors"
    state = load_file(str(weights))
    key = "backbone.conv1.weight"
    state[key].view(-1)[:3] = bad
    save_file(state, str(weights))
    for load in _loaders(folder):
        with pytest.raises(CheckpointFormatError, match=rf"NaN/inf values: {key} \(3 of "):
            load()
    loaded = tz.from_pretrained(folder, allow_non_finite=True)
    assert not torch.isfinite(loaded.state_dict()[key]).all()
    assert not torch.isfinite(
        TimmCNNEncoder.from_pretrained(folder, allow_non_finite=True).state_dict()[key]
    ).all()
    enc = tz.create_encoder("resnet18", **TINY)
    enc.load_checkpoint(folder, allow_non_finite=True)
    assert not torch.isfinite(enc.state_dict()[key]).all()


def test_a_policy_with_nan_weights_is_refused(policy_folder: Path) -> None:
    weights = policy_folder / "model.safetensors"
    state = load_file(str(weights))
    key = next(k for k, v in state.items() if v.is_floating_point() and v.numel() > 1)
    state[key].view(-1)[0] = float("nan")
    save_file(state, str(weights))
    with pytest.raises(CheckpointFormatError, match=f"{weights}: 1 weight tensor"):
        ACTPolicy.from_pretrained(policy_folder)
    ACTPolicy.from_pretrained(policy_folder, allow_non_finite=True)


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=3)
    ),
    max_leaves=6,
)


@given(_JSON)
def test_check_value_accepts_exactly_the_declared_json_types(value: object) -> None:
    from tactile_zoo.hub.config_check import check_value

    def accepts(hint: Any) -> bool:
        try:
            check_value(value, hint, "f")
        except CheckpointFormatError as err:
            assert str(err).startswith("f")  # names the field
            return False
        return True

    def integral(v: object) -> bool:
        # The one checker coerces losslessly: 2.0 is an int, 2.5 and inf are not.
        if isinstance(v, float):
            return math.isfinite(v) and v.is_integer()
        return isinstance(v, int) and not isinstance(v, bool)

    is_int = integral(value)
    assert accepts(int) == is_int
    assert accepts(bool) == isinstance(value, bool)
    assert accepts(float) == (is_int or isinstance(value, float))
    assert accepts(str | None) == (value is None or isinstance(value, str))
    pair = isinstance(value, list) and len(value) == 2 and all(integral(v) for v in value)
    assert accepts(tuple[int, int]) == pair
    assert accepts(int | tuple[int, int]) == (is_int or pair)


@pytest.mark.parametrize("damage", ["weights", "config"])
def test_run_policy_names_a_damaged_policy_without_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    import yaml

    from tactile_zoo.cli import main
    from tests.act.tiny import station_policy

    folder = station_policy().save_pretrained(tmp_path / "policy")
    if damage == "weights":
        bad = folder / "model.safetensors"
        bad.write_bytes(bad.read_bytes()[:100])
    else:
        bad = _edit_config(folder, lambda c: c["kwargs"].update(action_dim="eight"))
    station = {"fake_sensors": True, "fake_arm": True, "cameras": {"front": ""}}
    cfg = {"station": {**station, "digits": {"left": "", "right": ""}}, "policy": "policy"}
    (tmp_path / "run.yaml").write_text(yaml.safe_dump({**cfg, "steps": 2}))
    assert main(["run-policy", str(tmp_path / "run.yaml")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "Traceback" not in err
