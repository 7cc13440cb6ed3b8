"""``tactile-zoo sim``: view the simulated station, record expert demonstrations, evaluate a
policy closed-loop with stage-wise success.

    tactile-zoo sim view --task TouchSqueeze --out sheet.png
    tactile-zoo sim record --task TouchSqueeze --episodes 20 --out demos/
    tactile-zoo sim eval --policy run/export --task TouchSqueeze --episodes 20 --json eval.json
    tactile-zoo sim serve --task TouchSqueeze --host 127.0.0.2   # libfranka-protocol server
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..config_files import at_least, check_output_path
from .server import add_arguments as add_server_arguments
from .server import serve
from .tasks import STAGES, TASKS


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a success rate (95% for ``z = 1.96``); ``(0, 1)`` for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def stage_table(outcomes: Sequence[Mapping[str, object]]) -> dict[str, dict[str, float]]:
    """Stage -> ``{"rate", "low", "high", "count"}`` over episodes' stage outcomes (each a
    mapping with a bool per stage of :data:`~tactile_zoo.sim.tasks.STAGES`)."""
    n = len(outcomes)
    table = {}
    for stage in STAGES:
        k = sum(bool(o[stage]) for o in outcomes)
        low, high = wilson_interval(k, n)
        table[stage] = {"rate": k / n if n else 0.0, "low": low, "high": high, "count": k}
    return table


def format_table(table: dict[str, dict[str, float]], n: int) -> str:
    lines = [f"{'stage':18s} {'success':>8s}  95% Wilson interval   ({n} episodes)"]
    for stage, row in table.items():
        lines.append(
            f"{stage:18s} {row['rate']:8.2f}  [{row['low']:.2f}, {row['high']:.2f}]"
            f"   {int(row['count'])}/{n}"
        )
    return "\n".join(lines) + "\n"


def contact_sheet(frames: Sequence[dict[str, np.ndarray]], height: int = 160) -> np.ndarray:
    """One row per step: each camera (RGB) and each DIGIT frame (BGR, converted), scaled to
    ``height`` pixels; returns an RGB uint8 image."""
    import cv2

    rows = []
    for obs in frames:
        tiles = []
        for key in sorted(obs):
            img = obs[key]
            if key.startswith("observation.tactile."):
                img = img[..., ::-1]
            scale = height / img.shape[0]
            tiles.append(
                cv2.resize(np.ascontiguousarray(img), (round(img.shape[1] * scale), height))
            )
        rows.append(np.concatenate(tiles, axis=1))
    return np.concatenate(rows, axis=0)


def image_frames(obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The camera and DIGIT frames of a raw observation (what :func:`contact_sheet` shows)."""
    return {
        k: np.asarray(v)
        for k, v in obs.items()
        if k.startswith("observation.") and getattr(v, "ndim", 0) == 3
    }


class _Capturing:
    """A station that keeps the observations of chosen control steps (``apply`` counts)."""

    def __init__(self, station: Any, steps: set[int]) -> None:
        self._station, self._steps = station, steps
        self._applied = 0
        self.frames: list[dict[str, np.ndarray]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._station, name)

    def observe(self) -> Any:
        obs = self._station.observe()
        if self._applied in self._steps:
            self._steps = self._steps - {self._applied}  # once: the background observes too
            self.frames.append(image_frames(obs))
        return obs

    def apply(self, action: np.ndarray) -> None:
        self._station.apply(action)
        self._applied += 1


def closed_loop(
    policy: Any,
    station: Any,
    steps: int,
    *,
    sheet_rows: int = 3,
    num_background_frames: int | None = None,
) -> tuple[dict[str, bool], Any, np.ndarray]:
    """Run ``policy`` on ``station`` for ``steps`` control steps through the
    :class:`~tactile_zoo.rollout.PolicyRunner`; returns the stage outcomes, the
    :class:`~tactile_zoo.rollout.RolloutLog` and a contact sheet (RGB) of ``sheet_rows``
    evenly spaced steps."""
    from ..rollout import PolicyRunner

    picks = {round(i * (steps - 1) / max(1, sheet_rows - 1)) for i in range(sheet_rows)}
    capturing = _Capturing(station, picks)
    runner = PolicyRunner(policy, capturing, num_background_frames=num_background_frames)
    log = runner.run(steps)
    return station.stages(), log, contact_sheet(capturing.frames)


def cmd_view(args: argparse.Namespace, write: Callable[[str], None]) -> int:
    import cv2

    from .env import SimStation
    from .experts import make_expert

    check_output_path(args.out, "--out", "file")
    station = SimStation(args.task, seed=args.seed, fidelity=args.fidelity)
    expert = make_expert(station)
    obs = station.reset()
    expert.reset(obs)
    last = station.task.horizon - 1
    picks = {round(i * last / max(1, args.steps - 1)) for i in range(args.steps)}
    frames = []
    for step in range(station.task.horizon):
        if step in picks:
            frames.append(image_frames(obs))
        station.apply(expert(obs))
        obs = station.observe()
    station.close()
    sheet = contact_sheet(frames)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), sheet[..., ::-1])
    write(f"wrote {out} ({len(frames)} steps, stages {station.stages()})\n")
    return 0


