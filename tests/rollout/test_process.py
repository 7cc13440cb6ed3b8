from __future__ import annotations

import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tactile_zoo.rollout.process import port_open, server_process

HOST = "127.0.0.1"


def _listener(port: int, delay_s: float = 0.0) -> list[str]:
    # A stand-in robot server: prints, opens its port after ``delay_s``, then idles.
    code = (
        "import socket, sys, time\n"
        "print('starting', flush=True)\n"
        f"time.sleep({delay_s})\n"
        f"s = socket.socket(); s.bind(({HOST!r}, {port})); s.listen()\n"
        "time.sleep(600)\n"
    )
    return [sys.executable, "-c", code]


def _alive(pid: int) -> bool:
    # A zombie (exited, not yet reaped by whoever adopted it) counts as gone.
    status = Path(f"/proc/{pid}/status")
    try:
        state = next(ln for ln in status.read_text().splitlines() if ln.startswith("State:"))
    except (FileNotFoundError, ProcessLookupError):
        return False
    return "Z" not in state.split()[1]


def test_yields_once_the_port_accepts_and_stops_the_server_on_exit(free_port: int) -> None:
    port = free_port
    lines: list[str] = []
    with server_process(_listener(port, 0.5), HOST, port, name="stub", on_line=lines.append) as p:
        assert port_open(HOST, port)
        assert p.poll() is None
    assert p.returncode is not None and not port_open(HOST, port)
    assert lines == ["starting"]


def test_a_server_that_exits_early_reports_its_last_output(free_port: int) -> None:
    cmd = [sys.executable, "-c", "print('no licence found'); raise SystemExit(3)"]
    with (
        pytest.raises(RuntimeError, match=r"stub on 127.0.0.1 exited \(3\)[^$]*no licence found"),
        server_process(cmd, HOST, free_port, name="stub"),
    ):
        pass


def test_a_server_that_never_listens_times_out(free_port: int) -> None:
    # The listener would open the port only after 60 s; it is stopped long before.
    with (
        pytest.raises(TimeoutError, match="did not come up within 0.5 s"),
        server_process(_listener(free_port, 60), HOST, free_port, name="s", timeout_s=0.5),
    ):
        pass


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_server_dies_with_a_killed_parent(free_port: int) -> None:
    # SIGKILL skips every cleanup: without the parent-death signal the server runs on.
    port = free_port
    parent = textwrap.dedent(
        f"""
        import os, signal, sys
        from tactile_zoo.rollout.process import server_process
        with server_process({_listener(port)!r}, {HOST!r}, {port}, name="stub") as proc:
            print(proc.pid, flush=True)
            os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", parent], capture_output=True, text=True, timeout=60
    ).stdout
    pid = int(out.split()[0])
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid), f"server {pid} outlived its killed parent"
