"""Leak audit of the sim tasks (:mod:`tactile_zoo.sim.audit`): held-out ridge R^2 of each
task's hidden parameter (log stiffness, Wipe's board height, Insertion's in-hand offset) and
of the step's contact force, at the decision steps, from (cameras + state history), from the
background-subtracted DIGIT frames, from the state history alone and from the cameras alone.

    PYTHONPATH=src python benchmarks/sim_leak_audit.py --task TouchSqueeze Wipe \
        --episodes 30 --out benchmarks/results/sim_leak_audit.json

The issue's criterion (touch necessary): cameras + state R^2 <= 0.3 (the best of the
vision_state, state and vision probes) and tactile R^2 >= 0.8,
checked in two windows of decision steps: ``contact`` (spread over the whole contact) and
``onset`` (its first ``--onset-steps`` steps, before the expert's force loop has settled).
Episode ``i`` uses seed ``seed + i`` (default 10000: seeds the gates and tests never use).
``--policy blind`` records the blind expert instead of the touch expert: its actions do not
depend on what the gels feel, so what the state and cameras carry comes from the simulator,
not from a touch policy's own commands.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from functools import partial
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--task", nargs="+", default=["TouchSqueeze", "PressHold", "Wipe", "Insertion"]
    )
    parser.add_argument(
        "--target",
        nargs="+",
        default=["hidden", "force"],
        choices=["hidden", "force"],
        help="report the probes of the episode's hidden parameter and/or the contact force",
    )
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--camera-hw", type=int, nargs=2, default=(48, 64))
    parser.add_argument("--history", type=int, default=8)
    parser.add_argument("--steps-per-episode", type=int, default=24)
    parser.add_argument("--onset-steps", type=int, default=12)
    parser.add_argument("--camera-factor", type=int, default=2)
    parser.add_argument(
        "--policy",
        choices=["touch", "blind"],
        default="touch",
        help="record the touch expert's episodes, or the blind expert's (its actions do not "
        "depend on touch, so whatever the state and cameras carry comes from the simulator)",
    )
    parser.add_argument("--out", type=Path, default=None)
    from tactile_zoo.sim.options import add_task_option_argument, parse_task_options

    add_task_option_argument(parser)
    args = parser.parse_args(argv)
    options = parse_task_options(args.task_option)
    from tactile_zoo.sim.audit import FEATURE_SETS, leak_audit
    from tactile_zoo.sim.experts import make_expert

    report: dict[str, object] = {
        "command": " ".join(sys.argv),
        "policy": args.policy,
        "task_options": options,
    }
    sys.stdout.write(
        f"{'task':14s}{'target':>8s}{'window':>9s}"
        + "".join(f"{k:>14s}" for k in FEATURE_SETS)
        + "  met\n"
    )
    ok = True
    for task in args.task:
        start = time.perf_counter()
        audit = leak_audit(
            task,
            args.episodes,
            args.seed,
            camera_hw=tuple(args.camera_hw),
            history=args.history,
            steps_per_episode=args.steps_per_episode,
            onset_steps=args.onset_steps,
            camera_factor=args.camera_factor,
            expert=partial(make_expert, touch=args.policy == "touch"),
            task_options=options,
        )
        audit["seconds"] = round(time.perf_counter() - start, 1)
        report[task] = audit
        for target in args.target:
            result = audit if target == "hidden" else audit["force"]
            for window, probes in result["probes"].items():
                met = all(result["criterion"][window].values())
                ok &= met
                r2 = "".join(f"{probes[k]['r2']:14.3f}" for k in FEATURE_SETS)
                sys.stdout.write(
                    f"{task:14s}{target:>8s}{window:>9s}{r2}  {'met' if met else 'not met'}\n"
                )
                sys.stdout.flush()
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
