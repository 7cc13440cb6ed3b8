"""The study's figures (matplotlib, the ``viz`` extra), each as PNG + PDF + a JSON sidecar.

- :func:`stage_chart`: the stage-wise success chart of Fig. 3 for one task: one column per
  condition, the five stages as nested bars (lightest: initialisation, darkest: termination) in
  the encoder's colour, the termination rate written above.
- :func:`termination_heatmap`: encoder x fusion, the mean over tasks of the termination rate.
- :func:`ood_bars`: in-distribution vs each out-of-distribution setting, per condition and task,
  termination rate with its Wilson interval.
- :func:`attention_curve`: Fig. 7, the per-step share of the ACT decoder's attention on each
  input group over an episode.

Every figure has a title, axis labels with units and a legend; an encoder keeps one colour in
every figure (:func:`encoder_colour`). The sidecar ``<name>.json`` holds the plotted numbers
(one entry per bar or cell) and the image size, so a test or a reader can check the figure
without looking at pixels. Figures are written at a fixed size (no tight bounding box), so
``size_px`` is the PNG's size.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..constants import STAGES
from .tables import ConditionResult

#: Colours of the registered encoders (and vision-only), the same in every figure.
ENCODER_COLOURS = {
    "resnet18": "#1f77b4",
    "sparsh": "#d62728",
    "sparsh_base": "#d62728",
    "sparsh_small": "#ff9896",
    "t3": "#2ca02c",
    "t3_medium": "#98df8a",
    "sarl": "#9467bd",
    "unit": "#ff7f0e",
    None: "#7f7f7f",
}
_EXTRA_COLOURS = ("#8c564b", "#e377c2", "#bcbd22", "#17becf", "#393b79", "#637939")
#: Attention-mass groups: latent and state fixed, cameras blue-ish, tactile red-ish.
_GROUP_BASE = {"latent": "#7f7f7f", "state": "#2ca02c"}
DPI = 100


def encoder_colour(encoder: str | None) -> str:
    """The colour of ``encoder`` (grey for vision-only); unknown names get a stable colour."""
    if encoder in ENCODER_COLOURS:
        return ENCODER_COLOURS[encoder]
    assert encoder is not None
    return _EXTRA_COLOURS[sum(encoder.encode()) % len(_EXTRA_COLOURS)]


def pyplot() -> Any:
    """matplotlib's pyplot on the file-only Agg backend (ImportError naming the extra)."""
    try:
        import matplotlib
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("figures need matplotlib: pip install 'tactile-zoo[viz]'") from err
    matplotlib.use("Agg")  # files only; no display over ssh
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, out: Path, kind: str, data: Mapping[str, Any]) -> list[Path]:
    """``out``.png / .pdf and the ``out``.json sidecar (``kind``, ``size_px`` and ``data``)."""
    plt = pyplot()
    out.parent.mkdir(parents=True, exist_ok=True)
    w, h = fig.get_size_inches()
    paths = [out.with_suffix(".png"), out.with_suffix(".pdf"), out.with_suffix(".json")]
    fig.savefig(paths[0], dpi=DPI)
    fig.savefig(paths[1])
    plt.close(fig)
    sidecar = {"kind": kind, "size_px": [round(w * DPI), round(h * DPI)], **data}
    paths[2].write_text(json.dumps(sidecar, indent=1) + "\n", encoding="utf-8")
    return paths


def _shades(colour: str, n: int) -> list[tuple[float, float, float]]:
    """``n`` opaque tints of one colour, light to dark, for nested stage bars (opaque, so
    overlapping bars do not stack their transparency)."""
    from matplotlib.colors import to_rgb

    rgb = to_rgb(colour)
    tints = []
    for i in range(n):
        a = 0.25 + 0.75 * i / max(1, n - 1)
        tints.append(tuple(a * c + (1 - a) for c in rgb))
    return tints  # type: ignore[return-value]


