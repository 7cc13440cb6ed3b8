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


def cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run

    run(_write, encoders=args.encoders, fusions=args.fusions, act_steps=args.act_steps)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    import dataclasses

    from .act.train import TrainConfig, train

    config = TrainConfig.from_file(args.config)
    if args.resume:
        config = dataclasses.replace(config, resume=True)
    result = train(config)
    if result.rank == 0 and result.losses:
        _write(
            f"trained steps {result.start_step + 1}..{result.steps}: loss "
            f"{result.losses[0]:.5f} -> {result.losses[-1]:.5f}"
            + (
                f", val_loss {result.val_losses[max(result.val_losses)]:.5f}"
                if result.val_losses
                else ""
            )
            + f"; policy saved to {result.policy_dir}\n"
        )
    return 0


def cmd_pretrain_clip(args: argparse.Namespace) -> int:
    import dataclasses

    from .fusion.clip import ClipPretrainConfig, pretrain

    config = ClipPretrainConfig.from_file(args.config)
    if args.output_dir is not None:
        config = dataclasses.replace(config, output_dir=args.output_dir)
    out = pretrain(config)
    _write(f"{config.variant}: wrote {out / 'fusion'} and {out / 'tactile_encoder'}\n")
    return 0


def _json_mapping(text: str | None, flag: str) -> dict[str, object]:
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{flag}: expected a JSON object, got {text!r} ({err})") from err
    if not isinstance(value, dict):
        raise ValueError(f"{flag}: expected a JSON object, got {text!r}")
    return value


def cmd_pretrain(args: argparse.Namespace) -> int:
    from .pretrain import pretrain

    result = pretrain(
        args.encoder,
        args.data,
        args.out,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        closed_fraction=args.closed_fraction,
        encoder_kwargs=_json_mapping(args.encoder_args, "--encoder-args"),
        objective_kwargs=_json_mapping(args.objective_args, "--objective-args"),
        init=args.init,
        amp=args.amp,
        seed=args.seed,
        resume=not args.no_resume,
        grad_accum=args.grad_accum,
        checkpoint_every=args.checkpoint_every,
        num_background_frames=args.num_background_frames,
    )
    if result.history:
        first, last = result.history[0]["loss"], result.history[-1]["loss"]
        _write(
            f"{args.encoder}: steps {result.resumed_from + 1}..{int(result.history[-1]['step'])}, "
            f"loss {first:.5f} -> {last:.5f}; encoder saved to {result.out_dir}\n"
        )
    else:
        _write(f"{args.encoder}: already trained for {args.steps} steps in {result.out_dir}\n")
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
    train = sub.add_parser("train", help="train an ACT policy on episode files (torchrun for DDP)")
    train.add_argument("--config", required=True, help="TrainConfig as a .yaml/.yml/.json file")
    train.add_argument(
        "--resume", action="store_true", help="continue from output_dir's latest checkpoint"
    )
    train.set_defaults(func=cmd_train)
    clip = sub.add_parser(
        "pretrain-clip", help="CLIP-R / CLIP-T contrastive pretraining (torchrun for DDP)"
    )
    clip.add_argument("--config", required=True, help="ClipPretrainConfig as .json/.yaml/.yml")
    clip.add_argument("--output-dir", help="override the config's output_dir")
    clip.set_defaults(func=cmd_pretrain_clip)
    pre = sub.add_parser(
        "pretrain",
        help="pretrain (SARL) or adapt (UniT, Sparsh) a tactile encoder on episode files "
        "(torchrun for DDP)",
    )
    pre.add_argument(
        "--encoder", required=True, help="sarl | unit | sparsh | sparsh_small | sparsh_base"
    )
    pre.add_argument("--data", required=True, help="folder of *.hdf5 episodes")
    pre.add_argument(
        "--out", required=True, help="output folder (create_encoder(..., checkpoint=OUT))"
    )
    pre.add_argument("--steps", type=int, default=1000)
    pre.add_argument("--batch-size", type=int, default=64, help="(episode, frame) pairs per step")
    pre.add_argument("--lr", type=float, default=None, help="default: the objective's recipe")
    pre.add_argument("--closed-fraction", type=float, default=0.95)
    pre.add_argument(
        "--init", default=None, help="starting weights (UniT: the released VQGAN .ckpt)"
    )
    pre.add_argument(
        "--encoder-args",
        default=None,
        help="JSON encoder overrides, e.g. '{\"img_size\": [224, 224]}'",
    )
    pre.add_argument("--objective-args", default=None, help="JSON objective hyper-parameters")
    pre.add_argument("--amp", choices=("auto", "off", "bf16", "fp16"), default="auto")
    pre.add_argument("--grad-accum", type=int, default=1)
    pre.add_argument("--checkpoint-every", type=int, default=100)
    pre.add_argument("--num-background-frames", type=int, default=50)
    pre.add_argument("--seed", type=int, default=0)
    pre.add_argument("--no-resume", action="store_true", help="ignore OUT/train_state/last.pt")
    pre.set_defaults(func=cmd_pretrain)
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
