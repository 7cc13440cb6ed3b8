"""Does a trained policy's tactile encoder carry the contact force? A held-out ridge probe.

A learned touch policy that presses harder on a higher board (docs/sim.md, "Wipe with the
stain fixed") either does not see the force or does not act on it. This probe tells the two
apart: it embeds the DIGIT frames of labelled episodes with the policy's own tactile encoder
(the trained weights, taken out of an ACT export) and with the same architecture at random
weights, keeps the frames in contact (``--min-force``), joins both sensors' pooled features
per frame, and fits a ridge probe of the force split by episode
(:func:`tactile_zoo.sim.audit.ridge_probe`), over several split seeds.

    tactile-zoo sim record --task Wipe --task-option jitter=0 --seed 10000 --episodes 8 \
        --camera-hw 48 64 --out DEMOS --labels DEMOS/labels.csv
    PYTHONPATH=src python benchmarks/sim_policy_touch_probe.py --policy RUN/resnet18_concat/export \
        --episodes DEMOS --labels DEMOS/labels.csv --background-frames 10 --out probe.json

The frames go through the encoder's own preprocessing (:func:`embed_episodes`, the encoder's
input spec and a background of ``--background-frames`` leading frames), which is what the
analysis commands use; ``--background-frames`` should be the policy's.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from tactile_zoo.analysis.embeddings import FrameEmbeddings


def _per_frame(emb: FrameEmbeddings, force: dict[tuple[str, int], float]) -> tuple[np.ndarray, ...]:
    """Both sensors' pooled features side by side, the force and the episode of each frame
    that every sensor saw and the labels name."""
    rows: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    for i, (ep, sensor, frame) in enumerate(zip(emb.episode, emb.sensor, emb.frame, strict=True)):
        rows.setdefault((ep, int(frame)), {})[sensor] = emb.pooled[i]
    sensors = sorted({s for r in rows.values() for s in r})
    keys = [k for k, r in sorted(rows.items()) if len(r) == len(sensors) and k in force]
    x = np.stack([np.concatenate([rows[k][s] for s in sensors]) for k in keys])
    y = np.array([force[k] for k in keys])
    episodes = sorted({k[0] for k in keys})
    groups = np.array([episodes.index(k[0]) for k in keys])
    return x, y, groups


def _random_like(encoder: torch.nn.Module, seed: int) -> torch.nn.Module:
    """The same architecture (its saved config) at fresh random weights, seeded: the baseline
    the analysis commands use (:func:`load_encoder` with ``seed``)."""
    from tactile_zoo.analysis.embeddings import load_encoder
    from tactile_zoo.hub import PretrainedMixin

    if not isinstance(encoder, PretrainedMixin):
        raise TypeError(f"{type(encoder).__name__}: not a saved component, no config to rebuild")
    with tempfile.TemporaryDirectory() as tmp:
        encoder.save_pretrained(tmp)
        return load_encoder(tmp, seed=seed)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", type=Path, required=True, help="an ACT export folder")
    parser.add_argument("--episodes", type=Path, required=True)
    parser.add_argument("--labels", type=Path, required=True)
    parser.add_argument("--label", default="task_force", help="the labels file's force column")
    parser.add_argument("--background-frames", type=int, default=10)
    parser.add_argument("--min-force", type=float, default=0.5)
    parser.add_argument("--split-seeds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    from tactile_zoo.act.policy import ACTPolicy
    from tactile_zoo.analysis.embeddings import embed_episodes
    from tactile_zoo.analysis.paper import read_labels
    from tactile_zoo.sim.audit import ridge_probe

    policy = ACTPolicy.from_pretrained(args.policy)
    # None for a vision-only policy (torch's stubs type a submodule as Module | Tensor).
    trained = getattr(policy.obs_encoder, "tactile_encoder", None)
    if not isinstance(trained, torch.nn.Module):
        raise SystemExit(f"{args.policy}: the policy has no tactile encoder")
    labels = read_labels(args.labels)
    if args.label not in labels:
        raise SystemExit(f"{args.labels}: no column {args.label!r}; it has {sorted(labels)}")
    report: dict[str, object] = {"command": " ".join(sys.argv), "label": args.label}
    for name, encoder in (("trained", trained), ("random", _random_like(trained, 0))):
        emb = embed_episodes(encoder, args.episodes, num_background_frames=args.background_frames)
        x, y, groups = _per_frame(emb, labels[args.label])
        keep = y > args.min_force
        r2 = [
            ridge_probe(x[keep], y[keep], groups[keep], seed=s).r2 for s in range(args.split_seeds)
        ]
        report[name] = {
            "frames": int(keep.sum()),
            "episodes": int(len(set(groups[keep]))),
            "force_range": [float(y[keep].min()), float(y[keep].max())],
            "force_std": float(y[keep].std()),
            "r2": r2,
            "r2_mean": float(np.mean(r2)),
            # One split whose held-out episodes the probe extrapolates to can sink the mean.
            "r2_median": float(np.median(r2)),
            "r2_min": float(np.min(r2)),
        }
        sys.stdout.write(
            f"{name:8s} {int(keep.sum())} frames in contact: R^2 mean {np.mean(r2):.3f}, "
            f"median {np.median(r2):.3f}, min {np.min(r2):.3f} over {args.split_seeds} splits\n"
        )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
