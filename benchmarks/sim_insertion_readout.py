"""Where the plug's offset gets lost on its way from the DIGIT frames to a learned policy's actions.

Two measurements on recorded Insertion demos (``tactile-zoo sim record`` or
``benchmarks/sim_experiment.py``), each held-out episode labelled with the touch expert's own
estimate of the offset (:class:`~tactile_zoo.sim.experts.InsertExpert`: the imprint's centroid,
0.05 mm from the true offset) at ``--label-frame``:

- **Is it in the tactile tokens?** A ridge probe (fit on ``--train`` episodes, scored on
  ``--heldout``) of the offset from a ResNet-18 tactile encoder's layer-4 tokens at
  ``--frame``: the tokens kept in place (flattened) and averaged over the grid (what attention
  without positions could read). For each ``--policy`` its trained encoder, and a randomly
  initialised one.
- **Does the policy act on it?** Open loop, each policy's predicted chunk at ``--frame`` against
  the expert's actions at the chunk's last frame, across held-out episodes, on the joint whose
  target varies most across them (the correction): slope 1 follows the expert, 0 ignores
  the offset. ``corr`` is their correlation.
- **Where is the policy's error?** Its mean error over the chunk (in action stds) against the
  recorded actions, per start frame, over ``--error-episodes`` held-out demos.

    PYTHONPATH=src python benchmarks/sim_insertion_readout.py --train run/demos \
        --heldout run/heldout --policy run/resnet18_concat/export --out readout.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")


def expert_offsets(paths: list[Path], frame: int, background: int) -> Any:
    """The touch expert's offset estimate (mm) per episode from its frame ``frame``."""
    import h5py
    import numpy as np

    from tactile_zoo.constants import H5_TACTILE_GROUP
    from tactile_zoo.sim.experts import IMPRINT_SIGNS, InsertExpert, imprint_shift

    out = []
    for path in paths:
        with h5py.File(path, "r") as f:
            stacks = {s: f[f"{H5_TACTILE_GROUP}/{s}"] for s in IMPRINT_SIGNS}
            blank = {s: v[:background].astype(np.float32).mean(axis=0) for s, v in stacks.items()}
            shift = imprint_shift({s: v[frame] for s, v in stacks.items()}, blank)
        if shift is None:
            raise ValueError(f"{path}: a gel shows no imprint at frame {frame}")
        out.append(shift * InsertExpert.GAIN * 1e3)
    return np.asarray(out)


def model_inputs(ds: Any, frame: int) -> list[dict]:
    """Each episode's frame ``frame`` of the policy's dataset (see ``policy_dataset``), batch
    of 1."""
    import torch

    return [
        {k: v[None] if isinstance(v, torch.Tensor) else v for k, v in ds[e, frame].items()}
        for e in range(ds.num_episodes)
    ]


def ridge_r2(x_train: Any, y_train: Any, x_test: Any, y_test: Any, lam: float) -> float:
    import numpy as np

    mu, sd = x_train.mean(0), x_train.std(0) + 1e-6
    a, b = (x_train - mu) / sd, (x_test - mu) / sd
    w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (y_train - y_train.mean()))
    pred = b @ w + y_train.mean()
    return float(1 - ((pred - y_test) ** 2).mean() / y_test.var())


def token_probe(
    encoder: Any,
    train: list[dict],
    test: list[dict],
    y_train: Any,
    y_test: Any,
    sensors: tuple[str, ...],
) -> dict[str, float]:
    import numpy as np
    import torch

    from tactile_zoo.constants import TACTILE_PREFIX

    def tokens(batches: list[dict]) -> Any:
        with torch.no_grad():
            return np.stack(
                [
                    torch.cat([encoder(b[TACTILE_PREFIX + s]) for s in sensors], dim=1)[0].numpy()
                    for b in batches
                ]
            )

    tr, te = tokens(train), tokens(test)  # (E, sensors * tokens, D)
    out = {}
    for lam in (10.0, 1000.0):
        out[f"flat_lambda{lam:g}"] = ridge_r2(
            tr.reshape(len(tr), -1), y_train, te.reshape(len(te), -1), y_test, lam
        )
        out[f"mean_lambda{lam:g}"] = ridge_r2(tr.mean(1), y_train, te.mean(1), y_test, lam)
    return {k: round(v, 3) for k, v in out.items()}


