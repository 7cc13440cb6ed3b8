"""No kill and no failed write strands a run: every write point of a checkpoint and of the final
export is interrupted (fault injection through ``checkpoint.write_point_hook``), the damage an
older writer could leave is recovered from, and a real SIGKILL loop and SIGTERM/SIGHUP to a
training child resume correctly."""

from __future__ import annotations

import errno
import logging
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

import tactile_zoo
from tactile_zoo.training import checkpoint as ckpt
from tactile_zoo.training import latest_checkpoint
from tests.training.test_runtime import _rows, _toy

REPO = Path(__file__).resolve().parents[2]
STEP2, STEP4, STEP6 = "step_00000002", "step_00000004", "step_00000006"
# The writer's named write points (checkpoint.WRITE_POINTS), spelt out so that each test
# collects, and fails on its own, against a writer without them.
WRITE_POINTS = (
    "started",
    "model_written",
    "state_written",
    "synced",
    "replaced",
    "renamed",
    "pointer_written",
    "pointer_switched",
    "pruned",
    "export_written",
    "export_replaced",
    "export_renamed",
)


class _Killed(BaseException):
    """Stands for a SIGKILL: no ``except Exception`` / ``except KeyboardInterrupt`` catches it,
    so the files stay as the kill would leave them."""


@pytest.fixture(scope="module")
def straight(tmp_path_factory: pytest.TempPathFactory) -> list[float]:
    """The losses of an uninterrupted 6-step toy run."""
    return list(_toy(tmp_path_factory.mktemp("straight") / "run").losses)


def _kill_at(point: str, occurrence: int) -> Callable[[str], None]:
    seen: dict[str, int] = {}

    def hook(name: str) -> None:
        seen[name] = seen.get(name, 0) + 1
        if name == point and seen[name] == occurrence:
            raise _Killed(point)

    return hook


def _check_resumes(run: Path, straight: list[float], start: int, **overrides: Any) -> None:
    result = _toy(run, **overrides)
    assert result.start_step == start
    assert result.losses == straight[start:], "exact resume"
    assert [r["step"] for r in _rows(run)] == [1, 2, 3, 4, 5, 6]
    assert (run / "export" / "toy.safetensors").is_file()
    assert latest_checkpoint(run) is not None and latest_checkpoint(run).name == STEP6
    leftovers = [p.name for p in (run / "checkpoints").iterdir() if p.suffix in (".tmp", ".trash")]
    assert not leftovers and not (run / "export.tmp").exists()


# A fresh run (checkpoints at 2, 4, 6; keep 1 prunes step 2 while writing step 4) reaches every
# write point but "replaced" / "export_replaced"; the step-4 checkpoint is killed, or the export.
FRESH = [p for p in WRITE_POINTS if p not in ("replaced", "export_replaced")]


def test_the_writer_names_these_write_points() -> None:
    assert ckpt.WRITE_POINTS == WRITE_POINTS


@pytest.mark.parametrize("point", FRESH)
def test_a_kill_at_any_write_point_resumes_from_a_complete_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, point: str, straight: list[float]
) -> None:
    run = tmp_path / "run"
    exporting = point.startswith("export_")
    # The step-4 checkpoint's pruning is the first "pruned"; other points are hit at step 2 first.
    monkeypatch.setattr(
        ckpt, "write_point_hook", _kill_at(point, 1 if exporting or point == "pruned" else 2)
    )
    with pytest.raises(_Killed):
        _toy(run, keep_checkpoints=1)
    monkeypatch.setattr(ckpt, "write_point_hook", None)
    if point == "export_renamed":  # the run was complete
        assert (run / "export" / "toy.safetensors").is_file()
        with pytest.raises(ValueError, match="nothing left to train"):
            _toy(run, keep_checkpoints=1)
        return
    # Until latest names step 4 the resume is from step 2 (which stays until then), later from 4.
    before_switch = WRITE_POINTS.index(point) < WRITE_POINTS.index("pointer_switched")
    start = 6 if exporting else 2 if before_switch else 4
    _check_resumes(run, straight, start, keep_checkpoints=1)


