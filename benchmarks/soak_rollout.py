"""Soak test of the rollout loop: record from a fake station at 30 Hz, then run a tiny policy.

    python benchmarks/soak_rollout.py [--minutes 10] [--policy-minutes 5] [--seconds S]
        [--size full|small] [--episode-steps 300] [--root DIR] [--keep] [--json OUT]

Phase 1 records episodes of ``--episode-steps`` steps with :class:`~tactile_zoo.rollout.Recorder`
from a :class:`~tactile_zoo.rollout.FakeStation` on the host clock for ``--minutes``; phase 2
runs a tiny ACT policy through :class:`~tactile_zoo.rollout.PolicyRunner` on the same station
for ``--policy-minutes`` (rollouts of ``--episode-steps`` steps, restarted after a hold; a
machine too slow for the tiny policy at 30 Hz holds after ``--max-deadline-misses`` steps).
Each phase runs at least one episode or rollout.
``--seconds S`` replaces both: two thirds of ``S`` recording, one third running.

``--size full`` is the study's layout: cameras ``wrist`` and ``side`` 240x320 RGB, DIGITs
``left`` and ``right`` 320x240 (QVGA) from synthetic contact frames, 7 joints + gripper; the
cameras are stamped on a 30 Hz grid and the DIGITs on a 60 Hz one, as the devices deliver
them. ``--size small`` shrinks every frame (for CI). The policy downsizes the cameras to
48x64 (its training size, ``input_shapes``) and runs ResNet-18 tactile encoders at 32x32.

Reported: steps recorded, flagged and dropped; every episode re-read (and deleted unless
``--keep``); deadline misses, holds and step latency of the runner; RSS growth in each phase
after its first episode or rollout. Goals (exit status 1 if one fails): every episode readable with as many steps as
written, nothing dropped that was not flagged, RSS growth below ``--max-rss-growth-mb``
(default 50). Timings depend on the machine and its load: compare runs on the same machine.
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import tactile_zoo as tz
from tactile_zoo.act import ACTConfig, ACTPolicy
from tactile_zoo.act.preprocess import PreprocessorConfig
from tactile_zoo.data import read_episode
from tactile_zoo.data.synthetic import digit_contact_frames
from tactile_zoo.rollout import (
    FakeStation,
    MonotonicClock,
    PolicyRunner,
    Recorder,
    StationSpec,
    fake_spec,
)

CAMERAS = ("wrist", "side")
POLICY_CAMERA_HW = (48, 64)
NUM_BACKGROUND = 5


def rss_mb() -> float:
    """Resident set size of this process in MB (Linux /proc; elsewhere the peak from getrusage)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * resource.getpagesize() / 1e6
    except OSError:
        scale = 1e6 if sys.platform == "darwin" else 1e3
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / scale


