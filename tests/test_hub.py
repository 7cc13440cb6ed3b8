from __future__ import annotations

import json
import os
import stat
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file
from torch import nn

import tactile_zoo as tz
from tactile_zoo.encoders.resnet import RESNET18_WEIGHTS, TimmCNNConfig, TimmCNNEncoder
from tactile_zoo.encoders.sarl import SARL_DEFAULTS, SARLEncoder
from tactile_zoo.fusion.concat import ConcatConfig, ConcatFusion
from tactile_zoo.hub import (
    CheckpointConfigError,
    CheckpointFormatError,
    CheckpointMismatchError,
    PretrainedMixin,
    hub_repo_id,
    read_state_dict,
    resolve_weight_source,
)

from .hf_cache import lay_hf_cache

TINY = {"img_size": (64, 64)}


def _upstream_resnet_state(encoder: TimmCNNEncoder) -> dict[str, torch.Tensor]:
    """The encoder's weights in timm/torchvision layout (bare keys, with a classifier)."""
    state = {k.removeprefix("backbone."): v.clone() for k, v in encoder.state_dict().items()}
    state["fc.weight"] = torch.randn(1000, 512)
    state["fc.bias"] = torch.randn(1000)
    return state


def _perturbed(module: nn.Module) -> nn.Module:
    with torch.no_grad():
        for p in module.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    return module


def test_encoder_round_trip_gives_identical_outputs(tmp_path: Path) -> None:
    enc = _perturbed(tz.create_encoder("resnet18", **TINY)).eval()
    enc.save_pretrained(tmp_path / "enc")
    cfg = json.loads((tmp_path / "enc" / "config.json").read_text())
    assert cfg["kind"] == "encoder" and cfg["name"] == "resnet18"
    assert cfg["kwargs"] == {"img_size": [64, 64]}
    x = torch.rand(2, 3, 64, 64)
    for loaded in (
        tz.from_pretrained(tmp_path / "enc"),
        TimmCNNEncoder.from_pretrained(tmp_path / "enc"),
        tz.from_pretrained(tmp_path / "enc" / "model.safetensors"),
        tz.create_encoder("resnet18", checkpoint=tmp_path / "enc", **TINY),
    ):
        loaded.eval()
        assert torch.equal(loaded(x), enc(x))


def test_observation_encoder_round_trip(tmp_path: Path) -> None:
    model = _perturbed(
        tz.build("resnet18", cameras=("wrist",), encoder_kwargs=TINY, vision_pretrained=False)
    ).eval()
    model.save_pretrained(tmp_path / "obs")
    loaded = tz.ObservationEncoder.from_pretrained(tmp_path / "obs").eval()
    obs = {
        "observation.images.wrist": torch.rand(1, 3, 64, 64),
        "observation.tactile.left": torch.rand(1, 3, 64, 64),
        "observation.tactile.right": torch.rand(1, 3, 64, 64),
    }
    a, pa = model(obs)
    b, pb = loaded(obs)
    assert torch.equal(a, b) and torch.equal(pa, pb)
    with pytest.raises(TypeError, match="not a TimmCNNEncoder"):
        TimmCNNEncoder.from_pretrained(tmp_path / "obs")


def _saved(tmp_path: Path, mutate) -> Path:
    enc = tz.create_encoder("resnet18", **TINY)
    folder = enc.save_pretrained(tmp_path / "enc")
    state = load_file(str(folder / "model.safetensors"))
    mutate(state)
    save_file(state, str(folder / "model.safetensors"))
    return folder


def test_strict_loading_fails_on_missing_key(tmp_path: Path) -> None:
    folder = _saved(tmp_path, lambda s: s.pop("backbone.conv1.weight"))
    with pytest.raises(CheckpointMismatchError, match=r"1 missing key\(s\): backbone.conv1.weight"):
        tz.from_pretrained(folder)


def test_strict_loading_fails_on_unexpected_key(tmp_path: Path) -> None:
    folder = _saved(tmp_path, lambda s: s.__setitem__("backbone.extra.weight", torch.zeros(3)))
    with pytest.raises(
        CheckpointMismatchError, match=r"unexpected key\(s\): backbone.extra.weight"
    ):
        tz.from_pretrained(folder)


