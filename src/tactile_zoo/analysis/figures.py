"""Figures of the paper's analyses (``viz`` extra), written like the report's figures: PNG + PDF
+ a JSON sidecar of the plotted numbers (:func:`tactile_zoo.reports.figures.save_figure`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..reports.figures import encoder_colour, pyplot, save_figure


def _encoder_of(label: str) -> str:
    # "sparsh/clip_r", "t3+film", "unit (random)": the encoder is the first word.
    return label.split(" ")[0].split("/")[0].split("+")[0].split("-")[0]


#: Lowest R^2 drawn: a probe far below 0 (worse than the mean) would squash the bars that
#: matter; it is drawn down to this and its value written beside it.
PROBE_FLOOR = -1.0


def probe_bars(rows: Sequence[Mapping[str, Any]], out: str | Path) -> list[Path]:
    """Table I as bars: held-out ``R^2`` per encoder, one group per label (bars below
    :data:`PROBE_FLOOR` are cut there and labelled with their value)."""
    plt = pyplot()
    labels = list(dict.fromkeys(r["label"] for r in rows))
    encoders = list(dict.fromkeys(r["encoder"] for r in rows))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.5 * len(labels) + 3), 4.0), layout="constrained")
    width = 0.8 / len(encoders)
    bars = []
    for ei, enc in enumerate(encoders):
        for li, label in enumerate(labels):
            row = next((r for r in rows if r["encoder"] == enc and r["label"] == label), None)
            if row is None:
                continue
            x = li - 0.4 + width * (ei + 0.5)
            ax.bar(
                x,
                max(row["r2"], PROBE_FLOOR),
                width=width * 0.95,
                color=encoder_colour(_encoder_of(enc)),
                hatch="//" if "random" in enc else "",
                edgecolor="black",
                linewidth=0.5,
                label=enc if li == 0 else None,
            )
            if row["r2"] < PROBE_FLOOR:
                ax.text(
                    x,
                    PROBE_FLOOR + 0.05,
                    f"{row['r2']:.2f}",
                    ha="center",
                    va="bottom",
                    fontsize=7,
                    bbox={"facecolor": "white", "edgecolor": "none", "pad": 1},
                )
            bars.append({"encoder": enc, "label": label, "r2": row["r2"]})
    lowest = min((b["r2"] for b in bars), default=0.0)
    ax.set_ylim(PROBE_FLOOR - 0.05 if lowest < PROBE_FLOOR else min(lowest, 0.0) - 0.05, 1.05)
    ax.axhline(0, color="black", linewidth=0.8)
    ax.set_xticks(range(len(labels)), labels)
    ax.set_xlabel("probed label")
    ax.set_ylabel("held-out R² (unitless)")
    ax.set_title("Linear probes of pooled tactile embeddings (Table I)")
    ax.legend(fontsize=8, title="encoder", title_fontsize=8)
    return save_figure(fig, Path(out), "probe_bars", {"bars": bars})


def pr_bars(rows: Sequence[Mapping[str, Any]], out: str | Path) -> list[Path]:
    """Table II as bars: ``PR(after) / PR(before)`` per encoder, one bar per CLIP variant."""
    plt = pyplot()
    encoders = list(dict.fromkeys(r["encoder"] for r in rows))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(encoders) + 3), 4.0), layout="constrained")
    width = 0.8 / len(variants)
    hatches = ["", "//", "xx", ".."]
    bars = []
    for vi, variant in enumerate(variants):
        for ei, enc in enumerate(encoders):
            row = next((r for r in rows if r["encoder"] == enc and r["variant"] == variant), None)
            if row is None:
                continue
            ax.bar(
                ei - 0.4 + width * (vi + 0.5),
                row["ratio"],
                width=width * 0.95,
                color=encoder_colour(_encoder_of(enc)),
                hatch=hatches[vi % len(hatches)],
                edgecolor="black",
                linewidth=0.5,
            )
            bars.append({"encoder": enc, "variant": variant, "ratio": row["ratio"]})
    ax.axhline(1.0, color="black", linewidth=0.8, linestyle=":")
    ax.set_xticks(range(len(encoders)), encoders)
    ax.set_xlabel("tactile encoder")
    ax.set_ylabel("PR(after CLIP) / PR(before) (ratio)")
    ax.set_title("Participation ratio change of the CLIP projection (Table II)")
    from matplotlib.patches import Patch

    ax.legend(
        handles=[
            Patch(facecolor="white", edgecolor="black", hatch=hatches[i % 4], label=v)
            for i, v in enumerate(variants)
        ],
        fontsize=8,
        title="CLIP variant",
        title_fontsize=8,
    )
    return save_figure(fig, Path(out), "pr_bars", {"bars": bars})


def temporal_curve(
    series: Mapping[str, Sequence[float]],
    out: str | Path,
    *,
    fps: float | None = None,
    every: int = 1,
) -> list[Path]:
    """Fig. 4: cosine similarity of ``[t, t-s]`` vs ``[t, t]`` embeddings over each episode
    (``every``: the frame step the series was embedded at, so the axis is in episode frames)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.0, 4.0), layout="constrained")
    for name, values in series.items():
        frames = np.arange(len(values)) * every
        xs = frames / fps if fps else frames
        ax.plot(xs, values, label=name, linewidth=1.0)
    ax.set_xlabel("time (s)" if fps else "frame")
    ax.set_ylabel("cosine similarity (unitless)")
    ax.set_title("Temporal vs static embeddings: cos([t, t-s], [t, t]) (Fig. 4)")
    if len(series) <= 8:
        ax.legend(fontsize=7, title="episode/sensor", title_fontsize=7)
    return save_figure(
        fig,
        Path(out),
        "temporal_curve",
        {"lines": {k: list(map(float, v)) for k, v in series.items()}},
    )


def pc1_scatter(
    contact: np.ndarray,
    pcs: Mapping[str, np.ndarray],
    corr: Mapping[str, float],
    out: str | Path,
    *,
    contact_label: str = "contact magnitude (mean |Δpixel|, 0-255)",
    encoder: str | None = None,
) -> list[Path]:
    """PC1 of the embedding against contact, one panel per feature set (before / after), in
    ``encoder``'s colour."""
    plt = pyplot()
    fig, axes = plt.subplots(
        1, len(pcs), figsize=(4.0 * len(pcs) + 1, 4.0), layout="constrained", squeeze=False
    )
    for ax, (name, pc) in zip(axes[0], pcs.items(), strict=True):
        ax.scatter(
            contact,
            pc,
            s=4,
            alpha=0.5,
            color=encoder_colour(encoder) if encoder else None,
            label=f"|r| = {corr[name]:.2f}",
        )
        ax.set_xlabel(contact_label)
        ax.set_ylabel("PC1 score (embedding units)")
        ax.set_title(f"PC1 vs contact, {name} CLIP")
        ax.legend(fontsize=8)
    return save_figure(
        fig,
        Path(out),
        "pc1_scatter",
        {"panels": list(pcs), "points": int(len(contact)), "corr": dict(corr)},
    )


__all__ = ["pc1_scatter", "pr_bars", "probe_bars", "temporal_curve"]
