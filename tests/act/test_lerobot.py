"""LeRobot ACT checkpoints: same chunk as LeRobot on its own fixture, round trips, refusals.

The fixtures in tests/goldens/lerobot_act were written by LeRobot 0.4.4 itself
(``make_fixture.py``, see its README): every weight but the ResNet-18 backbone's, which both
sides regenerate from the seeded rule of ``backbone_rule.py``. Loading them into LeRobot
again, to check what ``to_lerobot`` writes, needs a Python with LeRobot
(``TACTILE_ZOO_LEROBOT_PYTHON``, default ``/tmp/lerobot-venv/bin/python``); that test skips
without one.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import shutil
import subprocess
from collections.abc import Callable
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from safetensors.torch import load_file, save_file

import tactile_zoo as tz
from tactile_zoo.act import ACTPolicy
from tactile_zoo.act.lerobot import (
    KEY_PREFIXES,
    LeRobotACT,
    from_lerobot,
    read_lerobot_act,
    state_dict_from_lerobot,
    state_dict_to_lerobot,
    to_lerobot,
)
from tactile_zoo.hub import CheckpointFormatError, CheckpointMismatchError
from tactile_zoo.observation import ObservationEncoder

from ..conftest import GOLDENS_DIR
from .tiny import tiny_config

pytestmark = pytest.mark.usefixtures("torch_single_thread")

FIXTURES = GOLDENS_DIR / "lerobot_act"
CASES = ("post_norm", "pre_norm")
#: The issue's bound: |chunk - LeRobot's chunk| <= 1e-4 of the action std, per dimension.
REL_TOL = 1e-4
LEROBOT_PYTHON = Path(os.environ.get("TACTILE_ZOO_LEROBOT_PYTHON", "/tmp/lerobot-venv/bin/python"))


def _rule() -> ModuleType:
    spec = importlib.util.spec_from_file_location("backbone_rule", FIXTURES / "backbone_rule.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Each fixture case as a complete LeRobot folder: the stored files + the rule's backbone."""
    backbone = _rule().backbone_state()
    out = {}
    for case in CASES:
        folder = tmp_path_factory.mktemp("lerobot") / case
        shutil.copytree(FIXTURES / case, folder)
        weights = load_file(folder / "model.safetensors")
        assert not any(k.startswith("model.backbone.") for k in weights)
        save_file({**weights, **backbone}, folder / "model.safetensors")
        out[case] = folder
    return out


@cache
def _io(case: str) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """The raw observation, LeRobot's chunk and the dataset action std of a case."""
    io = load_file(FIXTURES / case / "io.safetensors")
    chunk = io.pop("action")
    stats = load_file(
        FIXTURES / case / "policy_postprocessor_step_0_unnormalizer_processor.safetensors"
    )
    return io, chunk, stats["action.std"]


def _max_rel(chunk: torch.Tensor, case: str) -> float:
    _, expected, std = _io(case)
    return float(((chunk - expected).abs() / std).max())


# --------------------------------------------------------------------------- against LeRobot


@pytest.mark.parametrize("case", CASES)
def test_same_chunk_as_lerobot(folders: dict[str, Path], case: str) -> None:
    policy = from_lerobot(folders[case]).eval()
    inputs, expected, _ = _io(case)
    chunk = policy.predict_action_chunk(inputs)
    assert chunk.shape == expected.shape
    assert _max_rel(chunk, case) <= REL_TOL
    # The bound is tight enough to see the camera path: a 1% change of one backbone
    # convolution moves the chunk far outside it.
    with torch.no_grad():
        policy.obs_encoder.camera_encoder.backbone.layer4[1].conv2.weight.mul_(1.01)
    assert _max_rel(policy.predict_action_chunk(inputs), case) > 10 * REL_TOL