def test_strict_loading_fails_on_shape_mismatch(tmp_path: Path) -> None:
    folder = _saved(
        tmp_path, lambda s: s.__setitem__("backbone.conv1.weight", torch.zeros(64, 3, 3, 3))
    )
    with pytest.raises(
        CheckpointMismatchError,
        match=r"backbone.conv1.weight: checkpoint \(64, 3, 3, 3\) vs model \(64, 3, 7, 7\)",
    ):
        tz.from_pretrained(folder)


def test_non_strict_loading_loads_the_rest(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    folder = _saved(tmp_path, lambda s: s.pop("backbone.conv1.weight"))
    tz.from_pretrained(folder, strict=False)
    assert "missing" in caplog.text


def test_upstream_pth_and_lightning_layouts_load_through_key_mapping(tmp_path: Path) -> None:
    source = _perturbed(tz.create_encoder("resnet18", **TINY)).eval()
    state = _upstream_resnet_state(source)
    torch.save(state, tmp_path / "plain.pth")
    torch.save({"state_dict": state}, tmp_path / "wrapped.ckpt")
    save_file(state, str(tmp_path / "bare.safetensors"))
    x = torch.rand(1, 3, 64, 64)
    for name in ("plain.pth", "wrapped.ckpt", "bare.safetensors"):
        enc = tz.create_encoder("resnet18", checkpoint=tmp_path / name, **TINY).eval()
        assert torch.equal(enc(x), source(x)), name


class _NotATensor:
    pass


def test_pickles_with_python_objects_are_refused(tmp_path: Path) -> None:
    torch.save(
        {"state_dict": {"w": torch.zeros(1)}, "optimizer": _NotATensor()}, tmp_path / "bad.ckpt"
    )
    with pytest.raises(CheckpointFormatError, match="weights_only=True"):
        read_state_dict(tmp_path / "bad.ckpt")


def test_missing_files_are_reported(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        tz.create_encoder("resnet18", checkpoint=tmp_path / "nope.pth")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="config.json"):
        tz.from_pretrained(tmp_path / "empty")


def test_pretrained_resolves_pinned_revision_from_offline_cache(hf_offline_cache: Path) -> None:
    source = _perturbed(tz.create_encoder("resnet18")).eval()
    blob = hf_offline_cache / "upstream.safetensors"
    save_file(_upstream_resnet_state(source), str(blob))
    lay_hf_cache(
        hf_offline_cache,
        RESNET18_WEIGHTS.repo_id,
        {"model.safetensors": blob},
        revision=RESNET18_WEIGHTS.revision,
    )
    enc = tz.create_encoder("resnet18", pretrained=True, cache_dir=hf_offline_cache).eval()
    x = torch.rand(1, 3, 64, 64)
    assert torch.equal(enc(x), source(x))
    obs_encoder = tz.build(None, vision_pretrained=True, cache_dir=str(hf_offline_cache))
    assert torch.equal(
        obs_encoder.camera_encoder.backbone.conv1.weight, source.backbone.conv1.weight
    )


def test_pretrained_without_cache_fails_clearly(hf_offline_cache: Path) -> None:
    with pytest.raises(FileNotFoundError, match="timm/resnet18.tv_in1k"):
        tz.create_encoder("resnet18", pretrained=True, cache_dir=hf_offline_cache)


def test_from_pretrained_hub_id_with_revision(tmp_path: Path, hf_offline_cache: Path) -> None:
    enc = _perturbed(tz.create_encoder("resnet18", **TINY)).eval()
    folder = enc.save_pretrained(tmp_path / "enc")
    files = {
        "config.json": folder / "config.json",
        "model.safetensors": folder / "model.safetensors",
    }
    sha = "a" * 40
    lay_hf_cache(hf_offline_cache, "lab/tactile-resnet", files, revision=sha)
    x = torch.rand(1, 3, 64, 64)
    for revision in (None, sha):
        loaded = tz.from_pretrained(
            "lab/tactile-resnet", revision=revision, cache_dir=hf_offline_cache
        ).eval()
        assert torch.equal(loaded(x), enc(x))
    with pytest.raises(FileNotFoundError, match="revision " + "b" * 40):
        tz.from_pretrained("lab/tactile-resnet", revision="b" * 40, cache_dir=hf_offline_cache)


# --------------------------------------------------------------------------- class-path configs


@pytest.mark.parametrize(
    "make",
    [
        lambda: TimmCNNEncoder(TimmCNNConfig(img_size=(64, 64))),
        # A subclass that inherits its parent's constructor records its own class.
        lambda: SARLEncoder(replace(SARL_DEFAULTS, img_size=(64, 64))),
    ],
)
def test_directly_constructed_encoder_round_trips(tmp_path: Path, make) -> None:
    enc = _perturbed(make()).eval()
    enc.save_pretrained(tmp_path / "enc")
    cfg = json.loads((tmp_path / "enc" / "config.json").read_text())
    cls = type(enc)
    assert cfg["kind"] == "class" and cfg["name"] == f"{cls.__module__}.{cls.__name__}"
    assert cfg["kwargs"]["config"]["img_size"] == [64, 64]
    x = torch.rand(2, 3, 64, 64)
    for loaded in (tz.from_pretrained(tmp_path / "enc"), cls.from_pretrained(tmp_path / "enc")):
        assert type(loaded) is cls and loaded.config == enc.config
        assert torch.equal(loaded.eval()(x), enc(x))


def test_directly_constructed_observation_encoder_nests_its_components(tmp_path: Path) -> None:
    model = tz.ObservationEncoder(
        cameras=("wrist",),
        tactile_sensors=("left",),
        dim=64,
        tactile_encoder=TimmCNNEncoder(TimmCNNConfig(img_size=(64, 64))),
        fusion=tz.create_fusion("film", dim=64, tactile_dim=512, num_tactile_sensors=1),
    )
    _perturbed(model).eval().save_pretrained(tmp_path / "obs")
    kwargs = json.loads((tmp_path / "obs" / "config.json").read_text())["kwargs"]
    assert kwargs["tactile_encoder"]["__component__"]["kind"] == "class"
    assert kwargs["fusion"]["__component__"]["kind"] == "fusion"
    loaded = tz.ObservationEncoder.from_pretrained(tmp_path / "obs").eval()
    obs = {
        "observation.images.wrist": torch.rand(1, 3, 64, 64),
        "observation.tactile.left": torch.rand(1, 3, 64, 64),
        "observation.gripper_closed": torch.tensor([True]),
    }
    assert torch.equal(loaded(obs)[0], model(obs)[0])


def _with_class(tmp_path: Path, name: str) -> Path:
    folder = ConcatFusion(ConcatConfig(dim=8, tactile_dim=8)).save_pretrained(tmp_path / "f")
    cfg = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**cfg, "name": name}))
    return folder


