"""Make the LeRobot ACT fixtures by running LeRobot itself (outside the project).

Run with a Python that has LeRobot 0.4.4 installed (never a dependency of tactile_zoo)::

    /tmp/lerobot-venv/bin/python tests/goldens/lerobot_act/make_fixture.py

For each case it builds a seeded tiny LeRobot ``ACTPolicy`` with its pre/post-processors,
replaces the ResNet-18 backbone weights by the seeded rule of ``backbone_rule.py``, runs
LeRobot's own inference path on a seeded raw observation (images in [0, 1], state in dataset
units): ``preprocessor -> ACTPolicy.predict_action_chunk -> postprocessor``, and writes

    <case>/config.json, <case>/policy_{pre,post}processor*.{json,safetensors}
        exactly as LeRobot's save_pretrained writes them
    <case>/model.safetensors   LeRobot's weights without model.backbone.* (the rule makes them)
    <case>/io.safetensors      the inputs and LeRobot's unnormalised chunk ("action")
    backbone_shapes.json       LeRobot's backbone keys and shapes, the rule's input
    fixture.json               versions and what each case covers
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import lerobot  # noqa: E402
from backbone_rule import SEED, backbone_state  # noqa: E402
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature  # noqa: E402
from lerobot.policies.act.configuration_act import ACTConfig  # noqa: E402
from lerobot.policies.act.modeling_act import ACTPolicy  # noqa: E402
from lerobot.policies.act.processor_act import make_act_pre_post_processors  # noqa: E402

IMAGENET = {"mean": (0.485, 0.456, 0.406), "std": (0.229, 0.224, 0.225)}
BATCH = 2

# Two cases: LeRobot's defaults (post-norm, CVAE, MEAN_STD) on one camera, and the other
# options tactile_zoo represents (pre-norm, GELU, no CVAE, MIN_MAX state/action, temporal
# ensembling, two cameras of different sizes).
CASES = {
    "post_norm": {
        "cameras": {"top": (3, 64, 96)},
        "state_dim": 6,
        "action_dim": 5,
        "modes": {"STATE": NormalizationMode.MEAN_STD, "ACTION": NormalizationMode.MEAN_STD},
        "config": {
            "chunk_size": 10,
            "n_action_steps": 10,
            "dim_model": 32,
            "n_heads": 4,
            "dim_feedforward": 64,
            "n_encoder_layers": 2,
            "n_decoder_layers": 2,
            "n_vae_encoder_layers": 2,
            "latent_dim": 4,
        },
    },
    "pre_norm": {
        "cameras": {"left": (3, 64, 64), "right": (3, 32, 48)},
        "state_dim": 4,
        "action_dim": 3,
        "modes": {"STATE": NormalizationMode.MIN_MAX, "ACTION": NormalizationMode.MIN_MAX},
        "config": {
            "chunk_size": 6,
            "n_action_steps": 1,
            "temporal_ensemble_coeff": 0.01,
            "dim_model": 16,
            "n_heads": 2,
            "dim_feedforward": 24,
            "n_encoder_layers": 1,
            "n_decoder_layers": 1,
            "pre_norm": True,
            "feedforward_activation": "gelu",
            "use_vae": False,
            "latent_dim": 8,
        },
    },
}


def dataset_stats(case: dict, g: torch.Generator) -> dict[str, dict[str, torch.Tensor]]:
    """Camera stats = ImageNet's (LeRobot's training default, use_imagenet_stats=True);
    seeded state and action stats, with mean/std and min/max both present."""
    stats: dict[str, dict[str, torch.Tensor]] = {}
    for name in case["cameras"]:
        stats[f"observation.images.{name}"] = {
            k: torch.tensor(v).view(3, 1, 1) for k, v in IMAGENET.items()
        }
    for key, dim in (("observation.state", case["state_dim"]), ("action", case["action_dim"])):
        mean = torch.randn(dim, generator=g)
        std = 0.2 + torch.rand(dim, generator=g)
        stats[key] = {"mean": mean, "std": std, "min": mean - 2 * std, "max": mean + 2 * std}
    return stats


def make_case(name: str, case: dict) -> dict:
    out = HERE / name
    shutil.rmtree(out, ignore_errors=True)
    features = {
        f"observation.images.{cam}": PolicyFeature(FeatureType.VISUAL, shape)
        for cam, shape in case["cameras"].items()
    }
    features["observation.state"] = PolicyFeature(FeatureType.STATE, (case["state_dim"],))
    config = ACTConfig(
        input_features=features,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (case["action_dim"],))},
        normalization_mapping={"VISUAL": NormalizationMode.MEAN_STD, **case["modes"]},
        pretrained_backbone_weights=None,
        device="cpu",
        **case["config"],
    )
    torch.manual_seed(SEED)
    policy = ACTPolicy(config)
    shapes = {
        k: list(v.shape) for k, v in policy.state_dict().items() if k.startswith("model.backbone.")
    }
    missing, unexpected = policy.load_state_dict(backbone_state(shapes), strict=False)
    assert not unexpected and all(not k.startswith("model.backbone.") for k in missing)
    g = torch.Generator().manual_seed(SEED + 1)
    stats = dataset_stats(case, g)
    pre, post = make_act_pre_post_processors(config, stats)

    raw = {
        key: torch.rand(BATCH, *shape, generator=g)
        for key, shape in ((k, f.shape) for k, f in features.items())
        if key.startswith("observation.images.")
    }
    s = stats["observation.state"]
    raw["observation.state"] = s["mean"] + s["std"] * torch.randn(
        BATCH, case["state_dim"], generator=g
    )
    policy.eval()
    with torch.no_grad():
        chunk = post(policy.predict_action_chunk(pre(dict(raw))))

    policy.save_pretrained(out)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    weights = load_file(out / "model.safetensors")
    save_file(
        {k: v for k, v in weights.items() if not k.startswith("model.backbone.")},
        out / "model.safetensors",
        metadata={"format": "pt"},
    )
    save_file({**raw, "action": chunk.contiguous()}, out / "io.safetensors")
    (HERE / "backbone_shapes.json").write_text(json.dumps(shapes, indent=1, sort_keys=True) + "\n")
    return {
        "cameras": {k: list(v) for k, v in case["cameras"].items()},
        "state_dim": case["state_dim"],
        "action_dim": case["action_dim"],
        "normalization_mapping": {
            "VISUAL": "MEAN_STD",
            **{k: v.value for k, v in case["modes"].items()},
        },
        "config": case["config"],
    }


def main() -> None:
    torch.set_num_threads(1)
    cases = {name: make_case(name, case) for name, case in CASES.items()}
    manifest = {
        "made_by": "tests/goldens/lerobot_act/make_fixture.py",
        "lerobot": lerobot.__version__,
        "torch": torch.__version__,
        "backbone_seed": SEED,
        "batch": BATCH,
        "io": "io.safetensors: the raw observation (observation.images.<camera> (B, 3, H, W) in "
        "[0, 1], observation.state (B, S)) and action (B, chunk, A), LeRobot's chunk after its "
        "postprocessor",
        "cases": cases,
    }
    (HERE / "fixture.json").write_text(json.dumps(manifest, indent=1) + "\n")


if __name__ == "__main__":
    main()