def test_loaded_config_and_layout(folders: dict[str, Path]) -> None:
    policy = from_lerobot(folders["pre_norm"])
    fixture = json.loads((FIXTURES / "fixture.json").read_text())["cases"]["pre_norm"]
    assert policy.obs_encoder.cameras == ("left", "right")
    assert policy.obs_encoder.tactile_encoder is None
    assert (policy.state_dim, policy.action_dim) == (fixture["state_dim"], fixture["action_dim"])
    cfg = policy.config
    assert (cfg.pre_norm, cfg.use_vae, cfg.feedforward_activation) == (True, False, "gelu")
    assert cfg.temporal_ensemble_coeff == 0.01 and cfg.n_action_steps == 1
    assert cfg.input_shapes == {
        "observation.images.left": (3, 64, 64),
        "observation.images.right": (3, 32, 48),
    }
    assert bool(policy.normalization_set)
    assert policy.obs_encoder.camera_encoder.weights_source is not None


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("case", CASES)
def test_round_trip_is_exact(folders: dict[str, Path], case: str, tmp_path: Path) -> None:
    first = from_lerobot(folders[case]).eval()
    written = to_lerobot(first, tmp_path / "out")
    second = from_lerobot(written).eval()
    assert second.config == first.config
    a, b = first.state_dict(), second.state_dict()
    assert a.keys() == b.keys()
    assert [k for k in a if not torch.equal(a[k], b[k])] == []
    inputs, _, _ = _io(case)
    assert torch.equal(first.predict_action_chunk(inputs), second.predict_action_chunk(inputs))