@pytest.mark.parametrize(
    "name, message",
    [
        ("this.Zen", "only tactile_zoo classes"),
        ("tactile_zoo", "only tactile_zoo classes"),
        ("tactile_zoo._private.Thing", "only tactile_zoo classes"),
        ("tactile_zoo.no_such_module.Thing", "No module named"),
        ("tactile_zoo.hub.load_state_dict_strict", "not a tactile_zoo component class"),
        ("tactile_zoo.fusion.concat.ConcatConfig", "not a tactile_zoo component class"),
        # Defined elsewhere and only imported there: the class must live where the path says.
        ("tactile_zoo.fusion.concat.FusionBase", "not a tactile_zoo component class"),
    ],
)
def test_class_paths_outside_tactile_zoo_components_are_refused(
    tmp_path: Path, name: str, message: str
) -> None:
    with pytest.raises(CheckpointFormatError, match=message):
        tz.from_pretrained(_with_class(tmp_path, name))
    assert "this" not in sys.modules  # nothing outside tactile_zoo was imported


def test_unknown_kind_is_a_format_error(tmp_path: Path) -> None:
    folder = _with_class(tmp_path, "x")
    cfg = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**cfg, "kind": "gadget"}))
    with pytest.raises(CheckpointFormatError, match="unknown component kind 'gadget'"):
        tz.from_pretrained(folder)


