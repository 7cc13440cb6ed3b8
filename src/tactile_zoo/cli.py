"""The ``tactile-zoo`` command line: ``list``, ``info NAME``, ``demo``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from dataclasses import asdict, is_dataclass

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


def cmd_demo(_: argparse.Namespace) -> int:
    from .demo import run

    run(_write)
    return 0


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tactile-zoo", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="registered encoders and fusions").set_defaults(func=cmd_list)
    info = sub.add_parser("info", help="config, input spec and weight source of one component")
    info.add_argument("name")
    info.set_defaults(func=cmd_info)
    sub.add_parser("demo", help="every encoder x fusion pair on a real DIGIT frame").set_defaults(
        func=cmd_demo
    )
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