def test_round_trip_of_a_tactile_zoo_policy(tmp_path: Path) -> None:
    obs = tz.build(None, cameras=("wrist", "side"), dim=32, vision_pretrained=False)
    policy = ACTPolicy(tiny_config(temporal_ensemble_coeff=None), obs, 3, 5).eval()
    # Stds below the default std_floor are clipped by set_normalization; the floor is what is
    # written, and what must come back.
    policy.set_normalization(
        {
            "observation.state": {"mean": torch.randn(5), "std": torch.rand(5) * 0.02},
            "action": {"mean": torch.randn(3), "std": torch.rand(3) + 0.1},
        }
    )
    batch = {f"observation.images.{c}": torch.rand(2, 3, 32, 64) for c in ("wrist", "side")}
    batch["observation.state"] = torch.randn(2, 5)
    chunk = policy.predict_action_chunk(batch)  # records the camera sizes LeRobot's config needs
    back = from_lerobot(to_lerobot(policy, tmp_path / "lr")).eval()
    torch.testing.assert_close(back.predict_action_chunk(batch), chunk, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(back.state_std, policy.state_std, rtol=1e-6, atol=0)
    assert back.config.input_shapes == policy.config.input_shapes


@pytest.mark.skipif(not LEROBOT_PYTHON.is_file(), reason=f"no LeRobot Python at {LEROBOT_PYTHON}")
def test_lerobot_loads_what_to_lerobot_writes(folders: dict[str, Path], tmp_path: Path) -> None:
    args = []
    for case in CASES:
        written = to_lerobot(from_lerobot(folders[case]), tmp_path / case)
        args += [
            str(written),
            str(FIXTURES / case / "io.safetensors"),
            str(tmp_path / f"{case}.st"),
        ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    result = subprocess.run(
        [str(LEROBOT_PYTHON), str(FIXTURES / "lerobot_predict.py"), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    for case in CASES:
        assert _max_rel(load_file(tmp_path / f"{case}.st")["action"], case) <= REL_TOL


# --------------------------------------------------------------------------- key mapping


@cache
def _camera_only() -> ObservationEncoder:
    """One vision-only encoder (camera "top", D = 32) shared by the policies that only need
    its keys; a module may sit in several policies."""
    return tz.build(None, cameras=("top",), dim=32, vision_pretrained=False)


@settings(max_examples=6, deadline=None)
@given(
    use_vae=st.booleans(),
    pre_norm=st.booleans(),
    layers=st.tuples(st.integers(1, 2), st.integers(1, 2), st.integers(1, 2)),
)
def test_every_key_maps_both_ways(
    use_vae: bool, pre_norm: bool, layers: tuple[int, int, int]
) -> None:
    config = tiny_config(
        use_vae=use_vae,
        pre_norm=pre_norm,
        n_encoder_layers=layers[0],
        n_decoder_layers=layers[1],
        n_vae_encoder_layers=layers[2],
    )
    own = ACTPolicy(config, _camera_only(), 3, 4).state_dict()
    theirs = state_dict_to_lerobot(own, config)
    assert all(k.startswith("model.") for k in theirs)
    assert ("model.vae_encoder_pos_enc" in theirs) == use_vae
    assert any(".multihead_attn." in k for k in theirs) and not any(
        ".cross_attn." in k for k in theirs
    )
    back = state_dict_from_lerobot(theirs, config)
    buffers = {"state_mean", "state_std", "action_mean", "action_std", "normalization_set"}
    assert back.keys() == own.keys() - buffers
    assert all(torch.equal(back[k], own[k]) for k in back)


def test_key_table_has_one_entry_per_prefix() -> None:
    for side in (0, 1):
        names = [pair[side] for pair in KEY_PREFIXES]
        assert len(set(names)) == len(names)


# --------------------------------------------------------------------------- refusals


def _edited(folder: Path, tmp_path: Path, edit: Callable[[Path], None]) -> Path:
    """A copy of ``folder``'s small files (no weights: the refusals come before them)."""
    out = tmp_path / "edited"
    shutil.copytree(folder, out, ignore=shutil.ignore_patterns("model.safetensors"))
    edit(out)
    return out


def _json_edit(name: str, change: Callable[[dict[str, Any]], None]) -> Callable[[Path], None]:
    def edit(folder: Path) -> None:
        values = json.loads((folder / name).read_text())
        change(values)
        (folder / name).write_text(json.dumps(values))

    return edit


def _set(**values: Any) -> Callable[[dict[str, Any]], None]:
    return lambda cfg: cfg.update(values)


def _add_feature(key: str, kind: str, shape: list[int]) -> Callable[[dict[str, Any]], None]:
    return lambda cfg: cfg["input_features"].update({key: {"type": kind, "shape": shape}})


def _rename_feature(old: str, new: str) -> Callable[[dict[str, Any]], None]:
    return lambda cfg: cfg["input_features"].update({new: cfg["input_features"].pop(old)})


def _drop_feature(key: str) -> Callable[[dict[str, Any]], None]:
    return lambda cfg: cfg["input_features"].pop(key)


CONFIG_REFUSALS = [
    (_set(vision_backbone="efficientnet_b0"), "'vision_backbone'"),
    (_set(replace_final_stride_with_dilation=True), "'replace_final_stride_with_dilation'"),
    (_set(n_obs_steps=2), "'n_obs_steps'"),
    (_set(type="diffusion"), "'type'"),
    (_set(use_peft=True), "'use_peft'"),
    (_set(feedforward_activation="glu"), "'feedforward_activation'"),
    (_set(new_lerobot_field=1), "new_lerobot_field"),
    (_add_feature("observation.environment_state", "ENV", [4]), "observation.environment_state"),
    (_rename_feature("observation.images.top", "observation.image"), "observation.image"),
    (_drop_feature("observation.state"), "'observation.state'"),
]


@pytest.mark.parametrize(("change", "named"), CONFIG_REFUSALS)
def test_unrepresentable_config_is_refused_by_name(
    folders: dict[str, Path], tmp_path: Path, change: Callable[[dict[str, Any]], None], named: str
) -> None:
    folder = _edited(folders["post_norm"], tmp_path, _json_edit("config.json", change))
    with pytest.raises(CheckpointFormatError, match="config.json") as err:
        from_lerobot(folder)
    assert named in str(err.value)


def _non_imagenet(folder: Path) -> None:
    path = folder / "policy_preprocessor_step_3_normalizer_processor.safetensors"
    stats = load_file(path)
    stats["observation.images.top.mean"] = torch.full((3, 1, 1), 0.5)
    save_file(stats, path)


def _other_training_actions(folder: Path) -> None:
    path = folder / "policy_preprocessor_step_3_normalizer_processor.safetensors"
    stats = load_file(path)
    stats["action.mean"] = stats["action.mean"] + 1.0
    save_file(stats, path)


def _visual_identity(pipeline: dict[str, Any]) -> None:
    pipeline["steps"][3]["config"]["norm_map"]["VISUAL"] = "IDENTITY"


def _step(index: int, **changes: Any) -> Callable[[dict[str, Any]], None]:
    return lambda pipeline: pipeline["steps"][index].update(changes)


PROCESSOR_REFUSALS = [
    (_non_imagenet, "camera 'observation.images.top'"),
    (_other_training_actions, "action statistics"),
    (_json_edit("policy_preprocessor.json", _visual_identity), "VISUAL mode IDENTITY"),
    (
        _json_edit("policy_preprocessor.json", _step(0, registry_name="tokenizer_processor")),
        "'tokenizer_processor'",
    ),
    (
        _json_edit("policy_preprocessor.json", _step(0, config={"rename_map": {"a": "b"}})),
        "renames observations",
    ),
    (
        _json_edit("policy_postprocessor.json", _step(0, registry_name="device_processor")),
        "one unnormalizer_processor",
    ),
]


@pytest.mark.parametrize(("edit", "named"), PROCESSOR_REFUSALS)
def test_unrepresentable_processors_are_refused(
    folders: dict[str, Path], tmp_path: Path, edit: Callable[[Path], None], named: str
) -> None:
    with pytest.raises(CheckpointFormatError) as err:
        from_lerobot(_edited(folders["post_norm"], tmp_path, edit))
    assert named in str(err.value)


def test_missing_file_lists_what_the_folder_has(folders: dict[str, Path], tmp_path: Path) -> None:
    folder = _edited(
        folders["post_norm"], tmp_path, lambda f: (f / "policy_preprocessor.json").unlink()
    )
    with pytest.raises(FileNotFoundError, match="policy_preprocessor.json") as err:
        from_lerobot(folder)
    assert "policy_postprocessor.json" in str(err.value)  # part of what the folder has


@cache
def _checkpoint(folder: Path) -> LeRobotACT:
    return read_lerobot_act(folder)


def _load_weights(checkpoint: LeRobotACT, weights: dict[str, torch.Tensor]) -> None:
    edited = dataclasses.replace(checkpoint, weights=weights)
    policy = ACTPolicy(edited.config, edited.build_obs_encoder(), **edited.dims)
    edited.load_into(policy)


def test_every_lerobot_key_is_mapped_or_named(folders: dict[str, Path]) -> None:
    checkpoint = _checkpoint(folders["post_norm"])
    extra = {**checkpoint.weights, "model.new_head.weight": torch.zeros(2)}
    with pytest.raises(CheckpointMismatchError, match="model.new_head.weight"):
        _load_weights(checkpoint, extra)
    missing = {k: v for k, v in checkpoint.weights.items() if k != "query_pos"}
    with pytest.raises(CheckpointMismatchError, match="missing key.*query_pos"):
        _load_weights(checkpoint, missing)


def test_checkpoint_with_normalisation_inside_is_pointed_at_the_migration() -> None:
    weights = {"normalize_inputs.buffer_observation_state.mean": torch.zeros(3)}
    with pytest.raises(CheckpointFormatError, match="migrate_policy_normalization"):
        state_dict_from_lerobot(weights, tiny_config())


def test_hub_repository_is_read_file_by_file(
    folders: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    asked: list[tuple[str, str, str | None]] = []

    def fake_download(repo: str, name: str, *, revision: str | None, cache_dir: object) -> Path:
        asked.append((repo, name, revision))
        return folders["pre_norm"] / name

    monkeypatch.setattr("tactile_zoo.act.lerobot.hub_download", fake_download)
    policy = from_lerobot("someone/act_policy", revision="abc123")
    assert policy.obs_encoder.cameras == ("left", "right")
    assert {name for _, name, _ in asked} == {
        "config.json",
        "model.safetensors",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
        "policy_preprocessor_step_3_normalizer_processor.safetensors",
        "policy_postprocessor_step_0_unnormalizer_processor.safetensors",
    }
    assert {(repo, rev) for repo, _, rev in asked} == {("someone/act_policy", "abc123")}


# --------------------------------------------------------------------------- to_lerobot refusals


def _vision_policy(**overrides: Any) -> ACTPolicy:
    return ACTPolicy(tiny_config(**overrides), _camera_only(), 3, 4)


def test_to_lerobot_refuses_what_lerobot_cannot_hold(tmp_path: Path) -> None:
    tactile = tz.build(
        "resnet18",
        cameras=("top",),
        dim=32,
        vision_pretrained=False,
        encoder_kwargs={"img_size": (32, 32)},
    )
    policy = ACTPolicy(tiny_config(), tactile, 3, 4)
    with pytest.raises(ValueError, match="tactile sensors"):
        to_lerobot(policy, tmp_path / "a")
    with pytest.raises(ValueError, match="action_mode"):
        to_lerobot(_vision_policy(action_mode="delta"), tmp_path / "b")
    with pytest.raises(ValueError, match="image size of cameras \\['top'\\]"):
        to_lerobot(_vision_policy(), tmp_path / "c")
    fused = _vision_policy(input_shapes={"observation.images.top": (3, 32, 32)})
    with pytest.raises(RuntimeError, match="fused_for_inference"):
        to_lerobot(fused.fused_for_inference(), tmp_path / "d")
    assert not any((tmp_path / name).exists() for name in "abcd")


def test_fixture_stays_small() -> None:
    total = sum(p.stat().st_size for p in FIXTURES.rglob("*") if p.is_file())
    assert total < 2_000_000, f"tests/goldens/lerobot_act holds {total} bytes"