@pytest.mark.parametrize(
    ("point", "again", "start"),
    [("replaced", STEP2, 2), ("renamed", STEP2, 2), ("export_replaced", None, 6)],
)
def test_a_kill_while_replacing_a_checkpoint_of_the_same_step_keeps_one(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    point: str,
    again: str | None,
    start: int,
    straight: list[float],
) -> None:
    run = tmp_path / "run"
    _toy(run, keep_checkpoints=3)
    # Re-running steps 3-6 from step 2 writes step 4 and step 6 (and the export) over existing ones.
    monkeypatch.setattr(ckpt, "write_point_hook", _kill_at(point, 1))
    with pytest.raises(_Killed):
        _toy(run, keep_checkpoints=3, resume=str(run / "checkpoints" / STEP2))
    monkeypatch.setattr(ckpt, "write_point_hook", None)
    assert ckpt.is_complete(ckpt.resume_checkpoint(run) or run)
    assert {STEP2, STEP4, STEP6} <= {p.name for p in ckpt.complete_checkpoints(run)}
    resume = str(run / "checkpoints" / again) if again else True
    _check_resumes(run, straight, start, keep_checkpoints=3, resume=resume)


def test_latest_naming_a_missing_folder_falls_back_to_the_newest_complete_one(
    tmp_path: Path, straight: list[float], caplog: pytest.LogCaptureFixture
) -> None:
    # What the old writer left when killed between deleting step_4 and renaming its re-save in.
    run = tmp_path / "run"
    _toy(run, steps=4, keep_checkpoints=2)
    shutil.rmtree(run / "checkpoints" / STEP4)
    shutil.rmtree(run / "export")
    with caplog.at_level(logging.WARNING, logger="tactile_zoo.training.checkpoint"):
        _check_resumes(run, straight, 2, keep_checkpoints=2)
    assert f"latest names '{STEP4}', which is missing" in caplog.text


def test_a_half_deleted_checkpoint_is_not_resumed_from(
    tmp_path: Path, straight: list[float]
) -> None:
    # What the old writer left when killed during that delete: the weights gone, the state not.
    run = tmp_path / "run"
    _toy(run, steps=4, keep_checkpoints=2)
    (run / "checkpoints" / STEP4 / "COMPLETE").unlink()
    for f in (run / "checkpoints" / STEP4 / "model").iterdir():
        f.unlink()
    shutil.rmtree(run / "export")
    _check_resumes(run, straight, 2, keep_checkpoints=2)


def test_a_torn_last_metrics_line_is_dropped_with_a_warning(
    tmp_path: Path, straight: list[float], caplog: pytest.LogCaptureFixture
) -> None:
    run = tmp_path / "run"
    _toy(run, steps=4)
    shutil.rmtree(run / "export")
    with (run / "metrics.jsonl").open("a") as f:
        f.write('{"step": 5, "loss": 0.1, "ma')  # killed mid-append
    with caplog.at_level(logging.WARNING, logger="tactile_zoo.training.checkpoint"):
        _check_resumes(run, straight, 4)
    assert "dropped the torn last line 5" in caplog.text


def test_a_bad_metrics_line_before_the_last_is_named(tmp_path: Path) -> None:
    (tmp_path / "metrics.jsonl").write_text('{"step": 1}\n{"step": 2, "lo\n{"step": 3}\n')
    with pytest.raises(ValueError, match=r"metrics.jsonl, line 2: not a metrics row"):
        ckpt.truncate_metrics(tmp_path, 3)


