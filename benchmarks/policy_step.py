"""Median ``ACTPolicy.select_action`` latency (temporal ensembling on) for the study's inputs.

    python benchmarks/policy_step.py [--pattern "*"] [--fusion concat] [--repeats 20] [--bf16]
        [--no-fuse] [--threads N] [--lerobot] [--out results.json]

Inputs per step: two RGB cameras (wrist, side) and two DIGITs at 240x320, an 8-D state, chunk
120, ensembling coefficient 0.01. Every registered tactile encoder is measured with the chosen
fusion; the ResNet-18 tactile encoder is built for 240x320 frames (as the cameras), the others
take their model-ready size (``input_spec``). Reported per encoder: median and min step latency
in fp32 and (``--bf16``) under bf16 autocast, the step's FLOPs counted by
``torch.utils.flop_counter.FlopCounterMode`` (2 per multiply-accumulate), achieved GFLOP/s and
the fraction of this machine's matmul peak, measured here with large fp32 / bf16 matmuls, and
the bf16 actions' max deviation from fp32 in normalised units (``|a_bf16 - a_fp32| / std``).

By default the policy runs as deployed: ``fused_for_inference()`` (frozen BatchNorm folded into
the convolutions, channels_last weights), ``torch.inference_mode`` inside ``select_action``, one
backbone call for both cameras and one for both tactile sensors; bf16 uses
``fused_for_inference(dtype=torch.bfloat16)`` (weights cast once, autocast inside, decoder and
head in fp32). ``--no-fuse`` measures the plain policy (bf16: under an outer autocast). ``--lerobot`` also times LeRobot's ``ACTPolicy.select_action`` on the identical
four images (all four as cameras, ResNet-18 each), interleaved with ours round by round so load
changes on a shared machine hit both alike; it needs ``lerobot`` importable.

Timings on a shared CPU are noisy: compare runs only on the same machine and load.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode
from tqdm import tqdm

import tactile_zoo as tz
from tactile_zoo.act import ACTConfig, ACTPolicy

CAMERAS = ("wrist", "side")
SENSORS = ("left", "right")
FRAME_HW = (240, 320)
STATE_DIM = ACTION_DIM = 8
# Encoders that accept any input size get the DIGIT frame size, like the cameras.
SIZE_OVERRIDES: dict[str, dict[str, Any]] = {"resnet18": {"img_size": FRAME_HW}}


def matmul_peak(
    dtype: torch.dtype, n: int = 2048, repeats: int = 6, device: str | torch.device = "cpu"
) -> float:
    """Best GFLOP/s of an ``n x n`` by ``n x n`` matmul in ``dtype`` on ``device``."""
    a = torch.randn(n, n, dtype=dtype, device=device)
    b = torch.randn(n, n, dtype=dtype, device=device)
    sync = torch.cuda.synchronize if a.is_cuda else (lambda: None)
    best = float("inf")
    with torch.inference_mode():
        a @ b
        sync()
        for _ in range(repeats):
            start = time.perf_counter()
            a @ b
            sync()
            best = min(best, time.perf_counter() - start)
    return 2 * n**3 / best / 1e9


def study_batch(policy: ACTPolicy, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """One observation: cameras (1, 3, 240, 320) in [0, 1], model-ready tactile frames, state."""
    batch = {
        f"observation.images.{c}": torch.rand(1, 3, *FRAME_HW, generator=generator) for c in CAMERAS
    }
    tactile = policy.obs_encoder.tactile_encoder
    if tactile is not None:
        spec = tactile.input_spec
        for s in SENSORS:
            batch[f"observation.tactile.{s}"] = torch.rand(
                1, spec.channels, *spec.size, generator=generator
            )
    batch["observation.gripper_closed"] = torch.ones(1, dtype=torch.bool)
    batch["observation.state"] = torch.randn(1, STATE_DIM, generator=generator)
    return batch


def build_policy(encoder: str, fusion: str) -> ACTPolicy:
    """The study's policy (random weights, random normalisation statistics)."""
    obs = tz.build(
        encoder,
        fusion,
        cameras=CAMERAS,
        tactile_sensors=SENSORS,
        vision_pretrained=False,  # random weights time the same
        encoder_kwargs=SIZE_OVERRIDES.get(encoder, {}),
    )
    policy = ACTPolicy(ACTConfig(), obs, action_dim=ACTION_DIM, state_dim=STATE_DIM)
    g = torch.Generator().manual_seed(0)
    policy.set_normalization(
        {
            "observation.state": {
                "mean": torch.randn(STATE_DIM, generator=g),
                "std": torch.rand(STATE_DIM, generator=g) + 0.5,
            },
            "action": {
                "mean": torch.randn(ACTION_DIM, generator=g),
                "std": torch.rand(ACTION_DIM, generator=g) + 0.5,
            },
        }
    )
    return policy.eval()


