"""``tactile-zoo sim``: view the simulated station, record expert demonstrations, evaluate a
policy closed-loop with stage-wise success.

    tactile-zoo sim view --task TouchSqueeze --out sheet.png
    tactile-zoo sim record --task TouchSqueeze --episodes 20 --out demos/
    tactile-zoo sim eval --policy run/export --task TouchSqueeze --episodes 20 --json eval.json
    tactile-zoo sim serve --task TouchSqueeze --host 127.0.0.2   # libfranka-protocol server
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..config_files import at_least, check_output_path
from .options import (
    add_serve_arguments,
    add_task_argument,
    add_task_option_argument,
    parse_task_options,
)

# The commands import the simulator (mujoco), the policy and torch when they run: the parser,
# and with it `tactile-zoo --help`, loads none of them.


def _task(args: argparse.Namespace) -> Any:
    """The task of ``--task`` with its ``--task-option`` settings (a fresh one per station)."""
    from .catalog import make_task

    return make_task(args.task, **parse_task_options(args.task_option))


def cmd_view(args: argparse.Namespace, write: Callable[[str], None]) -> int:
    import cv2

    from .env import SimStation
    from .evaluate import contact_sheet, image_frames
    from .experts import make_expert

    check_output_path(args.out, "--out", "file")
    station = SimStation(_task(args), seed=args.seed, fidelity=args.fidelity)
    expert = make_expert(station)
    obs = station.reset()
    expert.reset(obs)
    last = station.task.horizon - 1
    picks = {round(i * last / max(1, args.steps - 1)) for i in range(args.steps)}
    frames, shown = [], []
    for step in range(station.task.horizon):
        if step in picks:
            frames.append(image_frames(obs))
            shown.append(f"step {step}")
        station.apply(expert(obs))
        obs = station.observe()
    station.close()
    sheet = contact_sheet(frames, row_labels=shown)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), sheet[..., ::-1])
    write(f"wrote {out} ({len(frames)} steps, stages {station.stages()})\n")
    return 0


def cmd_record(args: argparse.Namespace, write: Callable[[str], None]) -> int:
    from tqdm.auto import tqdm

    from ..analysis.paper import write_labels
    from ..data.hdf5 import annotate_stages
    from ..rollout import Recorder
    from .env import SimStation
    from .experts import make_expert
    from .labels import LabellingStation, label_rows

    check_output_path(args.out, "--out", "dir")
    if args.labels:
        check_output_path(args.labels, "--labels", "file")
    station = SimStation(
        _task(args), seed=args.seed, camera_hw=tuple(args.camera_hw), fidelity=args.fidelity
    )
    expert = make_expert(station, touch=not args.blind)
    labelling = LabellingStation(station) if args.labels else None
    # Compressed as it is written: a simulated station waits for the recorder, so deflate
    # costs time, not dropped steps (the real-time Recorder writes raw by default).
    recorder = Recorder(
        labelling or station, args.out, task=args.task, compression=None if args.raw else "gzip"
    )
    steps = min(args.max_steps or station.task.horizon, station.task.horizon)
    successes = 0
    label_table = []
    for _ in tqdm(range(args.episodes), desc=f"sim record {args.task}", unit="episode"):
        record = recorder.record_episode(expert, steps)
        if not record.complete:
            write(f"episode interrupted: {record.interrupted_by}\n")
        else:
            assert record.path is not None  # a complete episode has its file
            annotate_stages(record.path, station.stages())  # the outcome travels with the file
            if labelling is not None:
                label_table += label_rows(record.path.stem, labelling.labels, record.num_written)
        successes += station.task.success
    station.close()
    if args.labels:
        write_labels(args.labels, label_table)
        write(f"wrote per-frame labels of {len(label_table)} frames to {args.labels}\n")
    size = sum(p.stat().st_size for p in Path(args.out).glob("*.hdf5"))
    write(
        f"recorded {args.episodes} episodes in {args.out} ({successes} succeeded; "
        f"{size / 1e6:.1f} MB in the folder, {'raw' if args.raw else 'gzip'})\n"
    )
    return 0


def cmd_eval(args: argparse.Namespace, write: Callable[[str], None]) -> int:
    from ..constants import STAGES
    from ..rollout.loading import load_policy
    from ..stats import format_stage_table
    from .env import SimStation
    from .evaluation import EvalSettings, evaluate
    from .ood import parse_ood

    if args.json:
        check_output_path(args.json, "--json", "file")  # before the episodes, not after
    if args.video:
        check_output_path(args.video, "--video", "dir")
    ood = parse_ood(args.ood)
    policy = load_policy(args.policy)  # a saved ACTPolicy or an exported package
    ensemble = False if args.no_ensemble else args.ensemble
    if args.n_action_steps is not None or ensemble is not None:
        policy.set_execution(n_action_steps=args.n_action_steps, ensemble=ensemble)
    cameras = tuple(getattr(policy, "cameras", ()))
    station = SimStation(
        _task(args),
        seed=args.seed,
        cameras=cameras or (),
        camera_hw=tuple(args.camera_hw),
        tactile=bool(getattr(policy, "tactile_sensors", ())),
        fidelity=args.fidelity,
        ood=ood,
    )
    steps = min(args.max_steps or station.task.horizon, station.task.horizon)
    settings = EvalSettings(
        task=args.task,
        policy=str(Path(args.policy).resolve()),
        seed=args.seed,
        steps=steps,
        camera_hw=(int(args.camera_hw[0]), int(args.camera_hw[1])),
        fidelity=args.fidelity,
        ood=ood,
        n_action_steps=args.n_action_steps,
        ensemble=ensemble,
        task_options=parse_task_options(args.task_option),
    )

    def progress(index: int, entry: dict[str, object]) -> None:
        reached = [s for s in STAGES if entry[s]]
        write(
            f"episode {index + 1}/{args.episodes} seed {entry['seed']}: "
            f"{reached[-1] if reached else 'no stage'} reached; {entry['seconds']:.1f} s, "
            f"policy {entry['policy_ms_per_step']:.1f} ms/step, "
            f"{entry['step_ms']:.1f} ms per control step\n"
        )

    try:
        result = evaluate(
            policy,
            station,
            settings,
            args.episodes,
            json_path=args.json,
            video_dir=args.video,
            on_episode=progress,
        )
    except KeyboardInterrupt:
        if args.json:  # the finished episodes are in the JSON already
            sys.stderr.write(
                f"sim eval: interrupted; {args.json} holds the finished episodes and the same "
                "command resumes\n"
            )
        raise
    finally:
        station.close()
    write(format_stage_table(result["stages"], result["episodes"]))
    timing = result["timing"]
    if timing["seconds_per_episode"] is not None:
        write(
            f"{timing['seconds_per_episode']:.1f} s per episode, policy "
            f"{timing['policy_ms_per_step']:.1f} ms per step\n"
        )
    if args.ledger:
        written = _append_to_ledger(args, ood, result["per_episode"])
        write(f"appended {written} trials to the ledger\n")
    if args.json:
        write(f"wrote {args.json}\n")
    return 0


def _append_to_ledger(
    args: argparse.Namespace, ood: tuple[str, ...], episodes: list[dict[str, object]]
) -> int:
    """Append the evaluation's episodes to the ledger ``args.ledger``, each seed once (a resumed
    or repeated evaluation's JSON holds every finished episode); returns how many were new."""
    from ..rollout.ledger import append_outcomes, study_ledger_path

    folder = Path(args.policy).resolve()  # a run's export/ is named after its run
    condition = args.condition or (folder.parent if folder.name == "export" else folder).name
    rows = append_outcomes(
        study_ledger_path(args.ledger, condition),
        condition=condition,
        task=args.task,
        outcomes=episodes,
        source="sim",
        ood=",".join(ood) or None,
        once_by=("seed",),
    )
    return len(rows)