def test_a_truncated_training_state_is_named_and_offers_the_previous_checkpoint(
    tmp_path: Path, straight: list[float]
) -> None:
    run = tmp_path / "run"
    _toy(run, steps=4, keep_checkpoints=2)
    state = run / "checkpoints" / STEP4 / "training_state.pt"
    state.write_bytes(state.read_bytes()[: state.stat().st_size // 2])
    with pytest.raises(ckpt.TrainingStateError) as info:
        _toy(run, keep_checkpoints=2)
    assert str(state) in str(info.value) and "truncated or damaged" in str(info.value)
    assert info.value.previous == run / "checkpoints" / STEP2
    assert f"resume: {run / 'checkpoints' / STEP2}" in str(info.value)
    # Taking the offer resumes exactly.
    _check_resumes(run, straight, 2, keep_checkpoints=2, resume=str(info.value.previous))


def test_a_run_killed_before_its_export_exports_when_run_again(
    tmp_path: Path, straight: list[float]
) -> None:
    run = tmp_path / "run"
    _toy(run)
    shutil.rmtree(run / "export")  # as the old exporter left it when killed before its files
    _check_resumes(run, straight, 6)
    with pytest.raises(ValueError, match="nothing left to train"):
        _toy(run)


def test_an_interrupt_right_after_a_checkpoint_does_not_rewrite_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tests.training.test_runtime import ToyTask

    class InterruptedAtStep3(ToyTask):
        def begin_step(self, step: int) -> None:
            if step == 2:  # step 2 is complete and checkpointed
                raise KeyboardInterrupt
            super().begin_step(step)

    points: list[str] = []
    monkeypatch.setattr(ckpt, "write_point_hook", points.append)
    with pytest.raises(KeyboardInterrupt):
        _toy(tmp_path / "run", task=InterruptedAtStep3)
    assert points.count("started") == 1, "step 2 was written once"
    assert latest_checkpoint(tmp_path / "run").name == STEP2


def test_a_full_disk_keeps_the_previous_checkpoint_and_names_the_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, straight: list[float]
) -> None:
    run = tmp_path / "run"

    def full_at_step_4(point: str, seen: list[str] = []) -> None:  # noqa: B006
        seen.append(point)
        if point == "state_written" and seen.count(point) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ckpt, "write_point_hook", full_at_step_4)
    with pytest.raises(ckpt.CheckpointWriteError) as info:
        _toy(run)
    assert info.value.errno == errno.ENOSPC
    assert str(run / "checkpoints" / (STEP4 + ".tmp")) in str(info.value)
    assert "free space there" in str(info.value)
    assert [p.name for p in ckpt.complete_checkpoints(run)] == [STEP2]
    assert latest_checkpoint(run).name == STEP2
    assert not (run / "checkpoints" / (STEP4 + ".tmp")).exists()
    monkeypatch.setattr(ckpt, "write_point_hook", None)
    _check_resumes(run, straight, 2)


@pytest.fixture()
def small_tmpfs(tmp_path: Path) -> Iterator[Path]:
    mount = tmp_path / "tmpfs"
    mount.mkdir()
    try:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.TimeoutExpired) as err:
        pytest.skip(f"cannot mount a tmpfs: {err}")
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs (needs root): {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True, timeout=10)


def test_a_really_full_disk_keeps_the_previous_checkpoint(
    small_tmpfs: Path, monkeypatch: pytest.MonkeyPatch, straight: list[float]
) -> None:
    run = small_tmpfs / "run"
    filler = small_tmpfs / "filler"

    def fill_the_disk_before_step_4(point: str, seen: list[str] = []) -> None:  # noqa: B006
        seen.append(point)
        if point == "started" and seen.count(point) == 2:
            with filler.open("wb") as f:  # a real ENOSPC from the kernel from here on
                try:
                    while True:
                        f.write(b"\0" * 65536)
                        f.flush()
                except OSError as err:
                    assert err.errno == errno.ENOSPC

    monkeypatch.setattr(ckpt, "write_point_hook", fill_the_disk_before_step_4)
    with pytest.raises(ckpt.CheckpointWriteError) as info:
        _toy(run)
    assert info.value.errno == errno.ENOSPC and info.value.free_bytes is not None
    assert STEP4 in str(info.value)
    assert [p.name for p in ckpt.complete_checkpoints(run)] == [STEP2]
    assert latest_checkpoint(run).name == STEP2
    monkeypatch.setattr(ckpt, "write_point_hook", None)
    filler.unlink()
    _check_resumes(run, straight, 2)


# --------------------------------------------------------------------------- real processes


def _child_env() -> dict[str, str]:
    env = os.environ.copy()
    # The children import the tactile_zoo this test imported, and the tests package.
    src = Path(tactile_zoo.__file__).resolve().parents[1]
    env["PYTHONPATH"] = os.pathsep.join([str(src), str(REPO)])
    env["OMP_NUM_THREADS"] = "1"
    return env


_FIT_CHILD = textwrap.dedent(
    """
    import sys, time
    from tactile_zoo.training import checkpoint
    from tests.training.test_runtime import ToyTask, _toy
    # Widen the windows between the writes so that the kills land inside checkpoints too.
    checkpoint.write_point_hook = lambda point: time.sleep(0.005)

    class Slow(ToyTask):
        def begin_step(self, step):
            time.sleep(0.01)
            super().begin_step(step)
            if not getattr(self, "announced", False):  # the first step of this process
                self.announced = True
                sys.stdout.write("training\\n"); sys.stdout.flush()

    _toy(sys.argv[1], task=Slow, steps=int(sys.argv[2]), checkpoint_every=1, keep_checkpoints=2)
    """
)


