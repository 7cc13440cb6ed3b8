"""Per-frame labels of simulated recordings: what the simulator knows and a camera cannot see.

:class:`LabellingStation` wraps a :class:`~tactile_zoo.sim.env.SimStation` for a
:class:`~tactile_zoo.rollout.Recorder`: at the first observation of each control step (the
frame the recorder writes for that step) it notes

- ``contact_force``: the mean normal force on the gels (N, the solver's contact forces);
- ``task_force``: the force the task's window is on (N, ``Task.contact_force``): the grip in
  ``TouchSqueeze``, the platen's or the board's force under the held object in ``PressHold``
  and ``Wipe``, where ``contact_force`` is mostly the grasp;
- ``stiffness``: the episode's hidden stiffness (N/m; empty for tasks without one);
- ``stage``: how many of the five stages the task has reached so far (0..5).

:func:`label_rows` turns them into the rows of a label file
(:func:`tactile_zoo.analysis.paper.write_labels`), keyed by the episode file's stem, which
``tactile-zoo analyze probe --labels`` reads (``tactile-zoo sim record --labels FILE``).
"""

from __future__ import annotations

import math
from typing import Any

from ..constants import STAGES


class LabellingStation:
    """A station that records per-frame labels of the episode in progress (see the module
    docstring); every other attribute is the wrapped station's."""

    def __init__(self, station: Any) -> None:
        self._station = station
        self._applied = 0
        self.labels: list[dict[str, float]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._station, name)

    def reset(self, seed: int | None = None) -> Any:
        obs = self._station.reset(seed)
        self._applied = 0
        self.labels = [self._label()]
        return obs

    def observe(self) -> Any:
        obs = self._station.observe()
        if len(self.labels) == self._applied:  # the step's first observation is its frame
            self.labels.append(self._label())
        return obs

    def apply(self, action: Any) -> None:
        self._station.apply(action)
        self._applied += 1

    def _label(self) -> dict[str, float]:
        touch, task = self._station.touch(), self._station.task
        force = sum(t.normal for t in touch.values()) / max(1, len(touch))
        stiffness = getattr(task, "params", {}).get("stiffness")
        stages = self._station.stages()
        try:
            task_force = float(task.contact_force(self._station.scene, self._station.data, touch))
        except KeyError:  # a task that defines no window force
            task_force = math.nan
        return {
            "contact_force": float(force),
            "task_force": task_force,
            "stiffness": math.nan if stiffness is None else float(stiffness),
            "stage": float(sum(bool(stages[s]) for s in STAGES)),
        }


def label_rows(episode: str, labels: list[dict[str, float]], frames: int) -> list[dict[str, Any]]:
    """Label-file rows of one episode's first ``frames`` frames (``stiffness`` and
    ``task_force`` left empty where the task has none)."""
    if len(labels) < frames:
        raise ValueError(f"{episode}: {len(labels)} labelled steps for {frames} recorded frames")
    rows = []
    for frame, label in enumerate(labels[:frames]):
        row: dict[str, Any] = {"episode": episode, "frame": frame}
        row.update({k: ("" if math.isnan(v) else v) for k, v in label.items()})
        rows.append(row)
    return rows


__all__ = ["LabellingStation", "label_rows"]
