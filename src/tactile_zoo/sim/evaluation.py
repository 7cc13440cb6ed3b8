"""``tactile-zoo sim eval`` as a library: a policy closed-loop over seeded episodes, with stage
outcomes, timings and videos, that keeps what it did.

:func:`evaluate` writes its JSON after every episode, atomically (a temporary file, fsynced,
renamed over the old one), so an evaluation stopped at any moment leaves a valid report of
the episodes it finished. Run again with the same JSON and the same :class:`EvalSettings`, it
resumes: the finished episodes are kept and skipped (the station's episode sequence advanced
past them, their seeds checked), the rest run. Different settings are refused, naming what
differs: one report never mixes two evaluations. ``episodes`` is not a setting: asking for
more extends a finished evaluation.

Each episode's entry holds its stage outcomes, seed, hold reason, steps, wall time, the
policy's time per step (``select_action``: preprocessing, forward, queue or ensembling) and
the time per control step (policy + simulation + rendering).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..constants import STAGES
from ..rollout import PolicyRunner
from ..rollout.capture import CapturingStation, StepBuffer
from ..stats import stage_table

logger = logging.getLogger(__name__)

#: Version of the report's layout.
EVAL_FORMAT_VERSION = 1


@dataclass(frozen=True)
class EvalSettings:
    """What makes two evaluations the same one (a resumed run must match them all).

    Attributes:
        task: The task name. ``policy``: the policy folder (resolved).
        seed: Seeds the episode sequence. ``steps``: control steps per episode.
        camera_hw: Camera frame size. ``fidelity``: the rendering fidelity.
        ood: The out-of-distribution conditions (:data:`tactile_zoo.sim.ood.OOD_CONDITIONS`).
        n_action_steps, ensemble: Chunk execution overrides (``None``: the policy's own; a
            number is an ensembling coefficient).
        task_options: The task's settings other than its defaults (``--task-option``).
    """

    task: str
    policy: str
    seed: int
    steps: int
    camera_hw: tuple[int, int]
    fidelity: str = "fast"
    ood: tuple[str, ...] = ()
    n_action_steps: int | None = None
    ensemble: bool | float | None = None
    task_options: dict[str, Any] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        values = asdict(self)
        values["camera_hw"] = list(self.camera_hw)
        values["ood"] = list(self.ood)
        values["task_options"] = {
            k: list(v) if isinstance(v, tuple) else v for k, v in self.task_options.items()
        }
        return values


def write_json_atomic(path: str | Path, value: Any) -> None:
    """Write ``value`` as JSON to ``path`` so that ``path`` always holds a complete file: the
    text goes to ``<name>.tmp``, is fsynced, then renamed over ``path`` (and the folder
    fsynced, so the rename survives a power cut)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(json.dumps(value, indent=1) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def finished_episodes(path: str | Path, settings: EvalSettings) -> list[dict[str, Any]]:
    """The finished episodes of the evaluation report at ``path`` (``[]`` if there is none).

    Raises:
        ValueError: the file is not an evaluation report, or one of other settings (the
            message names each difference).
    """
    path = Path(path)
    if not path.exists():
        return []
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not a readable evaluation report ({err})") from err
    if not isinstance(report, dict) or not isinstance(report.get("settings"), dict):
        raise ValueError(
            f"{path}: not a resumable evaluation report (no 'settings'); pass another --json"
        )
    ours, theirs = settings.as_json(), report["settings"]
    # Reports written before task options existed ran the tasks' defaults.
    theirs = {"task_options": {}, **theirs}
    diffs = [
        f"{k}: {theirs.get(k)!r} there, {v!r} now" for k, v in ours.items() if theirs.get(k) != v
    ]
    if diffs:
        raise ValueError(
            f"{path} holds an evaluation with other settings ({'; '.join(diffs)}); refusing to "
            "mix them in one report: pass another --json, or the same settings to resume"
        )
    episodes = report.get("per_episode")
    if not isinstance(episodes, list):
        raise ValueError(f"{path}: 'per_episode' is not a list")
    return episodes


class _TimedPolicy:
    """The policy with the wall time of its ``select_action`` calls counted."""

    def __init__(self, policy: Any) -> None:
        self._policy = policy
        self.seconds, self.calls = 0.0, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._policy, name)

    def restart(self) -> None:
        self.seconds, self.calls = 0.0, 0

    def select_action(self, raw_obs: Any) -> Any:
        start = time.perf_counter()
        try:
            return self._policy.select_action(raw_obs)
        finally:
            self.seconds += time.perf_counter() - start
            self.calls += 1