class _OutsideComponent(PretrainedMixin, nn.Linear):
    pass


def test_classes_outside_tactile_zoo_refuse_to_save(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="only tactile_zoo classes load by class path"):
        _OutsideComponent(2, 2).save_pretrained(tmp_path / "x")
    assert not (tmp_path / "x").exists()


# --------------------------------------------------------------------------- saved folders rebuild


def test_a_saved_folder_rebuilds_from_its_own_config(tmp_path: Path) -> None:
    # ResNet weights load at any image size, so without the folder's config a SARL saved at
    # 64 px would silently come back at the default 224 px.
    enc = _perturbed(tz.create_encoder("sarl", img_size=(64, 64))).eval()
    enc.save_pretrained(tmp_path / "sarl")
    for checkpoint in (tmp_path / "sarl", tmp_path / "sarl" / "model.safetensors"):
        loaded = tz.create_encoder("sarl", checkpoint=checkpoint).eval()
        assert loaded.input_spec.size == (64, 64)
        x = torch.rand(1, 3, 64, 64)
        assert torch.equal(loaded(x), enc(x))
    # Repeating the folder's value is fine, in any spelling the config accepts.
    assert tz.create_encoder("sarl", checkpoint=tmp_path / "sarl", img_size=64).config.img_size
    # The rebuilt module saves the whole config again.
    tz.create_encoder("sarl", checkpoint=tmp_path / "sarl").save_pretrained(tmp_path / "again")
    assert tz.create_encoder("sarl", checkpoint=tmp_path / "again").input_spec.size == (64, 64)


@pytest.mark.parametrize("override", [{"img_size": 224}, {"freeze_bn": True}])
def test_an_override_contradicting_the_folder_names_the_field(
    tmp_path: Path, override: dict
) -> None:
    tz.create_encoder("sarl", img_size=(64, 64)).save_pretrained(tmp_path / "sarl")
    field = next(iter(override))
    with pytest.raises(CheckpointConfigError, match=rf"{field}: folder .*, this module"):
        tz.create_encoder("sarl", checkpoint=tmp_path / "sarl", **override)


def test_a_module_built_at_the_default_against_a_non_default_folder_is_refused(
    tmp_path: Path,
) -> None:
    # The folder's config lists only its overrides; the comparison includes the defaults.
    tz.create_encoder("resnet18").save_pretrained(tmp_path / "default")
    with pytest.raises(CheckpointConfigError, match=r"img_size: folder \[224, 224\]"):
        tz.create_encoder("resnet18", **TINY).load_checkpoint(tmp_path / "default")
    # strict=False loads anyway, with a warning.
    tz.create_encoder("resnet18", **TINY).load_checkpoint(tmp_path / "default", strict=False)


@pytest.mark.parametrize(
    "saved, loaded, match",
    [
        ("clip_t", "clip_r", "holds the fusion 'clip_t', not the fusion 'clip_r'"),
        ("concat", "film", "holds the fusion 'concat', not the fusion 'film'"),
    ],
)
def test_a_fusion_loaded_under_another_name_is_an_error(
    tmp_path: Path, saved: str, loaded: str, match: str
) -> None:
    folder = tz.create_fusion(saved, dim=8, tactile_dim=8).save_pretrained(tmp_path / "f")
    with pytest.raises(CheckpointConfigError, match=match):
        tz.create_fusion(loaded, dim=8, tactile_dim=8, checkpoint=folder)
    # The direct load refuses too (it used to warn and load).
    module = tz.create_fusion(loaded, dim=8, tactile_dim=8)
    with pytest.raises(CheckpointConfigError, match=match):
        module.load_checkpoint(folder)


