"""The eval-mode default path against the plain fp32 path, bf16 and LeRobot; bf16 action drift.

    python benchmarks/default_path.py [--encoder resnet18] [--fusion concat] [--repeats 20]
        [--rounds 4] [--lerobot] [--actions PATTERN] [--threads N] [--out results.json]

``select_action`` of the study's policy (two cameras and two DIGITs at 240x320, 8-D state, chunk
120, temporal ensembling 0.01; inputs and policy from ``policy_step.py``), interleaved round by
round so that load changes on a shared machine hit every variant alike:

- ``default``: ``policy.eval()`` and nothing else (the cached, self-checked deployment copy);
- ``plain``: the same weights with ``policy.fast_inference = False`` (no folding, NCHW);
- ``bf16``: ``policy.fused_for_inference(dtype=torch.bfloat16)``;
- ``lerobot`` (``--lerobot``): LeRobot's ``ACTPolicy.select_action`` on the same four images.

Reported: median / min milliseconds, the ratios (``plain / default``, ``lerobot / ours``), the
matmul peaks and fractions of them, and whether this machine has the oneDNN bf16 patch-conv bug
(``tactile_zoo.layers.patchify.bf16_patch_conv_broken``). ``--actions PATTERN`` also measures,
per matching encoder at full size, the bf16 copy's largest action deviation from the plain fp32
path in normalised units (``|a_bf16 - a_fp32| / action_std``), the quantity the self-check bounds
by 1e-2.
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import statistics
import sys
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import tactile_zoo as tz  # noqa: E402
from policy_step import (  # noqa: E402  (a sibling script, importable once its folder is on the path)
    Timer,
    build_policy,
    lerobot_step,
    matmul_peak,
    step_flops,
    study_batch,
)
from tactile_zoo.layers.patchify import (  # noqa: E402
    bf16_conv_relative_error,
    bf16_patch_conv_broken,
    cpu_supports_bf16,
)


def bf16_action_drift(encoder: str, fusion: str) -> dict[str, Any]:
    """Largest normalised deviation of the bf16 copy's chunk from the plain fp32 chunk."""
    policy = build_policy(encoder, fusion)
    batch = study_batch(policy, torch.Generator().manual_seed(1))
    policy.fast_inference = False
    reference = policy.predict_action_chunk(batch)
    low = policy.fused_for_inference(dtype=torch.bfloat16)
    low.fast_inference = False  # the bf16 computation itself, not a fallback
    drift = ((low.predict_action_chunk(batch) - reference) / policy.action_std).abs().max()
    policy.fast_inference = True
    policy.predict_action_chunk(batch)
    default = policy.predict_action_chunk(batch)
    fp32_drift = ((default - reference) / policy.action_std).abs().max()
    return {
        "encoder": encoder,
        "bf16_max_abs_action_diff_normalised": float(f"{float(drift):.3g}"),
        "default_path_max_abs_action_diff_normalised": float(f"{float(fp32_drift):.3g}"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--encoder", default="resnet18")
    parser.add_argument("--fusion", default="concat")
    parser.add_argument("--repeats", type=int, default=20, help="timed steps per variant")
    parser.add_argument("--rounds", type=int, default=4, help="interleaved rounds")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps per round")
    parser.add_argument("--lerobot", action="store_true", help="time LeRobot's ACT alongside")
    parser.add_argument("--no-bf16", action="store_true", help="skip the bf16 copy")
    parser.add_argument("--actions", default=None, help="fnmatch of encoders for bf16 drift")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--out", help="also write the JSON here")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    use_bf16 = not args.no_bf16 and cpu_supports_bf16()
    peaks = {"fp32": matmul_peak(torch.float32)}
    if use_bf16:
        peaks["bf16"] = matmul_peak(torch.bfloat16)

    policy = build_policy(args.encoder, args.fusion)
    batch = study_batch(policy, torch.Generator().manual_seed(1))
    plain = copy.deepcopy(policy)
    plain.fast_inference = False
    plain.requires_grad_(False)  # FlopCounterMode's module tracker trips on leaf parameters
    flops = step_flops(lambda: plain.predict_action_chunk(batch))
    timers: dict[str, Timer] = {
        "default": Timer(lambda: policy.select_action_from_batch(batch), nullcontext),
        "plain": Timer(lambda: plain.select_action_from_batch(batch), nullcontext),
    }
    if use_bf16:
        low = policy.fused_for_inference(dtype=torch.bfloat16)
        timers["bf16"] = Timer(lambda: low.select_action_from_batch(batch), nullcontext)
    lerobot_flops = None
    if args.lerobot:
        found = lerobot_step(torch.Generator().manual_seed(1))
        if found is not None:
            step, lerobot_flops = found
            timers["lerobot"] = Timer(step, nullcontext)
    per_round = max(1, args.repeats // max(1, args.rounds))
    for _ in range(max(1, args.rounds)):
        for timer in timers.values():
            timer.run(per_round, args.warmup)

    results: dict[str, Any] = {}
    for name, timer in timers.items():
        peak = peaks["bf16" if name == "bf16" else "fp32"]
        results[name] = timer.summary(lerobot_flops if name == "lerobot" else flops, peak)
    median = {name: statistics.median(t.times) for name, t in timers.items()}
    ratios = {"plain_over_default": round(median["plain"] / median["default"], 2)}
    if "bf16" in median:
        ratios["default_over_bf16"] = round(median["default"] / median["bf16"], 2)
    if "lerobot" in median:
        for name in ("default", "plain", "bf16"):
            if name in median:
                ratios[f"lerobot_over_{name}"] = round(median["lerobot"] / median[name], 2)
    status = policy._default_path
    report: dict[str, Any] = {
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "matmul_peak_gflop_per_s": {k: round(v, 1) for k, v in peaks.items()},
            "bf16_patch_conv_broken": bf16_patch_conv_broken(),
            "bf16_patch_conv_relative_error": (
                round(bf16_conv_relative_error(), 4) if cpu_supports_bf16() else None
            ),
        },
        "policy": {"encoder": args.encoder, "fusion": args.fusion, "gflop": round(flops / 1e9, 2)},
        "default_path_status": getattr(status, "status", None),
        "default_path_self_check_deviation": getattr(status, "last_deviation", None),
        "select_action": results,
        "ratios": ratios,
    }
    if args.actions and use_bf16:
        report["bf16_actions"] = [
            bf16_action_drift(name, args.fusion) for name in tz.list_encoders(args.actions)
        ]
    text = json.dumps(report, indent=2)
    sys.stdout.write(text + "\n")
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