def stage_chart(results: Sequence[ConditionResult], task: str, out: str | Path) -> list[Path]:
    """Fig. 3 for ``task``: in-distribution conditions along x, the five stages as nested bars
    (rate in %); OOD conditions are in :func:`ood_bars`."""
    plt = pyplot()
    rows = [r for r in results if task in r.per_task and r.ood is None]
    if not rows:
        raise ValueError(f"stage chart: no in-distribution condition has trials of {task!r}")
    fig, ax = plt.subplots(figsize=(max(8.0, 0.7 * len(rows) + 4.0), 4.5), layout="constrained")
    bars = []
    for x, r in enumerate(rows):
        cells = r.per_task[task]
        shades = _shades(encoder_colour(r.encoder), len(STAGES))
        width = 0.8
        for i, stage in enumerate(STAGES):
            cell = cells[stage]
            # Later stages are drawn narrower on top: every stage stays visible.
            ax.bar(x, 100 * cell.rate, width=width - 0.1 * i, color=shades[i], edgecolor="none")
            bars.append(
                {
                    "condition": r.label,
                    "stage": stage,
                    "rate": cell.rate,
                    "successes": cell.successes,
                    "trials": cell.trials,
                }
            )
        term = cells[STAGES[-1]]
        if term.successes:  # as in the paper: the termination rate, none when it is zero
            top = 100 * max(c.rate for c in cells.values())
            ax.text(
                x, top + 1.5, f"{100 * term.rate:.0f}", ha="center", fontsize=8, fontweight="bold"
            )
    ax.set_xticks(range(len(rows)), [r.label for r in rows], rotation=45, ha="right")
    ax.set_ylim(0, 105)
    ax.set_ylabel("success rate (%)")
    n = sorted({r.per_task[task][STAGES[0]].trials for r in rows})
    ax.set_xlabel(f"condition (encoder + fusion), {'/'.join(map(str, n))} trials each")
    ax.set_title(f"Stage-wise success: {task} (number: termination rate, %)")
    from matplotlib.patches import Patch

    grey = _shades("#555555", len(STAGES))
    stage_handles = [Patch(color=grey[i], label=s) for i, s in enumerate(STAGES)]
    encoders = list(dict.fromkeys(r.encoder for r in rows))
    enc_handles = [Patch(color=encoder_colour(e), label=e or "vision only") for e in encoders]
    ax.legend(
        handles=stage_handles + enc_handles,
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        title="stage (shade) / encoder (colour)",
        title_fontsize=7,
    )
    return save_figure(fig, Path(out), "stage_chart", {"task": task, "bars": bars})


def termination_heatmap(results: Sequence[ConditionResult], out: str | Path) -> list[Path]:
    """Encoder x fusion: the mean over tasks of the termination rate (in-distribution rows;
    vision-only and OOD conditions are left out). Empty cells: no trials."""
    plt = pyplot()
    cond = [r for r in results if r.encoder and r.fusion and r.ood is None]
    if not cond:
        raise ValueError("heatmap: no in-distribution encoder+fusion condition in the rows")
    encoders = list(dict.fromkeys(r.encoder for r in cond))
    fusions = list(dict.fromkeys(r.fusion for r in cond))
    values: list[list[float | None]] = [[None] * len(fusions) for _ in encoders]
    for r in cond:
        values[encoders.index(r.encoder)][fusions.index(r.fusion)] = r.task_mean[STAGES[-1]]
    fig, ax = plt.subplots(
        figsize=(1.2 * len(fusions) + 3.0, 0.8 * len(encoders) + 2.0), layout="constrained"
    )
    grid = [[math.nan if v is None else 100 * v for v in row] for row in values]
    cmap = plt.get_cmap("viridis").with_extremes(bad="#dddddd")  # grey: no trials
    image = ax.imshow(grid, vmin=0, vmax=100, cmap=cmap, aspect="auto")
    for i, row in enumerate(values):
        for j, v in enumerate(row):
            text = "no trials" if v is None else f"{100 * v:.0f}"
            ax.text(
                j,
                i,
                text,
                ha="center",
                va="center",
                color="black" if v is None or v >= 0.6 else "white",
                fontsize=9,
            )
    ax.set_xticks(range(len(fusions)), fusions)
    ax.set_yticks(range(len(encoders)), encoders)
    for tick, enc in zip(ax.get_yticklabels(), encoders, strict=True):
        tick.set_color(encoder_colour(enc))
    ax.set_xlabel("fusion")
    ax.set_ylabel("tactile encoder")
    ax.set_title("Task termination rate, mean over tasks (%)")
    fig.colorbar(image, ax=ax, label="termination rate (%)")
    cells = [
        {"encoder": e, "fusion": f, "rate": values[i][j]}
        for i, e in enumerate(encoders)
        for j, f in enumerate(fusions)
    ]
    return save_figure(
        fig,
        Path(out),
        "termination_heatmap",
        {"encoders": encoders, "fusions": fusions, "cells": cells},
    )