def test_an_encoder_folder_is_no_checkpoint_for_another_encoder(tmp_path: Path) -> None:
    tz.create_encoder("sarl", **TINY).save_pretrained(tmp_path / "sarl")
    with pytest.raises(CheckpointConfigError, match=r"create_encoder\('sarl', checkpoint=\.\.\.\)"):
        tz.create_encoder("resnet18", checkpoint=tmp_path / "sarl")
    obs = tz.build("resnet18", cameras=("wrist",), encoder_kwargs=TINY, vision_pretrained=False)
    obs.save_pretrained(tmp_path / "obs")
    with pytest.raises(CheckpointConfigError, match="observation_encoder"):
        tz.create_encoder("resnet18", checkpoint=tmp_path / "obs")


def test_a_fusion_folder_rebuilds_its_widths_in_build(tmp_path: Path) -> None:
    encoder = tz.create_encoder("resnet18", **TINY)
    fusion = _perturbed(tz.create_fusion("clip_t", dim=64, tactile_dim=512))
    fusion.save_pretrained(tmp_path / "fusion")
    encoder.save_pretrained(tmp_path / "encoder")
    # The documented CLIP-T build: neither encoder_kwargs nor dim repeated.
    obs = tz.build(
        "resnet18",
        "clip_t",
        cameras=("wrist",),
        vision_pretrained=False,
        tactile_checkpoint=str(tmp_path / "encoder"),
        fusion_kwargs={"checkpoint": tmp_path / "fusion"},
    )
    assert obs.dim == 64 and obs.tactile_encoder.input_spec.size == (64, 64)
    assert torch.equal(obs.fusion.proj.weight, fusion.proj.weight)
    # The saved observation encoder records the configs, not the checkpoint paths.
    obs.save_pretrained(tmp_path / "obs")
    kwargs = json.loads((tmp_path / "obs" / "config.json").read_text())["kwargs"]
    assert kwargs["encoder_kwargs"] == {"img_size": [64, 64]} and kwargs["fusion_kwargs"] == {}
    again = tz.from_pretrained(tmp_path / "obs")
    assert again.dim == 64 and torch.equal(again.fusion.proj.weight, fusion.proj.weight)
    # An explicit dim that contradicts the folder names the field.
    with pytest.raises(CheckpointConfigError, match="dim: folder 64, this module 512"):
        tz.build(
            "resnet18",
            "clip_t",
            dim=512,
            vision_pretrained=False,
            fusion_kwargs={"checkpoint": tmp_path / "fusion"},
        )


# --------------------------------------------------------------------------- offline and paths


def _not_cached_message_parts() -> list[str]:
    w = RESNET18_WEIGHTS
    return [w.repo_id, "model.safetensors", w.revision, f"hf download {w.repo_id}"]


def test_offline_without_the_file_fails_at_once_naming_file_and_revision(
    hf_offline_cache: Path,
) -> None:
    with pytest.raises(FileNotFoundError) as err:
        resolve_weight_source(RESNET18_WEIGHTS, cache_dir=hf_offline_cache)
    message = str(err.value)
    for part in [*_not_cached_message_parts(), "HF_HUB_OFFLINE", str(hf_offline_cache)]:
        assert part in message, part