def open_loop(policy: Any, inputs: list[dict], paths: list[Path], frame: int) -> dict[str, Any]:
    import h5py
    import numpy as np
    import torch

    k = policy.config.chunk_size
    preds, truth = [], []
    for batch, path in zip(inputs, paths, strict=True):
        with torch.inference_mode():
            chunk = policy.predict_action_chunk(batch)[0].numpy()
        with h5py.File(path, "r") as f:
            end = min(frame + k, int(f.attrs["num_frames"])) - 1
            truth.append(f["action"][end])
        preds.append(chunk[end - frame])
    p, t = np.asarray(preds), np.asarray(truth)
    j = int(t.std(0).argmax())
    return {
        "joint": j,
        "expert_std_mrad": round(float(t[:, j].std()) * 1e3, 2),
        "slope": round(float(np.polyfit(t[:, j], p[:, j], 1)[0]), 3),
        "corr": round(float(np.corrcoef(t[:, j], p[:, j])[0, 1]), 3),
    }


def error_by_frame(policy: Any, ds: Any, every: int = 10) -> dict:
    """Mean |predicted - recorded| absolute chunk, in action stds, per start frame (the demos'
    frames ``every`` apart from the first after the idle start): where the policy's error is."""
    import h5py
    import numpy as np
    import torch

    out = {}
    std = policy.action_std.reshape(-1)
    k = policy.config.chunk_size
    recorded = []
    for path in ds.paths:
        with h5py.File(path, "r") as f:
            recorded.append(torch.from_numpy(np.asarray(f["action"][:], np.float32)))
    for frame in range(50, int(ds.episode_lengths.min()) - 1, every):
        errs = []
        for batch, rec in zip(model_inputs(ds, frame), recorded, strict=True):
            with torch.inference_mode():
                pred = policy.predict_action_chunk(batch)[0]
            rec = rec[frame : frame + k]
            errs.append(((pred[: len(rec)] - rec).abs() / std).mean().item())
        out[frame] = round(float(np.mean(errs)), 3)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=Path, required=True, help="episodes the probe fits on")
    parser.add_argument("--heldout", type=Path, required=True, help="episodes it is scored on")
    parser.add_argument(
        "--policy", type=Path, nargs="*", default=[], help="saved ACTPolicy folders"
    )
    parser.add_argument(
        "--frame", type=int, default=85, help="decision frame (before the correction)"
    )
    parser.add_argument("--label-frame", type=int, default=100, help="frame of the offset label")
    parser.add_argument("--max-train", type=int, default=60)
    parser.add_argument(
        "--background", type=int, default=10, help="blank frames of the expert's offset labels"
    )
    parser.add_argument(
        "--error-episodes", type=int, default=6, help="held-out demos of the error map (0: none)"
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    import torch

    from tactile_zoo.act import ACTPolicy
    from tactile_zoo.data import list_episodes
    from tactile_zoo.encoders.resnet import TimmCNNConfig, TimmCNNEncoder
    from tactile_zoo.training.act import policy_dataset

    torch.manual_seed(0)
    train = list_episodes(args.train)[: args.max_train]
    test = list_episodes(args.heldout)
    y_train = expert_offsets(train, args.label_frame, args.background)
    y_test = expert_offsets(test, args.label_frame, args.background)
    report: dict[str, Any] = {
        "settings": {
            k: [str(p) for p in v] if isinstance(v, list) else str(v) if isinstance(v, Path) else v
            for k, v in vars(args).items()
        },
        "offset_std_mm": round(float(y_test.std()), 3),
        "policies": {},
    }
    random_done = False
    for folder in args.policy:
        policy = ACTPolicy.from_pretrained(folder).eval()
        tr_in = model_inputs(policy_dataset(policy, train), args.frame)
        te_in = model_inputs(policy_dataset(policy, test), args.frame)
        row: dict[str, Any] = {"open_loop": open_loop(policy, te_in, test, args.frame)}
        if args.error_episodes:
            row["error_by_frame"] = error_by_frame(
                policy, policy_dataset(policy, test[: args.error_episodes])
            )
        enc = policy.obs_encoder.tactile_encoder
        if enc is not None:
            sensors = tuple(policy.tactile_sensors)
            row["tokens_trained"] = token_probe(enc, tr_in, te_in, y_train, y_test, sensors)
            if not random_done:
                fresh = TimmCNNEncoder(TimmCNNConfig(**{**vars(enc.config)})).eval()
                report["tokens_random_init"] = token_probe(
                    fresh, tr_in, te_in, y_train, y_test, sensors
                )
                random_done = True
        report["policies"][str(folder)] = row
        sys.stderr.write(json.dumps({str(folder): row}) + "\n")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")
    sys.stdout.write(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
