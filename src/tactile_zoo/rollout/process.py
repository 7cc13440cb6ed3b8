"""A robot server in a subprocess: start it, wait until its TCP port accepts, stop it.

The hardware fakes (franky-sim's own FR3) and the simulator's server mode both run a
libfranka-protocol server as a child process that the code under test connects to over a
loopback address; this is their one launcher.
"""

from __future__ import annotations

import collections
import contextlib
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence

#: TCP port of libfranka's robot protocol: a robot server (franky-sim's, or the simulator's
#: server mode) is up once it accepts here; the Franka Hand's protocol follows on 1338.
LIBFRANKA_ROBOT_PORT = 1337

# Run before the server's own command (Linux): SIGTERM the process when its parent dies, even
# by SIGKILL or a crash, which skip server_process's cleanup; left running, a robot server's
# 1 kHz loop keeps burning a core. PR_SET_PDEATHSIG (1) survives the exec; a parent that died
# before the prctl is caught by the parent-pid check.
_DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    "ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    sys.exit(0)\n"
    "os.execvp(sys.argv[2], sys.argv[2:])\n"
)


def _dies_with_parent(cmd: Sequence[str]) -> list[str]:
    if not sys.platform.startswith("linux"):
        return list(cmd)
    return [sys.executable, "-c", _DIE_WITH_PARENT, str(os.getpid()), *cmd]


def port_open(host: str, port: int, timeout_s: float = 0.2) -> bool:
    """Whether ``host:port`` accepts a TCP connection now."""
    with socket.socket() as sock:
        sock.settimeout(timeout_s)
        return sock.connect_ex((host, port)) == 0


@contextlib.contextmanager
def server_process(
    cmd: Sequence[str],
    host: str,
    port: int,
    *,
    name: str,
    timeout_s: float = 60.0,
    on_line: Callable[[str], None] | None = None,
) -> Iterator[subprocess.Popen[str]]:
    """Run ``cmd`` and yield the process once ``host:port`` accepts connections; terminate it
    on exit (kill after 10 s).

    On Linux the child is also terminated when this process dies without cleaning up (killed,
    crashed). The signal follows the *thread* that entered this context: enter it on a thread
    that outlives the server (the main thread, typically).

    The child's stdout and stderr are read on a thread for its whole life: a child that
    prints (franky-sim logs, status lines) would otherwise block on a full pipe and stall its
    control loop. Each line goes to ``on_line``; the last 50 are kept for error messages.

    Args:
        cmd: The command line.
        host: Address the server binds (a loopback address).
        port: The TCP port that says the server is up.
        name: What the errors call the server.
        timeout_s: How long to wait for the port.
        on_line: Called with each output line (newline stripped), on the reader thread.

    Raises:
        RuntimeError: The process exited before the port opened (with its last output).
        TimeoutError: The port did not open within ``timeout_s`` (with its last output).
    """
    proc = subprocess.Popen(
        _dies_with_parent(cmd),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
    )
    tail: collections.deque[str] = collections.deque(maxlen=50)

    def read() -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            line = raw.rstrip("\n")
            tail.append(line)
            if on_line is not None:
                on_line(line)

    reader = threading.Thread(target=read, name=f"{name}@{host} output", daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + timeout_s
        while not port_open(host, port):
            if proc.poll() is not None:
                reader.join(timeout=2)
                raise RuntimeError(
                    f"{name} on {host} exited ({proc.returncode}); last output:\n" + "\n".join(tail)
                )
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"{name} on {host} did not come up within {timeout_s} s; last output:\n"
                    + "\n".join(tail)
                )
            time.sleep(0.2)
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        reader.join(timeout=5)
