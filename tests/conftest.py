"""Shared fixtures. Hub access is forced offline before anything imports huggingface_hub.

Paths: ``GOLDENS_DIR`` (tests/goldens) holds the upstream reference outputs; import it with
``from ..conftest import GOLDENS_DIR`` rather than rebuilding the path from ``__file__``.

Fixtures for every test directory: ``free_port`` (a TCP port for a torch.distributed
rendezvous) and ``one_thread`` (one intra-op thread for the test).

Hypothesis: the default profile "tactile_zoo" is small and derandomised so a local run is
fast and repeatable; ``HYPOTHESIS_PROFILE=ci`` selects "ci", more random examples per test with
the reproduction blob printed on failure, under one session seed (drawn unless
``--hypothesis-seed=N`` is given). The header of the pytest run names the profile and the seed,
so ``HYPOTHESIS_PROFILE=ci pytest --hypothesis-seed=N`` replays a CI run (docs/testing.md).
"""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")

import socket  # noqa: E402
from collections.abc import Iterator  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from hypothesis import settings  # noqa: E402

settings.register_profile("tactile_zoo", max_examples=12, deadline=None, derandomize=True)
# CI explores: fresh examples on each run, and a failure prints the @reproduce_failure blob so
# it can be replayed locally (or rerun the whole session with --hypothesis-seed=N).
settings.register_profile("ci", max_examples=50, deadline=None, derandomize=False, print_blob=True)
HYPOTHESIS_PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "tactile_zoo")
# An unknown name raises here, at collection, instead of silently running the default.
settings.load_profile(HYPOTHESIS_PROFILE)

REPO_ROOT = Path(__file__).resolve().parents[1]
TESTS_DIR = Path(__file__).resolve().parent
# The goldens live beside the test packages, not in tests/data (the tests of tactile_zoo.data).
GOLDENS_DIR = TESTS_DIR / "goldens"


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config: pytest.Config) -> None:
    # A randomised profile runs under one session seed, drawn here when none is given, so the
    # header can print it: Hypothesis's own plugin (configured after this hook) then forces it.
    if not settings.default.derandomize and config.getoption("hypothesis_seed") is None:
        config.option.hypothesis_seed = str(int.from_bytes(os.urandom(4), "little"))


def pytest_report_header(config: pytest.Config) -> str:
    # Hypothesis names its profile only under -v; a CI log must say which one produced it.
    current = settings.default
    if current.derandomize:
        seed = "derandomised: every run draws the same examples"
    else:
        given = config.getoption("hypothesis_seed")
        seed = f"seed {given} (replay: HYPOTHESIS_PROFILE={HYPOTHESIS_PROFILE} pytest --hypothesis-seed={given})"
    return (
        f"hypothesis profile: {HYPOTHESIS_PROFILE} (max_examples={current.max_examples}, "
        f"derandomize={current.derandomize}, print_blob={current.print_blob}; "
        f"select with HYPOTHESIS_PROFILE=tactile_zoo|ci); {seed}"
    )


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


@pytest.fixture()
def one_thread() -> Iterator[None]:
    """Run the test on one intra-op thread, restoring the previous count afterwards.

    The test machines share two cores between several pytest processes; with two OpenMP
    threads per process the threads spin against each other and tiny models run 5-10x slower
    than on one thread.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@pytest.fixture()
def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for MASTER_PORT / --master_port).

    The OS picks it (bind to port 0) and the socket is closed before the test uses it, so
    another process could take it in between; for the short-lived rendezvous of a test that
    window has been small enough, and it avoids fixed ports colliding between parallel runs.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture()
def hf_offline_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty Hugging Face cache folder, with the hub client forced offline."""
    import huggingface_hub.constants as hf_constants

    monkeypatch.setattr(hf_constants, "HF_HUB_OFFLINE", True, raising=False)
    cache = tmp_path / "hf_cache"
    cache.mkdir()
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    return cache


@pytest.fixture()
def digit_frames() -> tuple[np.ndarray, np.ndarray]:
    """Six generated DIGIT contact frames ``(6, 320, 240, 3)`` and their blank background
    ``(320, 240, 3)``, uint8 BGR (:func:`tactile_zoo.data.synthetic.digit_contact_frames`: the
    bundled MIT tacto background with seeded indentations). Real contact frames are not
    redistributable, so no test reads files outside the repository."""
    from tactile_zoo.data.synthetic import digit_contact_frames

    return digit_contact_frames(6, seed=0)
