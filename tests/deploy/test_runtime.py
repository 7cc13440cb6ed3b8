"""The exported-package runtime without torch: a subprocess loads a package, runs the tactile
pipeline, ensembling and the graph, and never imports torch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tactile_zoo.deploy.package import PackageFormatError, read_package_config

from ..act.test_export import NUM_BG, grid_policy, raw_sequence

SRC = Path(__file__).resolve().parents[2] / "src"

SCRIPT = """
import sys, numpy as np
import tactile_zoo
from tactile_zoo.deploy import ExportedPolicy
data = np.load(sys.argv[2], allow_pickle=True)
policy = ExportedPolicy(sys.argv[1])
policy.reset()
for obs in data["blanks"]:
    policy.add_blank(obs)
actions = [policy.select_action(obs)[0] for obs in data["observations"]]
np.save(sys.argv[3], np.stack(actions))
assert "torch" not in sys.modules, sorted(m for m in sys.modules if m.startswith("torch"))
"""


@pytest.mark.usefixtures("one_thread")
def test_a_package_runs_in_a_process_that_never_imports_torch(tmp_path: Path) -> None:
    policy = grid_policy("sparsh", mode="delta")
    policy.export(tmp_path / "pkg")
    blanks, observations = raw_sequence(policy, 8, seed=3)
    np.savez(tmp_path / "obs.npz", blanks=np.array(blanks, dtype=object),
             observations=np.array(observations, dtype=object))  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path / "pkg"), str(tmp_path / "obs.npz"),
         str(tmp_path / "actions.npy")],  # fmt: skip
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    policy.reset()
    for obs in blanks:
        policy.add_blank(obs)
    expected = np.concatenate([policy.select_action(obs).numpy() for obs in observations])
    got = np.load(tmp_path / "actions.npy")
    std = policy.action_std.numpy()
    assert len(blanks) == NUM_BG and got.shape == expected.shape
    assert (np.abs(got - expected) / std).max() <= 1e-5


def test_a_folder_that_is_no_package_is_named(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no config.json"):
        read_package_config(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"kind": "act_policy"}))
    with pytest.raises(PackageFormatError, match="ACTPolicy.from_pretrained"):
        read_package_config(tmp_path)


@pytest.mark.usefixtures("one_thread")
@pytest.mark.parametrize(
    "change", [{"n_action_steps": 3}, {"ensemble": False}, {"ensemble": True}, {"ensemble": 0.1}]
)
def test_set_execution_runs_chunks_as_the_pytorch_policy_does(
    tmp_path: Path, change: dict[str, object]
) -> None:
    from tactile_zoo.deploy import ExportedPolicy

    policy = grid_policy("resnet18", mode="absolute")
    policy.export(tmp_path / "pkg")
    exported = ExportedPolicy(tmp_path / "pkg", threads=1)
    blanks, observations = raw_sequence(policy, 7, seed=5)
    policy.set_execution(**change)  # type: ignore[arg-type]
    exported.set_execution(**change)  # type: ignore[arg-type]
    assert exported.n_action_steps == policy.config.n_action_steps
    assert (exported.ensembler is None) == (policy.ensembler is None)
    for p in (policy, exported):
        p.reset()
        for obs in blanks:
            p.add_blank(obs)
    expected = np.concatenate([policy.select_action(obs).numpy() for obs in observations])
    got = np.concatenate([exported.select_action(obs) for obs in observations])
    assert (np.abs(got - expected) / policy.action_std.numpy()).max() <= 1e-5


def test_set_execution_refuses_what_the_pytorch_policy_refuses(tmp_path: Path) -> None:
    from tactile_zoo.act import ACTConfig
    from tactile_zoo.deploy import ExportedPolicy
    from tactile_zoo.deploy.ensemble import DEFAULT_ENSEMBLE_COEFF

    assert ACTConfig.temporal_ensemble_coeff == DEFAULT_ENSEMBLE_COEFF
    policy = grid_policy("resnet18", mode="absolute")
    policy.export(tmp_path / "pkg")
    exported = ExportedPolicy(tmp_path / "pkg", threads=1)
    # One rule (ChunkExecution.change) for both: the same refusals, and nothing changed by one.
    for runner in (policy, exported):
        before = (runner.execution.coeff, runner.execution.n_action_steps)
        with pytest.raises(ValueError, match="n_action_steps must be in"):
            runner.set_execution(n_action_steps=exported.chunk_size + 1)
        with pytest.raises(ValueError, match="n_action_steps must be 1"):
            runner.set_execution(n_action_steps=2, ensemble=True)
        with pytest.raises(ValueError, match="beyond float32"):
            runner.set_execution(ensemble=-1e3)
        assert (runner.execution.coeff, runner.execution.n_action_steps) == before


def test_a_sequence_of_execution_changes_leaves_both_policies_alike(tmp_path: Path) -> None:
    from tactile_zoo.deploy import ExportedPolicy

    policy = grid_policy("resnet18", mode="absolute")
    policy.export(tmp_path / "pkg")
    exported = ExportedPolicy(tmp_path / "pkg", threads=1)
    changes: list[dict[str, Any]] = [
        {"ensemble": False},
        {"n_action_steps": 1},
        {"n_action_steps": 4},
        {"ensemble": True},
        {"ensemble": 0.1},
        {"n_action_steps": 2},
    ]
    for change in changes:
        policy.set_execution(**change)
        exported.set_execution(**change)
        coeff = exported.ensembler.coeff if exported.ensembler is not None else None
        assert (coeff, exported.n_action_steps) == (
            policy.config.temporal_ensemble_coeff,
            policy.config.n_action_steps,
        ), change