def test_an_unreachable_hub_fails_at_once_without_retries(
    hf_offline_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import huggingface_hub.constants as hf_constants

    # Online mode, but the endpoint refuses connections: huggingface_hub alone retries ~25 s.
    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", False)
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setattr(hf_constants, "ENDPOINT", "http://127.0.0.1:9")
    monkeypatch.setattr(
        hf_constants,
        "HUGGINGFACE_CO_URL_TEMPLATE",
        "http://127.0.0.1:9/{repo_id}/resolve/{revision}/{filename}",
    )
    start = time.monotonic()
    with pytest.raises(FileNotFoundError) as err:
        resolve_weight_source(RESNET18_WEIGHTS, cache_dir=hf_offline_cache)
    assert time.monotonic() - start < 5
    message = str(err.value)
    for part in [*_not_cached_message_parts(), "cannot be reached"]:
        assert part in message, part


def test_a_cached_pinned_file_needs_no_request(
    hf_offline_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import huggingface_hub.constants as hf_constants

    blob = hf_offline_cache / "w.safetensors"
    save_file({"x": torch.zeros(1)}, str(blob))
    lay_hf_cache(
        hf_offline_cache,
        RESNET18_WEIGHTS.repo_id,
        {"model.safetensors": blob},
        revision=RESNET18_WEIGHTS.revision,
    )
    # Online, with an endpoint that would fail any request.
    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", False)
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setattr(hf_constants, "ENDPOINT", "http://127.0.0.1:9")
    path = resolve_weight_source(RESNET18_WEIGHTS, cache_dir=hf_offline_cache)
    assert path.read_bytes() == blob.read_bytes()


@pytest.mark.parametrize(
    "text", ["runs/obs", "./obs", "../runs/obs", "~/no-such-tactile-zoo-run", "a/b/c", "obs"]
)
def test_a_missing_local_path_is_file_not_found_at_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, text: str
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / "obs_1").mkdir(parents=True)

    def no_hub(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"a hub request for the local path {text!r}")

    monkeypatch.setattr("tactile_zoo.hub.pretrained.hub_download", no_hub)
    with pytest.raises(FileNotFoundError, match="no such local folder or file"):
        tz.from_pretrained(text)


def test_missing_run_folder_message_suggests_the_close_name_and_the_hub_prefix(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / "obs_1").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="'obs_1'.*'hf-hub:runs/obs'"):
        tz.from_pretrained("runs/obs")


def test_an_org_name_that_is_no_local_path_says_it_was_read_as_a_hub_id(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, hf_offline_cache: Path
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match="'nowhere/obs' is no local path, so it was read"):
        tz.from_pretrained("nowhere/obs", cache_dir=hf_offline_cache)


def test_hub_ids_are_explicit() -> None:
    assert hub_repo_id("lab/tactile-resnet") == "lab/tactile-resnet"
    assert hub_repo_id("hf-hub:lab/tactile-resnet") == "lab/tactile-resnet"
    for local in (Path("lab/tactile-resnet"), "./lab/x", "/abs/x", "~/x", "a/b/c", "lab/w.pth"):
        assert hub_repo_id(local) is None, local
    with pytest.raises(ValueError, match="hf-hub:org/name"):
        hub_repo_id("hf-hub:just-a-name")


def test_hf_hub_prefix_loads_from_the_hub(tmp_path: Path, hf_offline_cache: Path) -> None:
    enc = _perturbed(tz.create_encoder("resnet18", **TINY)).eval()
    folder = enc.save_pretrained(tmp_path / "enc")
    files = {n: folder / n for n in ("config.json", "model.safetensors")}
    lay_hf_cache(hf_offline_cache, "lab/tactile-resnet", files)
    loaded = tz.from_pretrained("hf-hub:lab/tactile-resnet", cache_dir=hf_offline_cache).eval()
    x = torch.rand(1, 3, 64, 64)
    assert torch.equal(loaded(x), enc(x))


def test_saved_files_get_the_usual_umask_permissions(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        folder = tz.create_fusion("concat", dim=8, tactile_dim=8).save_pretrained(tmp_path / "f")
    finally:
        os.umask(old)
    for name in ("model.safetensors", "config.json"):
        assert stat.S_IMODE((folder / name).stat().st_mode) == 0o644, name


def test_the_hub_package_init_only_re_exports() -> None:
    # Logic lives in named modules (pretrained, state_dict, download); __init__ imports them.
    import ast

    init = Path(tz.hub.__file__)
    tree = ast.parse(init.read_text())
    kinds = {type(node).__name__ for node in tree.body}
    assert kinds <= {"Expr", "ImportFrom", "Assign"}, kinds
    assert all(
        isinstance(n, ast.ImportFrom) and n.level == 1
        for n in tree.body
        if "Import" in type(n).__name__
    )
    # Nothing public is defined elsewhere only to be re-exported under an older name.
    assert "CONFIG_NAME" not in tz.hub.__all__ and "WEIGHTS_NAME" not in tz.hub.__all__
