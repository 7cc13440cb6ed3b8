"""The sim commands' shared options: the task names' table is the simulator's, and
``--task-option`` settings reach the task or are refused, naming what it has."""

from __future__ import annotations

import argparse

import pytest

from tactile_zoo.sim.catalog import SIM_TASKS, make_task
from tactile_zoo.sim.evaluation import EvalSettings, finished_episodes
from tactile_zoo.sim.options import (
    SIM_TASK_NAMES,
    add_serve_arguments,
    add_task_option_argument,
    parse_task_options,
)


def test_the_task_name_table_is_sim_tasks() -> None:
    # The parser offers these names without importing the simulator: they must be its tasks.
    assert sorted(SIM_TASK_NAMES) == sorted(SIM_TASKS)


def test_serve_options_parse_with_their_defaults() -> None:
    parser = argparse.ArgumentParser()
    add_serve_arguments(parser)
    args = parser.parse_args(["--task", "Wipe"])
    assert (args.task, args.host, args.seed, args.realtime) == ("Wipe", "127.0.0.2", 0, 1.0)


def test_task_options_parse_numbers_and_tuples() -> None:
    parser = argparse.ArgumentParser()
    add_task_option_argument(parser)
    args = parser.parse_args(["--task-option", "jitter=0", "--task-option", "window=5,7.5"])
    assert parse_task_options(args.task_option) == {"jitter": 0.0, "window": (5.0, 7.5)}
    assert parse_task_options(parser.parse_args([]).task_option) == {}


@pytest.mark.parametrize(
    ("pairs", "message"),
    [
        (["jitter"], "wants KEY=VALUE"),
        (["=1"], "wants KEY=VALUE"),
        (["jitter=a"], "not a number"),
        (["jitter=0", "jitter=1"], "given twice"),
    ],
)
def test_malformed_task_options_are_refused(pairs: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_task_options(pairs)
    # The errors name the flag the pairs came from.
    with pytest.raises(ValueError, match=f"^--expert-option .*{message}"):
        parse_task_options(pairs, flag="--expert-option")


def test_make_task_applies_options_and_keeps_the_other_defaults() -> None:
    task = make_task("Insertion", jitter=0.0, window=(1.0, 2.0))
    default = make_task("Insertion")
    assert (task.jitter, task.window) == (0.0, (1.0, 2.0)) and default.jitter == 0.02
    assert (task.offset, task.clearance) == (default.offset, default.clearance)
    assert make_task("PressHold", horizon=100.0).horizon == 100
    assert isinstance(make_task("PressHold", horizon=100.0).horizon, int)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"bogus": 1.0}, r"no setting 'bogus'; its numeric settings: \[.*'jitter'"),
        ({"name": 1.0}, "no setting 'name'"),  # not an init field
        ({"window": 5.0}, "not of that shape"),
        ({"window": (1.0, 2.0, 3.0)}, "not of that shape"),
        ({"jitter": (0.0, 1.0)}, "not of that shape"),
        ({"horizon": 10.5}, "whole number"),
    ],
)
def test_make_task_refuses_what_the_task_does_not_have(options, message) -> None:
    with pytest.raises(ValueError, match=message):
        make_task("Insertion", **options)


def test_an_evaluation_of_other_task_options_is_not_resumed(tmp_path) -> None:
    import json

    base = {"task": "Insertion", "policy": "p", "seed": 0, "steps": 5, "camera_hw": (4, 4)}
    fixed = EvalSettings(**base, task_options={"jitter": 0.0})
    path = tmp_path / "eval.json"
    path.write_text(json.dumps({"settings": fixed.as_json(), "per_episode": []}))
    assert finished_episodes(path, fixed) == []
    with pytest.raises(ValueError, match=r"task_options: \{'jitter': 0.0\} there, \{\} now"):
        finished_episodes(path, EvalSettings(**base))
    # A report from before task options existed ran the defaults: it resumes without them.
    old = EvalSettings(**base).as_json()
    del old["task_options"]
    path.write_text(json.dumps({"settings": old, "per_episode": []}))
    assert finished_episodes(path, EvalSettings(**base)) == []
