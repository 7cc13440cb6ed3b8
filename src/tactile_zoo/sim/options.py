"""Command-line options shared by ``tactile-zoo sim`` and ``python -m tactile_zoo.sim.server``.

Torch- and mujoco-free, so that building the CLI's parser (``tactile-zoo --help``) loads
neither; the server module, which imports the simulator, takes its options from here.
"""

from __future__ import annotations

import argparse

#: The names of :data:`~.catalog.SIM_TASKS`, which imports numpy and the scene: the parser's
#: ``--task`` choices (tests/sim/test_options.py keeps the two equal).
SIM_TASK_NAMES = ("Insertion", "PressHold", "TouchSqueeze", "VaseWipe", "Wipe")


def add_task_argument(parser: argparse.ArgumentParser) -> None:
    """``--task``, one of :data:`SIM_TASK_NAMES`."""
    parser.add_argument(
        "--task",
        default="TouchSqueeze",
        choices=SIM_TASK_NAMES,
        help="the simulated task (default: %(default)s; docs/sim.md describes each)",
    )


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``tactile-zoo sim serve`` (and of ``python -m tactile_zoo.sim.server``)."""
    add_task_argument(parser)
    parser.add_argument("--host", default="127.0.0.2", help="loopback address to bind")
    parser.add_argument("--seed", type=int, default=0, help="episode seed")
    parser.add_argument("--realtime", type=float, default=1.0, help="real-time factor")


def add_task_option_argument(parser: argparse.ArgumentParser) -> None:
    """``--task-option KEY=VALUE`` (repeatable): a numeric setting of the task's dataclass."""
    parser.add_argument(
        "--task-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a numeric setting of the task, repeatable: e.g. jitter=0 (Insertion's port "
        "fixed, as on the paper's robot) or window=5,7 (a tuple)",
    )


def parse_task_options(
    pairs: list[str], *, flag: str = "--task-option"
) -> dict[str, float | tuple[float, ...]]:
    """``["jitter=0", "window=5,7"]`` -> ``{"jitter": 0.0, "window": (5.0, 7.0)}``; ``flag``
    names the option in the errors (the same syntax serves ``--expert-option``).

    Raises:
        ValueError: a pair without ``=``, a key given twice, or a value that is not a number
            (or comma-separated numbers).
    """
    options: dict[str, float | tuple[float, ...]] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{flag} wants KEY=VALUE, got {pair!r}")
        if key in options:
            raise ValueError(f"{flag} {key} given twice")
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise ValueError(
                f"{flag} {key}: {text!r} is not a number or comma-separated numbers"
            ) from None
        options[key] = values[0] if len(values) == 1 else values
    return options
