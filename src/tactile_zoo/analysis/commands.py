"""``tactile-zoo analyze``: the paper's analyses on an episode folder, each writing a table
(Markdown + JSON) and, unless ``--no-figures``, a figure (the ``viz`` extra).

    analyze embed    --encoder SRC [--fusion SRC] --episodes DIR --out emb.npz
    analyze probe    --encoder NAME=SRC ... [--random-baseline] --episodes DIR
                     --labels labels.csv --label contact_force ... --out DIR      (Table I)
    analyze pr       --clip NAME/VARIANT=EXPORT ... --episodes DIR --out DIR      (Table II)
    analyze temporal --encoder SRC --episodes DIR --out DIR                       (Fig. 4)
    analyze pc1      --clip NAME/VARIANT=EXPORT ... --episodes DIR --out DIR [--labels F --label L]
    analyze attention --policy DIR --episode FILE [--until-grasp] --out DIR       (Fig. 7)

``SRC``: a saved encoder folder (an encoder export, or a CLIP export holding
``tactile_encoder/``) or a registry name (random weights). ``EXPORT``: a CLIP pretraining's
export folder (``fusion/`` + ``tactile_encoder/``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..config_files import add_background_frames_option, at_least, check_output_path


def _named(values: list[str], what: str) -> dict[str, str]:
    out = {}
    for value in values:
        name, sep, src = value.partition("=")
        if not sep:
            name, src = Path(value).name, value
        if not name or not src:
            raise ValueError(f"{what}: expected NAME=PATH or PATH, got {value!r}")
        out[name] = src
    return out


def _write_table(out: Path, name: str, title: str, columns: list[str], rows: list[Any]) -> None:
    from .paper import markdown_table

    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.md").write_text(markdown_table(title, columns, rows), encoding="utf-8")
    (out / f"{name}.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")


def _embed(args: argparse.Namespace, encoder: str, fusion: str | None = None, **kw: Any) -> Any:
    from .embeddings import embed_episodes, load_encoder, load_fusion

    return embed_episodes(
        load_encoder(encoder, seed=kw.pop("seed", None)),
        args.episodes,
        fusion=load_fusion(fusion) if fusion else None,
        sensors=args.sensors,
        num_background_frames=args.background_frames,
        every=args.every,
        **kw,
    )


def cmd_embed(args: argparse.Namespace) -> str:
    check_output_path(args.out, "--out", "file")
    emb = _embed(args, args.encoder, args.fusion)
    emb.save(args.out)
    return f"{len(emb)} frames embedded to {args.out}"


def cmd_probe(args: argparse.Namespace) -> str:
    from .paper import probe_scores, read_labels

    labels = read_labels(args.labels)
    embeddings = {}
    for name, src in _named(args.encoder, "--encoder").items():
        embeddings[name] = _embed(args, src)
        if args.random_baseline:
            embeddings[f"{name} (random)"] = _embed(args, src, seed=args.seed)
    rows = probe_scores(embeddings, labels, args.label, seed=args.seed, ridge=args.ridge)
    out = Path(args.out)
    _write_table(
        out,
        "probe",
        "Linear-probe R^2 (held-out episodes)",
        ["encoder", "label", "r2", "frames"],
        rows,
    )
    if not args.no_figures:
        from .figures import probe_bars

        probe_bars(rows, out / "probe_figure")
    return "\n".join(f"{r['encoder']:24s} {r['label']:16s} R^2 {r['r2']:.3f}" for r in rows)


def _clip_rows(args: argparse.Namespace) -> list[tuple[str, str, Any]]:
    rows = []
    for name, src in _named(args.clip, "--clip").items():
        encoder, _, variant = name.partition("/")
        rows.append((encoder, variant or "clip", _embed(args, src, src)))
    return rows


def cmd_pr(args: argparse.Namespace) -> str:
    from .paper import pr_change

    rows = [
        {"encoder": enc, "variant": variant, **pr_change(emb), "frames": len(emb)}
        for enc, variant, emb in _clip_rows(args)
    ]
    out = Path(args.out)
    _write_table(
        out,
        "participation",
        "PR(after CLIP) / PR(before)",
        ["encoder", "variant", "pr_before", "pr_after", "ratio", "frames"],
        rows,
    )
    if not args.no_figures:
        from .figures import pr_bars

        pr_bars(rows, out / "participation_figure")
    return "\n".join(f"{r['encoder']:12s} {r['variant']:8s} ratio {r['ratio']:.3f}" for r in rows)


def cmd_temporal(args: argparse.Namespace) -> str:
    from .paper import temporal_similarity

    result = temporal_similarity(
        _embed(args, args.encoder), _embed(args, args.encoder, temporal=False)
    )
    out = Path(args.out)
    summary = {k: result[k] for k in ("mean", "std", "min")}
    _write_table(
        out,
        "temporal",
        "cos([t, t-s], [t, t]) of the pooled embedding",
        ["mean", "std", "min"],
        [summary],
    )
    (out / "temporal_series.json").write_text(json.dumps(result["series"]) + "\n")
    if not args.no_figures:
        from .figures import temporal_curve

        temporal_curve(result["series"], out / "temporal_figure", every=args.every or 1)
    return f"cosine similarity mean {result['mean']:.4f} (std {result['std']:.4f})"


def cmd_pc1(args: argparse.Namespace) -> str:
    from .paper import label_column, pc1_correlation, pc1_scores, read_labels

    rows, figures = [], []
    for enc, variant, emb in _clip_rows(args):
        contact = None
        if args.labels:
            contact = label_column(emb, read_labels(args.labels), args.label or "contact_force")
        corr = pc1_correlation(emb, contact)
        rows.append({"encoder": enc, "variant": variant, **corr, "frames": len(emb)})
        figures.append((f"{enc}_{variant}", enc, emb, contact, corr))
    out = Path(args.out)
    _write_table(
        out,
        "pc1",
        "|corr(PC1, contact)| before / after CLIP",
        ["encoder", "variant", "before", "after", "frames"],
        rows,
    )
    if not args.no_figures:
        from .figures import pc1_scatter

        for name, encoder, emb, contact, corr in figures:
            target = emb.contact if contact is None else contact
            pcs = {"before": pc1_scores(emb.pooled), "after": pc1_scores(emb.projected)}
            label = f"{args.label or 'contact_force'} (label file)" if contact is not None else None
            kw = {"contact_label": label} if label else {}
            pc1_scatter(target, pcs, corr, out / f"pc1_{name}", encoder=encoder, **kw)
    return "\n".join(
        f"{r['encoder']:12s} {r['variant']:8s} |r| {r['before']:.3f} -> {r['after']:.3f}"
        for r in rows
    )


def cmd_attention(args: argparse.Namespace) -> str:
    from ..act import ACTPolicy
    from ..data import read_episode
    from .paper import attention_over_episode

    policy = ACTPolicy.from_pretrained(args.policy)
    episode = read_episode(args.episode)
    masses = attention_over_episode(policy, episode, until_grasp=args.until_grasp)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [{"group": g, "mean": sum(v) / len(v), "steps": len(v)} for g, v in masses.items()]
    _write_table(
        out,
        "attention",
        "Mean decoder attention mass per input group",
        ["group", "mean", "steps"],
        rows,
    )
    (out / "attention_series.json").write_text(json.dumps(masses) + "\n")
    if not args.no_figures:
        from ..reports.figures import attention_curve

        phase = "approach phase" if args.until_grasp else "episode"
        attention_curve(
            masses,
            out / "attention_figure",
            fps=episode.fps,
            title=f"Decoder attention mass per step, {phase} of {Path(args.episode).stem}",
        )
    return "\n".join(f"{r['group']:24s} {r['mean']:.3f}" for r in rows)


def add_parser(command: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """Add ``analyze`` and its subcommands through the main CLI's ``command(name, help)``."""
    analyze = command("analyze", "the paper's embedding and attention analyses as tables+figures")
    sub = analyze.add_subparsers(dest="analyze_command", required=True, metavar="ANALYSIS")

    def parser(name: str, help: str, func: Callable[[argparse.Namespace], str]) -> Any:
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=lambda a: _run(func, a))
        if name != "attention":
            p.add_argument("--episodes", required=True, help="episode folder (or one file)")
            p.add_argument("--sensors", nargs="+", help="tactile streams (default: all)")
            add_background_frames_option(p)
            p.add_argument(
                "--every",
                type=at_least(1),
                default=1,
                metavar="K",
                help="embed every K-th frame (default: all)",
            )
        if name != "embed":
            p.add_argument("--out", required=True, help="output folder")
            p.add_argument("--no-figures", action="store_true", help="tables only")
        return p

    p = parser("embed", "pooled embeddings (before/after a CLIP projection) as .npz", cmd_embed)
    p.add_argument(
        "--encoder", required=True, help="encoder name, checkpoint folder or training run"
    )
    p.add_argument("--fusion", help="a CLIP fusion folder (or CLIP export)")
    p.add_argument("--out", required=True, help="the .npz file")
    p = parser("probe", "Table I: held-out linear-probe R^2 of per-frame labels", cmd_probe)
    p.add_argument(
        "--encoder",
        nargs="+",
        required=True,
        metavar="NAME=SRC",
        help="the encoders to probe, each a table row name = encoder name or checkpoint folder",
    )
    p.add_argument("--labels", required=True, help="CSV: episode, frame, <label columns>")
    p.add_argument("--label", nargs="+", required=True, help="label columns to probe")
    p.add_argument(
        "--random-baseline",
        action="store_true",
        help="also probe each encoder's architecture with random weights",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seeds the held-out split and random baselines"
    )
    p.add_argument(
        "--ridge",
        type=float,
        default=1.0,
        help="L2 penalty per training frame on standardised features (default 1)",
    )
    p = parser("pr", "Table II: PR(after CLIP)/PR(before) per encoder and variant", cmd_pr)
    p.add_argument(
        "--clip",
        nargs="+",
        required=True,
        metavar="ENCODER/VARIANT=EXPORT",
        help="CLIP exports, each named by its encoder and variant (sparsh/clip_t=runs/x/export)",
    )
    p = parser("temporal", "Fig. 4: cos([t, t-s], [t, t]) of a stacking encoder", cmd_temporal)
    p.add_argument(
        "--encoder", required=True, help="a frame-stacking encoder (name or checkpoint folder)"
    )
    p = parser("pc1", "|corr(PC1, contact)| before and after CLIP", cmd_pc1)
    p.add_argument(
        "--clip",
        nargs="+",
        required=True,
        metavar="ENCODER/VARIANT=EXPORT",
        help="CLIP exports, each named by its encoder and variant (sparsh/clip_t=runs/x/export)",
    )
    p.add_argument("--labels", help="a label file with the contact magnitude (default: image)")
    p.add_argument("--label", help="its column (default contact_force)")
    p = parser(
        "attention", "Fig. 7: per-step decoder attention mass over an episode", cmd_attention
    )
    p.add_argument("--policy", required=True, help="a saved ACTPolicy folder")
    p.add_argument("--episode", required=True, help="an episode file to replay")
    p.add_argument("--until-grasp", action="store_true", help="only the approach phase")


def _run(func: Callable[[argparse.Namespace], str], args: argparse.Namespace) -> int:
    if getattr(args, "out", None) and args.analyze_command != "embed":
        check_output_path(args.out, "--out", "dir")
    sys.stdout.write(func(args) + "\n")
    return 0


__all__ = ["add_parser"]
