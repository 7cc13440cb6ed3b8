"""LeRobot's ACT as a timing peer, run by the LeRobot venv's Python (imports torch + lerobot only).

    /path/to/lerobot-venv/bin/python benchmarks/lerobot_peer.py

Reads one JSON command per line on stdin and answers one JSON line on stdout, so the suite can
interleave its own rounds with LeRobot's while each side lives in its own environment:

- ``{"cmd": "setup", "kind": "select" | "train", "frame_hw": [H, W], "images": 4, "batch": B,
  "chunk": 120, "state_dim": 8, "action_dim": 8, "threads": N}`` -> ``{"id": i, "gflop": g}``
- ``{"cmd": "time", "id": i, "repeats": n, "warmup": w}`` -> ``{"times_ms": [...]}`` (``w``
  untimed calls first, default 0)
- ``{"cmd": "info"}`` -> ``{"torch": ..., "lerobot": ...}``;  ``{"cmd": "quit"}`` ends it.

``select``: ``ACTPolicy.select_action`` (eval, temporal ensembling 0.01) on one observation of
``images`` 3 x H x W cameras (ResNet-18 each, random weights) and the state. ``train``: one
training step as ``lerobot-train`` runs it: forward (CVAE on), backward, gradient clipping at
the optimiser preset's ``grad_clip_norm`` and ``torch.optim.AdamW`` with the config's preset
(its default implementation), on a batch of ``B`` windows.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from typing import Any

import torch


def _flops(fn: Callable[[], object]) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return int(counter.get_total_flops())


def setup(spec: dict[str, Any]) -> tuple[Callable[[], object], int]:
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    if spec.get("threads"):
        torch.set_num_threads(int(spec["threads"]))
    h, w = spec["frame_hw"]
    s, a, k, b = spec["state_dim"], spec["action_dim"], spec["chunk"], spec["batch"]
    names = [f"observation.images.cam{i}" for i in range(spec["images"])]
    features = {n: PolicyFeature(type=FeatureType.VISUAL, shape=(3, h, w)) for n in names}
    features["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(s,))
    config = ACTConfig(
        input_features=features,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(a,))},
        chunk_size=k,
        n_action_steps=1,
        temporal_ensemble_coeff=0.01 if spec["kind"] == "select" else None,
        pretrained_backbone_weights=None,
        device="cpu",
        **spec.get("overrides", {}),
    )
    g = torch.Generator().manual_seed(1)
    policy = ACTPolicy(config)
    batch = {n: torch.rand(b, 3, h, w, generator=g) for n in names}
    batch["observation.state"] = torch.randn(b, s, generator=g)
    if spec["kind"] == "select":
        policy.eval()
        policy.reset()
        with torch.no_grad():
            flops = _flops(lambda: policy.predict_action_chunk(batch))
        return (lambda: policy.select_action(batch)), flops
    batch["action"] = torch.randn(b, k, a, generator=g)
    batch["action_is_pad"] = torch.zeros(b, k, dtype=torch.bool)
    policy.train()
    preset = config.get_optimizer_preset()
    optimizer = preset.build(policy.get_optim_params())

    def step() -> None:
        loss, _ = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), preset.grad_clip_norm)
        optimizer.step()
        optimizer.zero_grad()

    def forward_backward() -> None:
        loss, _ = policy.forward(batch)
        loss.backward()
        optimizer.zero_grad()

    return step, _flops(forward_backward)


def main() -> int:
    steps: list[Callable[[], object]] = []
    for line in sys.stdin:
        msg = json.loads(line)
        cmd = msg["cmd"]
        if cmd == "quit":
            break
        if cmd == "info":
            import lerobot

            out: dict[str, Any] = {
                "torch": torch.__version__,
                "lerobot": getattr(lerobot, "__version__", "unknown"),
            }
        elif cmd == "setup":
            step, flops = setup(msg)
            steps.append(step)
            out = {"id": len(steps) - 1, "gflop": flops / 1e9}
        elif cmd == "time":
            step = steps[msg["id"]]
            for _ in range(msg.get("warmup", 0)):
                step()
            times = []
            for _ in range(msg["repeats"]):
                start = time.perf_counter()
                step()
                times.append((time.perf_counter() - start) * 1e3)
            out = {"times_ms": times}
        else:
            out = {"error": f"unknown command {cmd!r}"}
        sys.stdout.write(json.dumps(out) + "\n")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