@pytest.mark.slow
def test_sigkill_in_a_loop_always_resumes_exactly(tmp_path: Path) -> None:
    run, steps, kills = tmp_path / "run", 30, 0
    straight = _toy(tmp_path / "straight", steps=steps, checkpoint_every=1).losses
    delays = [0.05, 0.2, 0.1, 0.25]
    for delay in delays:
        child = subprocess.Popen(
            [sys.executable, "-c", _FIT_CHILD, str(run), str(steps)],
            cwd=REPO,
            env=_child_env(),
            stdout=subprocess.PIPE,
            text=True,
        )
        assert child.stdout is not None
        child.stdout.readline()  # imported and set up, or resumed
        time.sleep(delay)
        child.kill()
        child.wait(timeout=30)
        kills += child.returncode == -signal.SIGKILL
        latest = latest_checkpoint(run)
        assert latest is None or (latest / "COMPLETE").is_file()
    assert kills >= 3, "most children were killed mid-run"
    done = subprocess.run(
        [sys.executable, "-c", _FIT_CHILD, str(run), str(steps)],
        cwd=REPO,
        env=_child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    rows = _rows(run)
    assert [r["step"] for r in rows] == list(range(1, steps + 1))
    assert [r["loss"] for r in rows] == pytest.approx(straight, rel=1e-6)
    assert (run / "export" / "toy.safetensors").is_file()


_SIGNAL_CHILD = textwrap.dedent(
    """
    import os, signal, sys
    from tactile_zoo.signals import TerminationSignal
    from tests.training.test_runtime import ToyTask, _toy

    class Signalled(ToyTask):
        def begin_step(self, step):
            if step == 3:  # steps 1-3 done, step 2 checkpointed
                os.kill(os.getpid(), int(sys.argv[2]))
            super().begin_step(step)

    try:
        _toy(sys.argv[1], task=Signalled)
    except TerminationSignal as err:
        sys.stdout.write(f"interrupted: {err}\\n")
        sys.exit(130)
    """
)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_fit_turns_sigterm_and_sighup_into_the_resume_checkpoint(
    tmp_path: Path, sig: signal.Signals, straight: list[float]
) -> None:
    run = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-c", _SIGNAL_CHILD, str(run), str(int(sig))],
        cwd=REPO,
        env=_child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 130, done.stderr[-2000:]
    assert f"interrupted: received {sig.name}" in done.stdout
    assert latest_checkpoint(run).name == "step_00000003", "the last completed step was saved"
    _check_resumes(run, straight, 3)


@pytest.mark.slow
def test_a_sigterm_to_a_tactile_zoo_train_child_saves_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # SIGHUP takes the same path (test_fit_turns_sigterm_and_sighup_into_the_resume_checkpoint).
    sig = signal.SIGTERM
    from tactile_zoo.cli import main
    from tests.test_cli import _sarl_config

    # No periodic checkpoint within the run: the one found afterwards is the signal's.
    config = _sarl_config(tmp_path, steps=1000, log_every=1, checkpoint_every=500)
    out = tmp_path / "configs" / "out"
    metrics = out / "metrics.jsonl"
    child = subprocess.Popen(
        [sys.executable, "-m", "tactile_zoo.cli", "train", str(config)],
        cwd=REPO,
        env=_child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 90
    while not (metrics.is_file() and metrics.read_text().count("\n") >= 2):
        assert child.poll() is None and time.monotonic() < deadline, child.communicate()
        time.sleep(0.05)
    child.send_signal(sig)
    _, err = child.communicate(timeout=60)
    assert child.returncode == 130, err[-2000:]
    assert "Traceback" not in err and f"tactile-zoo train {config}" in err
    latest = latest_checkpoint(out)
    done = len(_rows(out))
    assert latest is not None and latest.name == f"step_{done:08d}", "the last completed step"
    assert main(["train", str(config), "--set", f"steps={done + 1}"]) == 0
    assert f"trained steps {done + 1}..{done + 1}" in capsys.readouterr().out