def _cpu_flash_attention_flops(query_shape, key_shape, value_shape, *args, **kwargs) -> int:
    """FLOPs of CPU fused attention, which FlopCounterMode does not count by itself:
    ``Q K^T`` and ``P V``, 2 FLOPs per multiply-accumulate each."""
    b, h, nq, d = query_shape
    nk, dv = key_shape[-2], value_shape[-1]
    return 2 * b * h * nq * nk * d + 2 * b * h * nq * nk * dv


def step_flops(step: Callable[[], object]) -> int:
    """FLOPs of one call of ``step`` (matmuls, convolutions, attention)."""
    mapping = {}
    cpu_flash = getattr(torch.ops.aten, "_scaled_dot_product_flash_attention_for_cpu", None)
    if cpu_flash is not None:
        mapping[cpu_flash] = _cpu_flash_attention_flops
    counter = FlopCounterMode(display=False, custom_mapping=mapping)
    with counter:
        step()
    return int(counter.get_total_flops())


class Timer:
    """Runs a step function in rounds and keeps every latency in milliseconds."""

    def __init__(self, step: Callable[[], object], context: Callable[[], AbstractContextManager]):
        self.step = step
        self.context = context
        self.times: list[float] = []

    def run(self, repeats: int, warmup: int) -> None:
        # One context per round, as a rollout loop enters autocast once around its steps.
        with self.context():
            for _ in range(warmup):
                self.step()
            for _ in range(repeats):
                start = time.perf_counter()
                self.step()
                self.times.append((time.perf_counter() - start) * 1e3)

    def summary(self, flops: int, peak: float) -> dict[str, float]:
        median = statistics.median(self.times)
        return {
            "median_ms": round(median, 2),
            "min_ms": round(min(self.times), 2),
            "steps": len(self.times),
            "gflop_per_s": round(flops / median / 1e6, 1),
            "fraction_of_peak": round(flops / median / 1e6 / peak, 3),
        }


def lerobot_step(generator: torch.Generator) -> tuple[Callable[[], object], int] | None:
    """LeRobot's ACTPolicy.select_action on the same four 240x320 images, or None."""
    try:
        from lerobot.configs.types import FeatureType, PolicyFeature
        from lerobot.policies.act.configuration_act import ACTConfig as LeRobotACTConfig
        from lerobot.policies.act.modeling_act import ACTPolicy as LeRobotACTPolicy
    except ImportError as err:
        sys.stderr.write(f"lerobot not importable ({err}); skipping the side-by-side baseline\n")
        return None
    names = [f"observation.images.{n}" for n in (*CAMERAS, *SENSORS)]
    features = {n: PolicyFeature(type=FeatureType.VISUAL, shape=(3, *FRAME_HW)) for n in names}
    features["observation.state"] = PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,))
    config = LeRobotACTConfig(
        input_features=features,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))},
        chunk_size=120,
        n_action_steps=1,
        temporal_ensemble_coeff=0.01,
        pretrained_backbone_weights=None,
        device="cpu",
    )
    policy = LeRobotACTPolicy(config).eval()
    batch = {n: torch.rand(1, 3, *FRAME_HW, generator=generator) for n in names}
    batch["observation.state"] = torch.randn(1, STATE_DIM, generator=generator)
    policy.reset()
    flops = step_flops(lambda: policy.predict_action_chunk(batch))
    return (lambda: policy.select_action(batch)), flops