def report(
    settings: EvalSettings, per_episode: Sequence[dict[str, Any]], planned: int
) -> dict[str, Any]:
    """The evaluation report of the finished ``per_episode`` entries (of ``planned``)."""

    def mean(key: str) -> float | None:
        values = [e[key] for e in per_episode if isinstance(e.get(key), (int, float))]
        return float(np.mean(values)) if values else None

    return {
        "format_version": EVAL_FORMAT_VERSION,
        "settings": settings.as_json(),
        "task": settings.task,
        "policy": settings.policy,
        "seed": settings.seed,
        "steps": settings.steps,
        "episodes": len(per_episode),
        "episodes_planned": planned,
        "complete": len(per_episode) >= planned,
        "stages": stage_table(list(per_episode), STAGES),
        "timing": {
            "seconds_per_episode": mean("seconds"),
            "policy_ms_per_step": mean("policy_ms_per_step"),
            "step_ms": mean("step_ms"),
        },
        "per_episode": list(per_episode),
    }


def evaluate(
    policy: Any,
    station: Any,
    settings: EvalSettings,
    episodes: int,
    *,
    json_path: str | Path | None = None,
    video_dir: str | Path | None = None,
    on_episode: Callable[[int, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run ``policy`` on the :class:`~tactile_zoo.sim.SimStation` ``station`` until
    ``episodes`` episodes are finished (resuming from ``json_path``, see the module
    docstring); returns the report.

    Args:
        json_path: The report, rewritten atomically after every episode.
        video_dir: Write each episode's video there (``episode_NNN_seed_S.mp4``: cameras and
            DIGITs raw and background-subtracted, with the stage outcomes reached so far).
        on_episode: Called with each new episode's index and entry (progress lines).
    """
    done = finished_episodes(json_path, settings) if json_path is not None else []
    done = done[:episodes]
    skipped = station.skip_episodes(len(done))
    recorded = [e.get("seed") for e in done]
    if skipped != recorded:
        raise ValueError(
            f"{json_path}: its episodes' seeds {recorded} are not this station's first seeds "
            f"{skipped} for seed {settings.seed}; the simulator changed since, start a new report"
        )
    timed = _TimedPolicy(policy)
    buffer = None
    target = station
    if video_dir is not None:
        buffer = StepBuffer(station.spec, after_step=station.stages)
        target = CapturingStation(station, buffer.on_step, buffer.on_blank)
    runner = PolicyRunner(timed, target)
    result = report(settings, done, episodes)
    if done:
        logger.info("resuming %s: %d of %d episodes done", json_path, len(done), episodes)
    for index in range(len(done), episodes):
        timed.restart()
        if buffer is not None:
            buffer.clear()
        start = time.perf_counter()
        log = runner.run(settings.steps)
        seconds = time.perf_counter() - start
        entry: dict[str, Any] = {
            **station.stages(),
            "seed": station.episode_seed,
            "held": log.held_reason,
            "steps": log.num_steps,
            "seconds": round(seconds, 4),
            "policy_ms_per_step": round(1e3 * timed.seconds / max(1, timed.calls), 3),
            "step_ms": round(1e3 * seconds / max(1, log.num_steps), 3),
        }
        if buffer is not None and buffer.steps and video_dir is not None:
            entry["video"] = _write_video(buffer, Path(video_dir), index, station, settings)
        done.append(entry)
        result = report(settings, done, episodes)
        if json_path is not None:
            write_json_atomic(json_path, result)
        logger.info(
            "episode %d/%d seed %d: stages %s; %.2f s, policy %.1f ms/step, %.1f ms/step in all",
            index + 1,
            episodes,
            entry["seed"],
            [s for s in STAGES if entry[s]],
            seconds,
            entry["policy_ms_per_step"],
            entry["step_ms"],
        )
        if on_episode is not None:
            on_episode(index, entry)
    return result


def _write_video(
    buffer: StepBuffer, folder: Path, index: int, station: Any, settings: EvalSettings
) -> str:
    from ..viz import episode_streams, write_video

    seed = station.episode_seed
    stage_steps = {s: [bool(e[s]) for e in buffer.extras] for s in STAGES}
    streams = episode_streams(
        buffer.episode(settings.task),
        backgrounds=buffer.backgrounds() or None,
        stage_steps=stage_steps,
        title=f"{settings.task} episode {index} seed {seed}",
        state_names=station.spec.state_names,
        action_names=station.spec.action_names,
    )
    path = write_video(streams, folder / f"episode_{index:03d}_seed_{seed}.mp4")
    return path.name


__all__ = [
    "EVAL_FORMAT_VERSION",
    "EvalSettings",
    "evaluate",
    "finished_episodes",
    "report",
    "write_json_atomic",
]