def make_station(size: str, seed: int = 0) -> FakeStation:
    cam_hw, digit_hw = ((240, 320), (320, 240)) if size == "full" else ((24, 32), (32, 24))
    spec = fake_spec(
        {c: (*cam_hw, 3) for c in CAMERAS}, {s: (*digit_hw, 3) for s in ("left", "right")}
    )
    rng = np.random.default_rng(seed)
    n = 16
    contact, blank = digit_contact_frames(n, seed=seed, hw=digit_hw)
    # Blank first, as at the start of an episode (the policy's background), then contacts.
    tactile = np.concatenate([np.repeat(blank[None], NUM_BACKGROUND + 1, axis=0), contact])
    yy, xx = np.mgrid[0 : cam_hw[0], 0 : cam_hw[1]]
    base = np.stack([yy * 255 // cam_hw[0], xx * 255 // cam_hw[1], (yy + xx) % 256], axis=-1)
    images = {
        c: np.clip(base[None] + rng.integers(-3, 4, (len(tactile), *cam_hw, 3)), 0, 255).astype(
            np.uint8
        )
        for c in CAMERAS
    }
    hz = {f"images.{c}": 30.0 for c in CAMERAS} | {"tactile.left": 60.0, "tactile.right": 60.0}
    return FakeStation(
        spec,
        images=images,
        tactile={"left": tactile, "right": tactile[::-1].copy()},
        clock=MonotonicClock(),
        stream_hz=hz,
        seed=seed,
    )


def tiny_policy(spec: StationSpec) -> ACTPolicy:
    obs = tz.build(
        "resnet18",
        cameras=CAMERAS,
        tactile_sensors=tuple(spec.tactile),
        dim=32,
        vision_pretrained=False,
        encoder_kwargs={"img_size": (32, 32)},
    )
    config = ACTConfig(
        chunk_size=8,
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_decoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=4,
        temporal_ensemble_coeff=0.01,
        input_shapes={f"observation.images.{c}": (3, *POLICY_CAMERA_HW) for c in CAMERAS}
        | {f"observation.tactile.{s}": (3, 32, 32) for s in spec.tactile},
    )
    policy = ACTPolicy(
        config,
        obs,
        action_dim=spec.action_dim,
        state_dim=spec.state_dim,
        preprocessor=PreprocessorConfig(num_background_frames=NUM_BACKGROUND),
    )
    # Small actions around the middle of the limits, so clamping is rare.
    policy.set_normalization(
        {
            "observation.state": {
                "mean": torch.zeros(spec.state_dim),
                "std": torch.ones(spec.state_dim),
            },
            "action": {
                "mean": torch.zeros(spec.action_dim),
                "std": torch.full((spec.action_dim,), 0.01),
            },
        }
    )
    return policy.eval()


class Hold:
    """The recorder's action source: keep the joints where they are, gripper open."""

    def __init__(self, spec: StationSpec) -> None:
        self.spec = spec

    def reset(self, obs: Any) -> None:
        pass

    def __call__(self, obs: Any) -> np.ndarray:
        state = np.asarray(obs["observation.state"], dtype=np.float64)
        return np.concatenate([state[: self.spec.action_dim - 1], [0.0]])


def record_phase(
    station: FakeStation, root: Path, seconds: float, steps: int, keep: bool
) -> tuple[dict[str, Any], list[str], float]:
    recorder = Recorder(station, root, task="soak")
    out = {"episodes": 0, "steps": 0, "written": 0, "flagged": 0, "dropped": 0, "max_age_s": 0.0}
    problems: list[str] = []
    rss_after_warmup = float("nan")
    end = time.monotonic() + seconds
    while out["episodes"] == 0 or time.monotonic() < end:
        rec = recorder.record_episode(Hold(station.spec), steps)
        out["episodes"] += 1
        out["steps"] += rec.num_steps
        out["written"] += rec.num_written
        out["flagged"] += len(rec.flagged_steps)
        out["dropped"] += len(rec.dropped_steps)
        out["max_age_s"] = max(out["max_age_s"], *rec.max_age().values())
        if not set(rec.dropped_steps) <= set(rec.flagged_steps):
            problems.append(f"episode {out['episodes']}: dropped steps that were not flagged")
        if rec.num_written + len(rec.dropped_steps) != rec.num_steps:
            problems.append(f"episode {out['episodes']}: steps lost ({rec})")
        if not rec.complete or rec.path is None:
            problems.append(f"episode {out['episodes']} incomplete: {rec.interrupted_by}")
        else:
            try:
                length = len(read_episode(rec.path))
                if length != rec.num_written:
                    problems.append(f"{rec.path.name}: {length} steps, {rec.num_written} written")
            except Exception as err:  # the goal is that none is unreadable: report any
                problems.append(f"{rec.path.name} unreadable: {err}")
            if not keep:
                rec.path.unlink()
        if out["episodes"] == 1:
            rss_after_warmup = rss_mb()
    return out, problems, rss_after_warmup


def policy_phase(
    station: FakeStation, seconds: float, steps: int, max_misses: int
) -> tuple[dict[str, Any], float]:
    policy = tiny_policy(station.spec)
    rss_after_warmup = float("nan")
    runner = PolicyRunner(policy, station, max_deadline_misses=max_misses)
    out: dict[str, Any] = {"rollouts": 0, "steps": 0, "deadline_misses": 0, "holds": 0}
    latencies: list[np.ndarray] = []
    reasons: list[str] = []
    end = time.monotonic() + seconds
    while out["rollouts"] == 0 or time.monotonic() < end:
        log = runner.run(steps)
        out["rollouts"] += 1
        out["steps"] += log.num_steps
        out["deadline_misses"] += log.deadline_misses
        if log.held_reason is not None:
            out["holds"] += 1
            reasons.append(log.held_reason)
        latencies.append(log.latencies())
        if out["rollouts"] == 1:
            rss_after_warmup = rss_mb()
    lat = np.concatenate(latencies) * 1e3 if latencies else np.zeros(0)
    if lat.size:
        out.update(
            latency_p50_ms=float(np.percentile(lat, 50)),
            latency_p99_ms=float(np.percentile(lat, 99)),
            latency_max_ms=float(lat.max()),
        )
    out["hold_reasons"] = sorted(set(reasons))[:5]
    return out, rss_after_warmup


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="recording time")
    parser.add_argument("--policy-minutes", type=float, default=5.0, help="policy running time")
    parser.add_argument("--seconds", type=float, default=None, help="total time, split 2:1")
    parser.add_argument("--size", choices=("full", "small"), default="full")
    parser.add_argument("--episode-steps", type=int, default=300)
    parser.add_argument("--root", type=Path, default=None, help="episode folder (default: temp)")
    parser.add_argument("--keep", action="store_true", help="keep the recorded episodes")
    parser.add_argument("--max-rss-growth-mb", type=float, default=50.0)
    parser.add_argument(
        "--max-deadline-misses",
        type=int,
        default=3,
        help="the runner's hold streak; raise it to keep a slow machine's rollouts going",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--json", type=Path, default=None, help="write the report here too")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    torch.set_num_threads(args.threads)
    if args.seconds is not None:
        record_s, policy_s = 2 * args.seconds / 3, args.seconds / 3
    else:
        record_s, policy_s = 60 * args.minutes, 60 * args.policy_minutes
    root = args.root or Path(tempfile.mkdtemp(prefix="soak_rollout_"))
    station = make_station(args.size)
    rss_start = rss_mb()
    try:
        recording, problems, rss_record_warm = record_phase(
            station, root, record_s, args.episode_steps, args.keep
        )
        rss_record_end = rss_mb()
        running, rss_policy_warm = policy_phase(
            station, policy_s, args.episode_steps, args.max_deadline_misses
        )
        rss_end = rss_mb()
    finally:
        if args.root is None and not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    # Growth within each phase, after its first episode or rollout: building the policy and
    # the first allocations are not a leak.
    growth = {
        "recording": rss_record_end - rss_record_warm,
        "policy": rss_end - rss_policy_warm,
    }
    for phase, mb in growth.items():
        if mb > args.max_rss_growth_mb:
            problems.append(
                f"RSS grew {mb:.1f} MB during {phase} after warm-up (goal < {args.max_rss_growth_mb})"
            )
    report = {
        "size": args.size,
        "record_s": record_s,
        "policy_s": policy_s,
        "recording": recording,
        "policy": running,
        "rss_mb": {"start": rss_start, "end": rss_end, "growth_after_warmup": growth},
        "problems": problems,
        "ok": not problems,
    }
    text = json.dumps(report, indent=2)
    sys.stdout.write(text + "\n")
    if args.json is not None:
        args.json.write_text(text + "\n")
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
