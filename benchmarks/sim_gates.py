"""Gates of the sim tasks: the scripted expert with touch must succeed in >= 95% of seeded
episodes, the same expert blind to touch in <= 50% on the touch-dependent tasks (all of them:
Wipe's board height and Insertion's in-hand offset are hidden too), and so must the clever-blind baseline
(:mod:`tactile_zoo.sim.baselines`: everything but touch, its own state included).

    PYTHONPATH=src python benchmarks/sim_gates.py --episodes 100 --workers 2 \
        --out benchmarks/results/sim_gates.json

Runs without rendering (the experts read the simulator, not the images; Insertion's touch
expert reads the DIGIT frames, so its stations render those), one process per
(task, expert) share of the episodes; episode ``i`` uses seed ``i`` for both experts, so they
meet the same hidden stiffnesses (``--first-seed`` shifts them, e.g. to seeds the baselines
were not tuned on).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


#: Expert columns: the touch expert, the open-loop blind one, the clever-blind baseline.
EXPERTS = ("touch", "blind", "clever_blind")
#: Tasks whose touch expert reads the DIGIT frames (the others read the solver's forces), so
#: their stations render the DIGITs (no cameras either way).
READS_FRAMES = ("Insertion",)


def run_share(task: str, kind: str, seeds: list[int], options: dict | None = None) -> list[dict]:
    from tactile_zoo.sim.baselines import make_clever_blind
    from tactile_zoo.sim.catalog import make_task
    from tactile_zoo.sim.env import SimStation
    from tactile_zoo.sim.experts import make_expert, run_scripted_episode

    station = SimStation(
        make_task(task, **(options or {})), cameras=(), tactile=task in READS_FRAMES
    )
    if kind == "clever_blind":
        expert = make_clever_blind(station)
    else:
        expert = make_expert(station, touch=kind == "touch")
    rows = []
    for seed in seeds:
        run_scripted_episode(station, expert, seed=seed)
        rows.append(
            {
                "seed": seed,
                "stages": station.stages(),
                "params": dict(station.task.params),
                "info": dict(station.task.info),
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--tasks", nargs="+", default=["TouchSqueeze", "PressHold", "Wipe", "Insertion"]
    )
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    from tactile_zoo.sim.options import add_task_option_argument, parse_task_options

    add_task_option_argument(parser)
    args = parser.parse_args(argv)
    options = parse_task_options(args.task_option)
    from tactile_zoo.sim.catalog import make_task
    from tactile_zoo.sim.tasks import STAGES
    from tactile_zoo.stats import wilson_interval

    jobs = []
    start = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        for task in args.tasks:
            kinds = EXPERTS if make_task(task).touch_dependent else EXPERTS[:2]
            for kind in kinds:
                for k in range(args.workers):
                    seeds = list(
                        range(args.first_seed + k, args.first_seed + args.episodes, args.workers)
                    )
                    jobs.append(((task, kind), pool.submit(run_share, task, kind, seeds, options)))
        results: dict[tuple[str, str], list[dict]] = {}
        for key, job in jobs:
            results.setdefault(key, []).extend(job.result())
    report = {
        "episodes": args.episodes,
        "first_seed": args.first_seed,
        "task_options": options,
        "seconds": round(time.perf_counter() - start, 1),
    }
    for (task, kind), rows in results.items():
        rows.sort(key=lambda r: r["seed"])
        stage_rate = {s: sum(r["stages"][s] for r in rows) / len(rows) for s in STAGES}
        name = f"{task}/{kind}"
        wins = sum(r["stages"][STAGES[-1]] for r in rows)
        ci = wilson_interval(wins, len(rows))
        report[name] = {
            "success": stage_rate[STAGES[-1]],
            "wilson95": [round(ci[0], 4), round(ci[1], 4)],
            "stages": stage_rate,
            "episodes": rows,
        }
        sys.stdout.write(
            f"{name:20s} success {wins}/{len(rows)} [{ci[0]:.2f}, {ci[1]:.2f}]  {stage_rate}\n"
        )
    gates = {}
    for task in args.tasks:
        gates[task] = {"expert >= 0.95": report[f"{task}/touch"]["success"] >= 0.95}
        if make_task(task).touch_dependent:
            gates[task]["blind <= 0.50"] = report[f"{task}/blind"]["success"] <= 0.50
            clever = report[f"{task}/clever_blind"]["success"] <= 0.50
            gates[task]["clever_blind <= 0.50"] = clever
    report["gates"] = gates
    sys.stdout.write(json.dumps(gates) + "\n")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1) + "\n")
    return 0 if all(all(g.values()) for g in gates.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