def add_parser(command: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """Add ``sim`` with its subcommands through the main CLI's ``command(name, help)``."""
    sim = command("sim", "MuJoCo FR3 station with simulated DIGITs: view, record, eval")
    sub = sim.add_subparsers(dest="sim_command", required=True, metavar="SUBCOMMAND")

    def common(p: argparse.ArgumentParser) -> None:
        add_task_argument(p)
        add_task_option_argument(p)
        p.add_argument("--seed", type=int, default=0, help="seeds the episode sequence")
        p.add_argument(
            "--fidelity",
            choices=("fast", "full"),
            default="fast",
            help="fast: the robot's collision meshes drawn (3k faces); full: its visual meshes "
            "(240k faces, about 5x the rendering cost); default: %(default)s",
        )

    view = sub.add_parser("view", help="PNG contact sheet of an expert episode")
    common(view)
    view.add_argument("--steps", type=at_least(1), default=4, help="steps shown (rows)")
    view.add_argument("--out", default="sim_view.png", help="PNG file (default: %(default)s)")
    view.set_defaults(func=lambda a: cmd_view(a, _write))
    record = sub.add_parser("record", help="scripted expert demonstrations as episode files")
    common(record)
    record.add_argument("--episodes", type=at_least(1), required=True, help="episodes to record")
    record.add_argument("--out", required=True, help="episode folder")
    record.add_argument(
        "--camera-hw",
        type=at_least(1),
        nargs=2,
        default=(240, 320),
        metavar=("H", "W"),
        help="camera image height and width (default: 240 320)",
    )
    record.add_argument("--blind", action="store_true", help="record the touch-blind expert")
    record.add_argument(
        "--raw",
        action="store_true",
        help="write frames uncompressed: about 4x faster, 25%% larger (default: gzip level 1, "
        "lossless; the DIGIT frames' sensor noise limits what it saves)",
    )
    record.add_argument(
        "--labels",
        metavar="CSV",
        help="also write per-frame labels (contact_force, task_force, stiffness, stage) for "
        "analyze probe",
    )
    record.add_argument(
        "--max-steps",
        type=at_least(1),
        default=None,
        help="cut episodes short (default: the horizon)",
    )
    record.set_defaults(func=lambda a: cmd_record(a, _write))
    ev = sub.add_parser("eval", help="closed-loop evaluation of a policy, stage-wise success")
    common(ev)
    ev.add_argument(
        "--policy",
        required=True,
        help="folder of a saved ACTPolicy or an exported package (tactile-zoo export)",
    )
    ev.add_argument(
        "--episodes", type=at_least(1), default=20, help="episodes (default: %(default)s)"
    )
    ev.add_argument(
        "--max-steps",
        type=at_least(1),
        default=None,
        help="cut episodes short (default: the horizon)",
    )
    ev.add_argument(
        "--camera-hw",
        type=at_least(1),
        nargs=2,
        default=(240, 320),
        metavar=("H", "W"),
        help="camera image height and width (default: 240 320)",
    )
    ev.add_argument(
        "--json",
        help="write the results to this JSON file after every episode; an existing one of the "
        "same settings is resumed (its finished episodes skipped)",
    )
    ev.add_argument(
        "--video", metavar="DIR", help="write each episode's video, stages overlaid, into DIR"
    )
    ev.add_argument(
        "--n-action-steps",
        type=at_least(1),
        default=None,
        metavar="K",
        help="chunked execution: a forward every K steps, its first K actions (no ensembling)",
    )
    execution = ev.add_mutually_exclusive_group()
    execution.add_argument(
        "--no-ensemble",
        action="store_true",
        help="turn temporal ensembling off (a forward every n_action_steps steps)",
    )
    execution.add_argument(
        "--ensemble",
        type=float,
        default=None,
        metavar="COEFF",
        help="temporal ensembling with this coefficient, a forward every step (the paper: 0.1 "
        "for insertion, 0.01 elsewhere)",
    )
    ev.add_argument(
        "--ood",
        default="",
        metavar="LIST",
        help="out-of-distribution conditions, comma-separated: distractors, disco",
    )
    ev.add_argument(
        "--ledger",
        metavar="PATH",
        help="append each episode's stages to this rollout ledger (.jsonl) or study folder "
        "(episodes already there, by seed, are not appended again)",
    )
    ev.add_argument("--condition", help="the ledger rows' condition (default: the policy folder)")
    ev.set_defaults(func=lambda a: cmd_eval(a, _write))
    serve = sub.add_parser(
        "serve", help="the scene under franky-sim's libfranka-protocol server (for FrankaArm)"
    )
    add_serve_arguments(serve)
    serve.set_defaults(func=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    """Serve until Ctrl-C; status lines (JSON) on stdout."""
    from .server import serve

    serve(args.task, args.host, seed=args.seed, realtime=args.realtime)
    return 0


def _write(text: str) -> None:
    sys.stdout.write(text)


__all__ = ["add_parser"]