def ood_bars(results: Sequence[ConditionResult], out: str | Path) -> list[Path]:
    """Per condition and task with OOD trials: the termination rate in distribution and under
    each OOD setting, with 95% Wilson intervals as error bars."""
    plt = pyplot()
    base = {r.condition: r for r in results if r.ood is None}
    shifted = [r for r in results if r.ood is not None]
    if not shifted:
        raise ValueError("OOD bars: no row has an ood setting")
    settings = ["in-distribution", *dict.fromkeys(r.ood for r in shifted if r.ood)]
    groups: list[tuple[str, str]] = []
    for r in shifted:
        for task in r.per_task:
            if (r.condition, task) not in groups:
                groups.append((r.condition, task))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(groups) + 3.0), 4.5), layout="constrained")
    width = 0.8 / len(settings)
    hatches = ["", "//", "xx", "..", "\\\\", "++"]
    bars = []
    for si, setting in enumerate(settings):
        for gi, (condition, task) in enumerate(groups):
            source = (
                base.get(condition)
                if si == 0
                else next(
                    (r for r in shifted if r.condition == condition and r.ood == setting), None
                )
            )
            if source is None or task not in source.per_task:
                continue
            cell = source.per_task[task][STAGES[-1]]
            x = gi - 0.4 + width * (si + 0.5)
            err = [[100 * (cell.rate - cell.low)], [100 * (cell.high - cell.rate)]]
            ax.bar(
                x,
                100 * cell.rate,
                width=width * 0.95,
                yerr=err,
                capsize=3,
                color=encoder_colour(source.encoder),
                hatch=hatches[si % len(hatches)],
                edgecolor="black",
                linewidth=0.5,
            )
            # The counts over each bar, so a zero-height bar (no successes) still reads.
            ax.text(
                x,
                100 * cell.high + 1.5,
                f"{cell.successes}/{cell.trials}",
                ha="center",
                va="bottom",
                fontsize=7,
            )
            bars.append(
                {
                    "condition": condition,
                    "task": task,
                    "setting": setting,
                    "rate": cell.rate,
                    "low": cell.low,
                    "high": cell.high,
                    "successes": cell.successes,
                    "trials": cell.trials,
                }
            )
    ax.set_xticks(range(len(groups)), [f"{c}\n{t}" for c, t in groups], fontsize=8)
    ax.set_ylim(0, 112)
    ax.set_ylabel("task termination rate (%)")
    ax.set_xlabel("condition / task")
    ax.set_title("Out-of-distribution vs in-distribution (95% Wilson intervals)")
    from matplotlib.patches import Patch

    handles = [
        Patch(facecolor="white", edgecolor="black", hatch=hatches[i % len(hatches)], label=s)
        for i, s in enumerate(settings)
    ]
    ax.legend(handles=handles, fontsize=8, title="setting", title_fontsize=8)
    return save_figure(fig, Path(out), "ood_bars", {"settings": settings, "bars": bars})


def _group_colour(group: str, index: int) -> str:
    if group in _GROUP_BASE:
        return _GROUP_BASE[group]
    blues = ("#1f77b4", "#17becf", "#393b79", "#6baed6")
    reds = ("#d62728", "#ff7f0e", "#e377c2", "#8c564b")
    palette = blues if group.startswith("camera.") else reds
    return palette[index % len(palette)]


def attention_curve(
    masses: Mapping[str, Sequence[float]],
    out: str | Path,
    *,
    title: str = "Decoder attention mass per step",
    fps: float | None = None,
) -> list[Path]:
    """Fig. 7: one line per input group (``attention_mass(..., per_step=True)``) over the
    episode's steps (seconds when ``fps`` is given)."""
    plt = pyplot()
    if not masses:
        raise ValueError("attention curve: no groups")
    lengths = {len(v) for v in masses.values()}
    if len(lengths) != 1:
        raise ValueError(f"attention curve: every group needs one value per step, got {lengths}")
    steps = lengths.pop()
    xs = [i / fps if fps else i for i in range(steps)]
    fig, ax = plt.subplots(figsize=(8.0, 4.0), layout="constrained")
    counts = {"camera.": 0, "tactile.": 0}
    for group, values in masses.items():
        kind = next((k for k in counts if group.startswith(k)), None)
        index = counts[kind] if kind else 0
        if kind:
            counts[kind] += 1
        ax.plot(
            xs,
            [100 * v for v in values],
            label=group,
            color=_group_colour(group, index),
            linestyle="--" if group.startswith("tactile.") else "-",
        )
    ax.set_xlabel("time from the first step (s)" if fps else "control step")
    ax.set_ylabel("attention mass (%)")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend(fontsize=8, title="input group", title_fontsize=8)
    return save_figure(
        fig,
        Path(out),
        "attention_curve",
        {
            "groups": list(masses),
            "steps": steps,
            "lines": {g: list(map(float, v)) for g, v in masses.items()},
        },
    )


def report_figures(results: Sequence[ConditionResult], out: str | Path) -> list[Path]:
    """Every figure the rows allow: a stage chart per task, the heatmap when there are
    encoder+fusion conditions, the OOD bars when there are OOD rows."""
    folder = Path(out)
    paths: list[Path] = []
    for task in sorted({t for r in results for t in r.per_task}):
        paths += stage_chart(results, task, folder / f"stages_{task}")
    if any(r.encoder and r.fusion and r.ood is None for r in results):
        paths += termination_heatmap(results, folder / "termination_heatmap")
    if any(r.ood is not None for r in results):
        paths += ood_bars(results, folder / "ood")
    return paths


__all__ = [
    "attention_curve",
    "encoder_colour",
    "ood_bars",
    "pyplot",
    "report_figures",
    "save_figure",
    "stage_chart",
    "termination_heatmap",
]