def measure(
    encoder: str | None,
    args: argparse.Namespace,
    peaks: dict[str, float],
    baseline: Timer | None,
) -> dict[str, Any]:
    policy = build_policy(encoder, args.fusion)  # type: ignore[arg-type]
    runner = policy if args.no_fuse else policy.fused_for_inference()
    batch = study_batch(runner, torch.Generator().manual_seed(1))

    def autocast_bf16() -> AbstractContextManager:
        return torch.autocast("cpu", dtype=torch.bfloat16)

    flops = step_flops(lambda: runner.predict_action_chunk(batch))
    ours = Timer(lambda: runner.select_action_from_batch(batch), nullcontext)
    ours_bf16 = None
    if args.bf16:
        if args.no_fuse:
            # Plain policy under autocast (weights re-cast at every step).
            low, low_context = policy, autocast_bf16
        else:
            # Weights cast to bf16 once; the copy enters autocast itself.
            low, low_context = policy.fused_for_inference(dtype=torch.bfloat16), nullcontext
        ours_bf16 = Timer(lambda: low.select_action_from_batch(batch), low_context)
    rounds = max(1, args.rounds)
    per_round = max(1, args.repeats // rounds)
    for _ in range(rounds):
        for timer in (ours, baseline, ours_bf16):
            if timer is not None:
                timer.run(per_round, args.warmup)

    record: dict[str, Any] = {
        "encoder": encoder or "vision_only",
        "fusion": args.fusion if encoder else None,
        "fused_for_inference": not args.no_fuse,
        "inputs": {k: list(v.shape) for k, v in batch.items()},
        "observation_tokens": sum(
            s.stop - s.start for s in runner.obs_encoder.token_groups.values()
        ),
        "params": sum(p.numel() for p in policy.parameters()),
        "gflop": round(flops / 1e9, 2),
        "fp32": ours.summary(flops, peaks["fp32"]),
    }
    if ours_bf16 is not None:
        reference = runner.predict_action_chunk(batch)
        with low_context():
            low_chunk = low.predict_action_chunk(batch)
        deviation = ((low_chunk.float() - reference) / runner.action_std).abs().max()
        record["bf16"] = ours_bf16.summary(flops, peaks["bf16"])
        record["bf16"]["max_abs_action_diff_normalised"] = float(f"{float(deviation):.3g}")
    if baseline is not None:
        lerobot_median = statistics.median(baseline.times[-per_round * rounds :])
        record["speedup_vs_lerobot_fp32"] = round(lerobot_median / record["fp32"]["median_ms"], 2)
        if ours_bf16 is not None:
            record["bf16_speedup_vs_lerobot_fp32"] = round(
                lerobot_median / record["bf16"]["median_ms"], 2
            )
    return record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--pattern", default="*", help="fnmatch filter on encoder names")
    parser.add_argument("--vision-only", action="store_true", help="also measure no tactile")
    parser.add_argument("--fusion", default="concat")
    parser.add_argument("--repeats", type=int, default=20, help="timed steps per variant")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds per variant")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps per round")
    parser.add_argument("--bf16", action="store_true", help="also measure bf16 autocast")
    parser.add_argument("--no-fuse", action="store_true", help="skip fused_for_inference()")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    parser.add_argument("--lerobot", action="store_true", help="time LeRobot's ACT alongside")
    parser.add_argument("--out", help="also write the JSON here")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    peaks = {"fp32": matmul_peak(torch.float32)}
    if args.bf16:
        peaks["bf16"] = matmul_peak(torch.bfloat16)
    baseline_info: dict[str, Any] | None = None
    baseline: Timer | None = None
    if args.lerobot:
        found = lerobot_step(torch.Generator().manual_seed(1))
        if found is not None:
            step, lerobot_flops = found
            baseline = Timer(step, nullcontext)
            baseline_info = {"gflop": round(lerobot_flops / 1e9, 2)}

    names: list[str | None] = list(tz.list_encoders(args.pattern))
    if args.vision_only:
        names.insert(0, None)
    results = [
        measure(n, args, peaks, baseline) for n in tqdm(names, disable=not sys.stderr.isatty())
    ]
    if baseline is not None and baseline_info is not None:
        baseline_info.update(baseline.summary(int(baseline_info["gflop"] * 1e9), peaks["fp32"]))
    report = {
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "matmul_peak_gflop_per_s": {k: round(v, 1) for k, v in peaks.items()},
        },
        "lerobot_fp32": baseline_info,
        "results": results,
    }
    text = json.dumps(report, indent=2)
    sys.stdout.write(text + "\n")
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
