"""Does touch help closed-loop? Record expert demos on a touch-dependent sim task, train ACT
vision-only and ACT with ResNet-18 touch + concat fusion on them with the library's training
runtime, evaluate each policy over seeded episodes in the simulator, stage by stage.

    PYTHONPATH=src nice python benchmarks/sim_experiment.py --demos 30 --steps 1500 \
        --episodes 20 --out benchmarks/results/sim_experiment.json \
        --plot docs/assets/sim_experiment.svg

Everything runs on the CPU. Settings (image sizes, model size, steps) are recorded in the JSON
next to the results; the evaluation seeds (``--eval-seed``) differ from the demos' seeds, so
the policies meet hidden stiffnesses and placements they were not shown.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "2")

#: Model name -> tactile encoder (None: vision only) and fusion.
MODELS: dict[str, tuple[str | None, str]] = {
    "vision_only": (None, "concat"),
    "resnet18_concat": ("resnet18", "concat"),
    "resnet18_film": ("resnet18", "film"),
}
POLICY = {
    "chunk_size": 20,
    "n_action_steps": 10,
    "temporal_ensemble_coeff": None,
    "dim_model": 64,
    "n_heads": 4,
    "dim_feedforward": 128,
    "n_encoder_layers": 2,
    "n_decoder_layers": 1,
    "n_vae_encoder_layers": 1,
    "latent_dim": 8,
    "lr": 1e-3,
    "backbone_lr": 3e-4,
}


def policy_settings(args: argparse.Namespace) -> dict[str, Any]:
    """:data:`POLICY` with the command line's action mode, chunking and training length."""
    return {
        **POLICY,
        "action_mode": args.action_mode,
        "delta_dims": args.delta_dims,
        "chunk_size": args.chunk_size,
        "n_action_steps": args.n_action_steps,
        "temporal_ensemble_coeff": args.ensemble,
    }


def build_task(args: argparse.Namespace) -> Any:
    """A fresh task of ``--task`` with its ``--task-option`` settings (one per station)."""
    from tactile_zoo.sim.catalog import make_task
    from tactile_zoo.sim.options import parse_task_options

    return make_task(args.task, **parse_task_options(args.task_option))


