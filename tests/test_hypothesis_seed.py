"""The randomised Hypothesis profile prints its session seed, and that seed replays the run."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from .conftest import REPO_ROOT

PROPERTY = """
from hypothesis import given, strategies as st

@given(st.integers(0, 10**9))
def test_records(x):
    with open({out!r}, "a") as f:
        f.write(f"{{x}}\\n")
"""


def _run(tmp: Path, name: str, *args: str) -> tuple[str, list[str]]:
    out = tmp / f"{name}.txt"
    test = tmp / f"test_{name}.py"
    test.write_text(PROPERTY.format(out=str(out)))
    env = {**os.environ, "HYPOTHESIS_PROFILE": "ci"}
    # The repository's conftest as a plugin, on a test file outside the suite.
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "tests.conftest", "-p", "no:cacheprovider",
         "--rootdir", str(tmp), "-c", os.devnull, str(test), *args],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout, out.read_text().split()


def test_ci_profile_prints_a_seed_that_replays_the_examples(tmp_path: Path) -> None:
    header, first = _run(tmp_path, "first")
    match = re.search(
        r"hypothesis profile: ci .*seed (\d+) \(replay: .*--hypothesis-seed=\1\)", header
    )
    assert match, header
    _, replay = _run(tmp_path, "replay", f"--hypothesis-seed={match.group(1)}")
    assert replay == first and len(set(first)) > 1
