"""The ``tactile-zoo`` command line: ``list``, ``info NAME``, ``demo``, ``train CONFIG``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from dataclasses import asdict, is_dataclass
from typing import Any

import torch

from .registry import ENCODERS, FUSIONS, Entry


def _write(text: str) -> None:
    sys.stdout.write(text)


def _find_entry(name: str) -> tuple[str, Entry]:
    if name in ENCODERS:
        return "encoder", ENCODERS.get(name)
    if name in FUSIONS:
        return "fusion", FUSIONS.get(name)
    try:
        ENCODERS.get(name)
    except KeyError as enc_err:
        try:
            FUSIONS.get(name)
        except KeyError as fus_err:
            raise KeyError(f"{enc_err.args[0]}\n{fus_err.args[0]}") from None
    raise AssertionError("unreachable")


def _build_default(kind: str, entry: Entry) -> torch.nn.Module:
    # The meta device allocates no memory, so counting parameters of ViT-B costs nothing.
    with torch.device("meta"):
        return entry.builder() if kind == "encoder" else entry.builder(dim=512, tactile_dim=512)


def _param_count(kind: str, entry: Entry) -> str:
    module = _build_default(kind, entry)
    return f"{sum(p.numel() for p in module.parameters()) / 1e6:.2f}M"


def cmd_list(_: argparse.Namespace) -> int:
    from .demo import format_table

    rows = []
    for kind, registry in (("encoder", ENCODERS), ("fusion", FUSIONS)):
        for name in registry.names():
            entry = registry.get(name)
            weights = entry.weights.describe() if entry.weights else "-"
            rows.append(
                [name, kind, _param_count(kind, entry), entry.licence, weights, entry.summary]
            )
    _write(
        format_table(["name", "kind", "params", "licence", "released weights", "summary"], rows)
        + "\n"
    )
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    kind, entry = _find_entry(args.name)
    module = _build_default(kind, entry)
    config = getattr(module, "config", None)
    info: dict[str, object] = {
        "name": entry.name,
        "kind": kind,
        "summary": entry.summary,
        "licence": entry.licence,
        "parameters": sum(p.numel() for p in module.parameters()),
        "config": asdict(config) if is_dataclass(config) and not isinstance(config, type) else None,
        "released_weights": (
            {**asdict(entry.weights), "uri": entry.weights.describe()} if entry.weights else None
        ),
    }
    if kind == "encoder":
        info["embed_dim"] = module.embed_dim
        info["frozen_in_policy"] = module.frozen_in_policy
        info["input_spec"] = module.input_spec.to_dict()
    _write(json.dumps(info, indent=2, default=str) + "\n")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run

    run(_write, encoders=args.encoders, fusions=args.fusions, act_steps=args.act_steps)
    return 0


#: Task name (``task:`` in a training config) -> ``module:class`` of its TrainingTask.
TASKS: dict[str, str] = {
    "act": "tactile_zoo.training.act:ACTTask",
    "clip_r": "tactile_zoo.training.clip:CLIPRTask",
    "clip_t": "tactile_zoo.training.clip:CLIPTTask",
    "sarl": "tactile_zoo.training.sarl:SARLTask",
    "unit": "tactile_zoo.training.unit:UniTTask",
    "sparsh": "tactile_zoo.training.dino:DINOTask",
}


def task_class(name: object) -> type:
    """The :class:`~tactile_zoo.training.TrainingTask` subclass of a task name."""
    import importlib

    if not isinstance(name, str) or name not in TASKS:
        raise ValueError(f"training config: 'task' must be one of {', '.join(TASKS)}, got {name!r}")
    module, cls = TASKS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def train_from_config(values: dict[str, object], overrides: Sequence[str] = ()) -> object:
    """Run a training config mapping (``task`` + runtime + task fields); returns the FitResult."""
    from .training import fit
    from .training.config import apply_overrides, split_config

    values = apply_overrides(values, overrides)
    cls = task_class(values.pop("task", None))
    run, task_config = split_config(values, cls.config_class)
    return fit(cls(task_config), run)


def cmd_train(args: argparse.Namespace) -> int:
    from .training.config import read_mapping_file

    result = train_from_config(read_mapping_file(args.config), args.set or ())
    r: Any = result
    if r.rank == 0:
        val = [m for _, m in sorted(r.validation.items())]
        summary = f"loss {r.losses[0]:.5f} -> {r.losses[-1]:.5f}" if r.losses else "no steps"
        _write(
            f"trained steps {r.start_step + 1}..{r.steps}: {summary}"
            + "".join(f", {k} {v:.5f}" for k, v in (val[-1] if val else {}).items())
            + f"; exported to {r.export_dir}\n"
        )
    return 0


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tactile-zoo", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="registered encoders and fusions").set_defaults(func=cmd_list)
    info = sub.add_parser("info", help="config, input spec and weight source of one component")
    info.add_argument("name")
    info.set_defaults(func=cmd_info)
    demo = sub.add_parser("demo", help="every encoder x fusion pair on a real DIGIT frame")
    demo.add_argument("--encoders", default="*", help="fnmatch pattern of encoders to show")
    demo.add_argument("--fusions", default="*", help="fnmatch pattern of fusions to show")
    demo.add_argument(
        "--act-steps", type=int, default=150, help="ACT training steps (0 skips the ACT part)"
    )
    demo.set_defaults(func=cmd_demo)
    train = sub.add_parser(
        "train",
        help="run a training config: act, clip_r, clip_t, sarl, unit or sparsh (torchrun for "
        "DDP); the same command on the same output_dir resumes",
    )
    train.add_argument("config", help="a .yaml/.yml/.json file naming its task (task: act)")
    train.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a dotted config key, e.g. --set steps=100 --set policy.chunk_size=60",
    )
    train.set_defaults(func=cmd_train)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args))
    except (KeyError, ValueError, FileNotFoundError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else str(err)
        sys.stderr.write(f"tactile-zoo: error: {msg}\n")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