def record_demos(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    from tactile_zoo.rollout import Recorder
    from tactile_zoo.sim.env import SimStation
    from tactile_zoo.sim.experts import make_expert
    from tactile_zoo.sim.options import parse_task_options

    station = SimStation(build_task(args), seed=args.demo_seed, camera_hw=tuple(args.camera_hw))
    expert = make_expert(station, **parse_task_options(args.expert_option, flag="--expert-option"))
    if args.demo_bursts:  # DART-style: execute bursts past the window, record the correction
        from tactile_zoo.sim.perturb import make_bursts

        expert = make_bursts(expert, rate=args.demo_bursts, seed=args.demo_seed)
    recorder = Recorder(station, out, task=args.task)
    start, wins = time.perf_counter(), 0
    for _ in range(args.demos):
        record = recorder.record_episode(expert, station.task.horizon)
        if not record.complete:
            raise RuntimeError(f"demo recording interrupted: {record.interrupted_by}")
        wins += station.task.success
    station.close()
    return {"seconds": round(time.perf_counter() - start, 1), "expert_successes": wins}


def train(args: argparse.Namespace, name: str, demos: Path, work: Path) -> dict[str, Any]:
    from tactile_zoo.act import ACTConfig
    from tactile_zoo.observation_config import ObservationConfig
    from tactile_zoo.training import RunConfig, fit
    from tactile_zoo.training.act import ACTTask, ACTTaskConfig

    encoder, fusion = MODELS[name]
    task = ACTTask(
        ACTTaskConfig(
            dataset=str(demos),
            observation=ObservationConfig(
                encoder=encoder,
                fusion=fusion,
                encoder_kwargs={"img_size": list(args.tactile_hw)} if encoder else {},
            ),
            vision_pretrained=False,
            policy=ACTConfig(**policy_settings(args)),
            val_episodes=2,
            val_samples=64,
            num_background_frames=args.background,
            skip_start_frames=args.skip_start_frames,
        )
    )
    run = RunConfig(
        output_dir=str(work / name),
        steps=args.steps,
        batch_size=args.batch,
        val_every=max(1, args.steps // 2),
        log_every=max(1, args.steps // 10),
        checkpoint_every=0,
        seed=args.seed,
        resume=False,
        lr_schedule=args.lr_schedule,
        warmup_steps=args.warmup_steps,
    )
    start = time.perf_counter()
    result = fit(task, run)
    losses = result.losses
    return {
        "export": str(result.export_dir),
        "train_seconds": round(time.perf_counter() - start, 1),
        "loss_first_last": [round(losses[0], 4), round(losses[-1], 4)],
        "loss_every_10pct": [
            round(losses[i], 4) for i in range(0, len(losses), max(1, len(losses) // 10))
        ],
        "validation": {str(k): v for k, v in result.validation.items()},
    }


def evaluate(args: argparse.Namespace, export: str) -> dict[str, Any]:
    from tactile_zoo.act import ACTPolicy
    from tactile_zoo.rollout import PolicyRunner
    from tactile_zoo.sim.env import SimStation
    from tactile_zoo.sim.tasks import STAGES
    from tactile_zoo.stats import stage_table

    policy = ACTPolicy.from_pretrained(export)
    # How chunks are executed, not what is predicted.
    if args.eval_ensemble is not None:
        policy.set_execution(ensemble=args.eval_ensemble)
    elif args.eval_n_action_steps is not None:
        policy.set_execution(n_action_steps=args.eval_n_action_steps)

    station = SimStation(
        build_task(args),
        seed=args.eval_seed,
        cameras=policy.cameras,
        camera_hw=tuple(args.camera_hw),
        tactile=bool(policy.tactile_sensors),
    )
    runner = PolicyRunner(policy, station, num_background_frames=args.background)
    start, outcomes = time.perf_counter(), []
    for _ in range(args.episodes):
        log = runner.run(station.task.horizon)
        outcomes.append(
            {
                **station.stages(),
                "seed": station.episode_seed,
                "params": dict(station.task.params),
                "info": dict(station.task.info),
                "held": log.held_reason,
            }
        )
    station.close()
    return {
        "eval_seconds": round(time.perf_counter() - start, 1),
        "stages": stage_table(outcomes, STAGES),
        "per_episode": outcomes,
    }


def svg_plot(report: dict[str, Any], stages: tuple[str, ...]) -> str:
    """Grouped bars: stage-wise success per model with 95% Wilson intervals, as SVG."""
    models = list(report["models"])
    colours = ["#7f7f7f", "#1f77b4", "#ff7f0e", "#2ca02c"]
    w, h, left, bottom, top = 640, 300, 50, 60, 30
    plot_w, plot_h = w - left - 20, h - bottom - top
    group = plot_w / len(stages)
    bar = group * 0.8 / len(models)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" '
        'font-family="sans-serif" font-size="11">',
        f'<rect width="{w}" height="{h}" fill="white"/>',
    ]
    for frac in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = top + plot_h * (1 - frac)
        parts.append(f'<line x1="{left}" x2="{w - 20}" y1="{y:.1f}" y2="{y:.1f}" stroke="#ddd"/>')
        parts.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">{frac:.2f}</text>')
    for i, stage in enumerate(stages):
        x0 = left + i * group + group * 0.1
        label = stage.replace("_", " ")
        parts.append(
            f'<text x="{x0 + group * 0.4:.1f}" y="{h - bottom + 16}" text-anchor="middle">'
            f"{label}</text>"
        )
        for j, model in enumerate(models):
            row = report["models"][model]["eval"]["stages"][stage]
            x = x0 + j * bar
            y = top + plot_h * (1 - row["rate"])
            parts.append(
                f'<rect x="{x:.1f}" y="{y:.1f}" width="{bar * 0.9:.1f}" '
                f'height="{top + plot_h - y:.1f}" fill="{colours[j % len(colours)]}"/>'
            )
            lo, hi = top + plot_h * (1 - row["low"]), top + plot_h * (1 - row["high"])
            cx = x + bar * 0.45
            parts.append(
                f'<line x1="{cx:.1f}" x2="{cx:.1f}" y1="{lo:.1f}" y2="{hi:.1f}" stroke="black"/>'
            )
    for j, model in enumerate(models):
        x = left + j * 170
        parts.append(
            f'<rect x="{x}" y="{h - 24}" width="12" height="12" '
            f'fill="{colours[j % len(colours)]}"/>'
        )
        parts.append(f'<text x="{x + 16}" y="{h - 14}">{model}</text>')
    n = report["settings"]["episodes"]
    parts.append(
        f'<text x="{left}" y="18">{report["settings"]["task"]}: stage-wise success over {n} '
        "episodes, 95% Wilson intervals</text>"
    )
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def make_parser() -> argparse.ArgumentParser:
    from tactile_zoo.sim.options import add_task_option_argument

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="TouchSqueeze")
    parser.add_argument("--demos", type=int, default=30)
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per model")
    parser.add_argument("--steps", type=int, default=1500, help="training steps per model")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--models", nargs="+", default=["vision_only", "resnet18_concat"])
    parser.add_argument("--camera-hw", type=int, nargs=2, default=(72, 96))
    parser.add_argument("--tactile-hw", type=int, nargs=2, default=(64, 48))
    parser.add_argument("--background", type=int, default=10, help="blank tactile frames")
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument("--demo-seed", type=int, default=0)
    parser.add_argument(
        "--demo-bursts",
        type=float,
        default=0.0,
        help="TouchSqueeze, Wipe, VaseWipe: per-step probability of a DART-style burst in the "
        "demos, a squeeze or a press past the force window (tactile_zoo.sim.perturb."
        "make_bursts; 0 = none, 0.02 = the bursts' default)",
    )
    parser.add_argument(
        "--expert-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting of the demos' scripted expert, repeatable: e.g. rows=-0.008,0,0.008 "
        "(the Wipe expert's three strokes; tactile_zoo.sim.experts.make_expert)",
    )
    parser.add_argument("--eval-seed", type=int, default=10_000)
    parser.add_argument("--work", type=Path, default=Path("/tmp/tactile_zoo_sim_experiment"))
    parser.add_argument(
        "--reuse-demos", action="store_true", help="train on the demos already in --work"
    )
    add_task_option_argument(parser)
    parser.add_argument(
        "--skip-start-frames",
        type=int,
        default=0,
        help="leading frames of each demo that start no training window (the expert's idle "
        "blank frames: 49 for the in-hand tasks)",
    )
    parser.add_argument("--action-mode", choices=("absolute", "delta"), default="absolute")
    parser.add_argument(
        "--delta-dims",
        type=int,
        default=None,
        help="leading action entries taken relative to the state in delta mode (default: all "
        "but the gripper; 8 = the 7 joints and the gripper command, against the opening)",
    )
    parser.add_argument("--chunk-size", type=int, default=POLICY["chunk_size"])
    parser.add_argument("--n-action-steps", type=int, default=POLICY["n_action_steps"])
    parser.add_argument(
        "--ensemble", type=float, default=None, help="temporal ensembling coefficient"
    )
    parser.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant")
    parser.add_argument("--warmup-steps", type=int, default=0)
    parser.add_argument(
        "--eval-ensemble",
        type=float,
        default=None,
        metavar="COEFF",
        help="evaluate with temporal ensembling at this coefficient (the paper's insertion: 0.1)",
    )
    parser.add_argument(
        "--eval-n-action-steps",
        type=int,
        default=None,
        metavar="K",
        help="evaluate without ensembling, a forward every K steps executing the chunk's first K "
        "actions (1: react at every step); ignored with --eval-ensemble",
    )
    parser.add_argument(
        "--reuse-models",
        action="store_true",
        help="evaluate the policies already trained in --work (their export/) instead of training",
    )
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--plot", type=Path, default=None)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    import torch

    from tactile_zoo.sim.tasks import STAGES

    if not build_task(args).touch_dependent:
        parser.error(f"{args.task} is not touch-dependent; the experiment asks whether touch helps")
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()}
    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in settings.items()}
    settings.update(
        policy=policy_settings(args), torch_threads=torch.get_num_threads(), vision_pretrained=False
    )
    report: dict[str, Any] = {"settings": settings, "models": {}}
    demos = args.work / "demos"
    found = sorted(demos.glob("*.hdf5")) if demos.exists() else []
    if found and not args.reuse_demos:
        raise FileExistsError(f"{demos} has episodes; pass another --work or --reuse-demos")
    if found:
        if len(found) != args.demos:
            raise ValueError(f"--reuse-demos: {demos} has {len(found)} episodes, not {args.demos}")
        report["demos"] = {"reused": str(demos)}
    else:
        report["demos"] = record_demos(args, demos)
    sys.stderr.write(f"demos: {report['demos']}\n")
    for name in args.models:
        export = args.work / name / "export"
        if args.reuse_models and (export / "config.json").is_file():
            entry = {"export": str(export), "reused": True}
        else:
            entry = train(args, name, demos, args.work)
        entry["eval"] = evaluate(args, entry["export"])
        report["models"][name] = entry
        rates = {s: round(r["rate"], 2) for s, r in entry["eval"]["stages"].items()}
        sys.stderr.write(f"{name}: trained {entry.get('train_seconds')} s, stages {rates}\n")
        if args.out is not None:  # after each model, so a cut-short run keeps what it has
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(report, indent=1) + "\n")
    if args.plot is not None:
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        args.plot.write_text(svg_plot(report, STAGES))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