def cmd_record(args: argparse.Namespace, write: Callable[[str], None]) -> int:
    from tqdm.auto import tqdm

    from ..rollout import Recorder
    from .env import SimStation
    from .experts import make_expert

    check_output_path(args.out, "--out", "dir")
    station = SimStation(
        args.task, seed=args.seed, camera_hw=tuple(args.camera_hw), fidelity=args.fidelity
    )
    expert = make_expert(station, touch=not args.blind)
    recorder = Recorder(station, args.out, task=args.task)
    steps = min(args.max_steps or station.task.horizon, station.task.horizon)
    successes = 0
    for _ in tqdm(range(args.episodes), desc=f"sim record {args.task}", unit="episode"):
        record = recorder.record_episode(expert, steps)
        if not record.complete:
            write(f"episode interrupted: {record.interrupted_by}\n")
        successes += station.task.success
    station.close()
    write(f"recorded {args.episodes} episodes in {args.out} ({successes} succeeded)\n")
    return 0


def cmd_eval(args: argparse.Namespace, write: Callable[[str], None]) -> int:
    from tqdm.auto import tqdm

    from ..act import ACTPolicy
    from ..rollout import PolicyRunner
    from .env import SimStation

    if args.json:
        check_output_path(args.json, "--json", "file")  # before the episodes, not after
    policy = ACTPolicy.from_pretrained(args.policy)
    pre = policy.preprocessor
    cameras = tuple(getattr(pre, "cameras", ()))
    station = SimStation(
        args.task,
        seed=args.seed,
        cameras=cameras or (),
        camera_hw=tuple(args.camera_hw),
        tactile=bool(getattr(pre, "tactile_sensors", ())),
    )
    runner = PolicyRunner(policy, station)
    steps = min(args.max_steps or station.task.horizon, station.task.horizon)
    outcomes = []
    for _ in tqdm(range(args.episodes), desc=f"sim eval {args.task}", unit="episode"):
        log = runner.run(steps)
        outcomes.append({**station.stages(), "seed": station.episode_seed, "held": log.held_reason})
    station.close()
    table = stage_table(outcomes)
    write(format_table(table, len(outcomes)))
    if args.json:
        result = {
            "task": args.task,
            "policy": str(args.policy),
            "episodes": len(outcomes),
            "seed": args.seed,
            "steps": steps,
            "stages": table,
            "per_episode": outcomes,
        }
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
        write(f"wrote {args.json}\n")
    return 0


def add_parser(command: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """Add ``sim`` with its subcommands through the main CLI's ``command(name, help)``."""
    sim = command("sim", "MuJoCo FR3 station with simulated DIGITs: view, record, eval")
    sub = sim.add_subparsers(dest="sim_command", required=True, metavar="SUBCOMMAND")

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--task", default="TouchSqueeze", choices=sorted(TASKS))
        p.add_argument("--seed", type=int, default=0, help="seeds the episode sequence")
        p.add_argument("--fidelity", choices=("fast", "full"), default="fast")

    view = sub.add_parser("view", help="PNG contact sheet of an expert episode")
    common(view)
    view.add_argument("--steps", type=at_least(1), default=4, help="steps shown (rows)")
    view.add_argument("--out", default="sim_view.png")
    view.set_defaults(func=lambda a: cmd_view(a, _write))
    record = sub.add_parser("record", help="scripted expert demonstrations as episode files")
    common(record)
    record.add_argument("--episodes", type=at_least(1), required=True)
    record.add_argument("--out", required=True, help="episode folder")
    record.add_argument(
        "--camera-hw", type=at_least(1), nargs=2, default=(240, 320), metavar=("H", "W")
    )
    record.add_argument("--blind", action="store_true", help="record the touch-blind expert")
    record.add_argument(
        "--max-steps",
        type=at_least(1),
        default=None,
        help="cut episodes short (default: the horizon)",
    )
    record.set_defaults(func=lambda a: cmd_record(a, _write))
    ev = sub.add_parser("eval", help="closed-loop evaluation of a policy, stage-wise success")
    common(ev)
    ev.add_argument("--policy", required=True, help="folder of a saved ACTPolicy")
    ev.add_argument("--episodes", type=at_least(1), default=20)
    ev.add_argument(
        "--max-steps",
        type=at_least(1),
        default=None,
        help="cut episodes short (default: the horizon)",
    )
    ev.add_argument(
        "--camera-hw", type=at_least(1), nargs=2, default=(240, 320), metavar=("H", "W")
    )
    ev.add_argument("--json", help="write the results to this JSON file")
    ev.set_defaults(func=lambda a: cmd_eval(a, _write))
    serve = sub.add_parser(
        "serve", help="the scene under franky-sim's libfranka-protocol server (for FrankaArm)"
    )
    add_server_arguments(serve)
    serve.set_defaults(func=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C; status lines (JSON) on stdout."""
    serve(args.task, args.host, seed=args.seed, realtime=args.realtime)
    return 0


def _write(text: str) -> None:
    sys.stdout.write(text)


__all__ = [
    "add_parser",
    "closed_loop",
    "contact_sheet",
    "format_table",
    "image_frames",
    "stage_table",
    "wilson_interval",
]
