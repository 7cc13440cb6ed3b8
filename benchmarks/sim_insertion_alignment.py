"""Does an Insertion policy use the plug's offset? Where it puts the plug as it enters the hole.

For each policy (a saved ACTPolicy folder, or ``touch_expert`` / ``blind_expert``), run seeded
Insertion episodes and record, at the first step the plug's bottom is within 1 mm of the
socket's top, the plug's x minus the hole's x, against the hidden offset of the plug in the
grasp. A least-squares line through them: slope ~1 means the policy ignores the offset (it
moves the hand the same way whatever the offset), slope ~0 that it corrects for it; the
clearance is 0.6 mm a side.

    PYTHONPATH=src python benchmarks/sim_insertion_alignment.py touch_expert run/vision/export \
        run/touch/export --episodes 20 --task-option jitter=0 --out alignment.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")


class _EntryProbe:
    """The station, which also records plug x - hole x the first time the plug's bottom comes
    within 1 mm of the socket's top (after each applied action)."""

    def __init__(self, station: Any) -> None:
        self._station = station
        self.dx: float | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._station, name)

    def apply(self, action: Any) -> None:
        st = self._station
        st.apply(action)
        t = st.task
        if self.dx is None and t.plug_bottom(st.data) < t.top + 0.001:
            self.dx = float(st.data.xpos[t._plug_body][0] - t.socket_xy(st.scene)[0])


def entry_offsets(
    policy: str, episodes: int, seed: int, options: dict, camera_hw, ensemble: float | None = None
) -> dict:
    import numpy as np

    from tactile_zoo.act import ACTPolicy
    from tactile_zoo.rollout import PolicyRunner
    from tactile_zoo.sim.catalog import make_task
    from tactile_zoo.sim.env import SimStation
    from tactile_zoo.sim.experts import make_expert, run_scripted_episode

    task = make_task("Insertion", **options)
    expert = policy in ("touch_expert", "blind_expert")
    act: Any = None
    if expert:
        station = SimStation(task, cameras=(), tactile=True, seed=seed)
        act = make_expert(station, touch=policy == "touch_expert")
    else:
        act = ACTPolicy.from_pretrained(policy)
        if ensemble is not None:
            act.set_execution(ensemble=ensemble)
        station = SimStation(
            task,
            seed=seed,
            cameras=act.cameras,
            camera_hw=camera_hw,
            tactile=bool(act.tactile_sensors),
        )
    rows = []
    probe = _EntryProbe(station)
    runner = None if expert else PolicyRunner(act, probe, num_background_frames=10)
    for _ in range(episodes):
        probe.dx = None
        if runner is not None:  # the evaluation's own loop: its safety layer, its background
            runner.run(station.task.horizon)
        else:
            run_scripted_episode(probe, act)
        rows.append(
            {
                "offset_mm": 1e3 * float(station.task.params["offset"]),
                "entry_dx_mm": None if probe.dx is None else 1e3 * probe.dx,
                "inserted": bool(station.stages()["task_completion"]),
            }
        )
    station.close()
    entered = [r for r in rows if r["entry_dx_mm"] is not None]
    off = np.array([r["offset_mm"] for r in entered])
    dx = np.array([r["entry_dx_mm"] for r in entered])
    slope, intercept = np.polyfit(off, dx, 1) if len(entered) >= 2 else (float("nan"),) * 2
    return {
        "policy": policy,
        "slope": float(slope),
        "intercept_mm": float(intercept),
        "residual_std_mm": float((dx - (slope * off + intercept)).std()) if entered else None,
        "inserted": sum(r["inserted"] for r in rows),
        "episodes": len(rows),
        "never_entered": len(rows) - len(entered),
        "rows": rows,
    }


def main(argv: list[str] | None = None) -> int:
    from tactile_zoo.sim.options import add_task_option_argument, parse_task_options

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policies", nargs="+", help="policy folders, touch_expert, blind_expert")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--camera-hw", type=int, nargs=2, default=(48, 64))
    parser.add_argument(
        "--ensemble", type=float, default=None, help="learned policies: ensembling coefficient"
    )
    parser.add_argument("--out", type=Path, default=None)
    add_task_option_argument(parser)
    args = parser.parse_args(argv)
    options = parse_task_options(args.task_option)
    report = []
    for policy in args.policies:
        row = entry_offsets(
            policy, args.episodes, args.seed, options, tuple(args.camera_hw), args.ensemble
        )
        report.append(row)
        sys.stdout.write(
            f"{policy}: slope {row['slope']:.3f}, intercept {row['intercept_mm']:.3f} mm, "
            f"residual {row['residual_std_mm']:.3f} mm, inserted {row['inserted']}/{row['episodes']}\n"
        )
    if args.out is not None:
        settings = {
            "episodes": args.episodes,
            "seed": args.seed,
            "task_options": options,
            "ensemble": args.ensemble,
        }
        args.out.write_text(json.dumps({"settings": settings, "policies": report}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
